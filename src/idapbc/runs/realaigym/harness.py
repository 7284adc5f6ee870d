"""The reference harness of the RealAIGym benchmark: the double pendulum's parameters and a NumPy
re-implementation of the benchmark's simulator loop (see :mod:`idapbc.runs.realaigym.protocol` for the
order of operations within a step and the protocols that use it)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from idapbc.errors import DimensionError, ParameterError

Plant = Callable[[np.ndarray, np.ndarray], np.ndarray]
Controller = Callable[[np.ndarray, float], ArrayLike]

@dataclass(frozen=True)
class PendulumParameters:
    """The 17 numbers of the benchmark's model (``model/model_parameters.py``, ``model_parameters``).

    ``q = 0`` hangs down; ``r`` are the distances of the centres of mass from the joints;
    ``I1``, ``I2`` are the link inertias about the joints; ``Ir`` is the motor inertia and ``gr``
    the gear ratio, entering the mass matrix as in ``docs/text/dynamics.rst``; ``tl1``, ``tl2``
    are the torque limits (0 marks the passive joint).  Damping and Coulomb friction may be
    negative: the robustness benchmark's model grid goes down to ``b = -0.1``, ``cf = -0.2``.
    """

    m1: float
    m2: float
    l1: float
    l2: float
    r1: float
    r2: float
    I1: float
    I2: float
    b1: float = 0.0
    b2: float = 0.0
    cf1: float = 0.0
    cf2: float = 0.0
    g: float = 9.81
    Ir: float = 0.0
    gr: float = 6.0
    tl1: float = 10.0
    tl2: float = 10.0

    def __post_init__(self):
        for name in ("m1", "m2", "l1", "l2", "r1", "r2", "I1", "I2", "g", "gr"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ParameterError(f"{name} must be positive and finite, got {v}")
        for name in ("b1", "b2", "cf1", "cf2", "Ir", "tl1", "tl2"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ParameterError(f"{name} must be finite, got {v}")
        if self.Ir < 0 or self.tl1 < 0 or self.tl2 < 0:
            raise ParameterError("Ir and the torque limits must not be negative")

    @property
    def torque_limit(self) -> tuple[float, float]:
        return (self.tl1, self.tl2)


#: ``data/system_identification/identified_parameters/design_C.1/model_1.0/model_parameters.yml``.
DESIGN_C1_MODEL_1_0 = PendulumParameters(
    m1=0.5234602302310271, m2=0.6255677234174437, l1=0.2, l2=0.3, r1=0.2, r2=0.25569305436052964,
    I1=0.031887199591513114, I2=0.05086984812807257, b1=0.001, b2=0.001, cf1=0.16, cf2=0.12,
    g=9.81, Ir=6.287203962819607e-05, gr=6.0, tl1=10.0, tl2=10.0,
)


_ROBOTS = ("acrobot", "pendubot")


def _robot(robot: str) -> str:
    if robot not in _ROBOTS:
        raise ParameterError(f"robot must be one of {_ROBOTS}, got {robot!r}")
    return robot


def benchmark_parameters(robot: str) -> PendulumParameters:
    """The leaderboards' model: design C.1 model 1.0 with ``Ir = b = cf = 0`` and limits 6 N m / 0.

    Source: ``leaderboard/{acrobot,pendubot}/{simulation_v2,robustness_v2}/sim_parameters.py``
    (``set_torque_limit([0.0, 6.0])`` for the acrobot, ``[6.0, 0.0]`` for the pendubot,
    ``set_motor_inertia(0.0)``, ``set_damping([0.0, 0.0])``, ``set_cfric([0.0, 0.0])``).  These
    are the numbers of ``design_C.1/model_1.1``, which the v3 leaderboard loads.
    """
    tl = (0.0, 6.0) if _robot(robot) == "acrobot" else (6.0, 0.0)
    return replace(DESIGN_C1_MODEL_1_0, Ir=0.0, b1=0.0, b2=0.0, cf1=0.0, cf2=0.0, tl1=tl[0], tl2=tl[1])


def gravity_vector(p: PendulumParameters, x) -> np.ndarray:
    """``G(q)`` of ``M qdd + C qd = G + D u - F`` (``docs/text/dynamics.rst``; ``model/plant.py``).

    Used by the v3 reset controller for its gravity compensation ``u = -G(q)``.
    """
    q1, q2 = float(x[0]), float(x[1])
    s1, s12 = math.sin(q1), math.sin(q1 + q2)
    return np.array([-p.m1 * p.g * p.r1 * s1 - p.m2 * p.g * (p.l1 * s1 + p.r2 * s12),
                     -p.m2 * p.g * p.r2 * s12])


_DELAY_MODES = ("None", "vel", "posvel")


@dataclass(frozen=True)
class SimulatorSettings:
    """Everything the benchmark's ``Simulator`` is configured with for one run.

    ``torque_limit`` clips the applied torque per joint (``plant.torque_limit``, taken from the
    model parameters).  ``plant_input_mask`` multiplies the applied torque before it enters the
    plant: the robustness benchmark builds its plant with the torque limits, which makes the
    plant's actuation matrix ``diag(tl != 0)``, so a perturbation on the passive joint has no
    effect there (``analysis/benchmark.py``, ``DoublePendulumPlant(torque_limit=...)``); the
    simulation leaderboards pass the model parameters only and keep the identity.

    ``controller_dt`` is not a benchmark setting (the benchmark calls the controller every step,
    so its controller rate is ``1/dt``, 500 Hz); a multiple of ``dt`` here calls the controller
    only every ``controller_dt / dt`` steps and holds its output in between.
    """

    dt: float = 0.002
    t_final: float = 10.0
    x0: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    torque_limit: tuple[float, float] = (0.0, 6.0)
    plant_input_mask: tuple[float, float] = (1.0, 1.0)
    meas_noise_sigmas: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    delay: float = 0.0
    delay_mode: str = "None"
    u_noise_sigmas: tuple[float, float] = (0.0, 0.0)
    u_responsiveness: float = 1.0
    process_noise_sigmas: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    controller_dt: float | None = None

    def __post_init__(self):
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ParameterError(f"dt must be positive and finite, got {self.dt}")
        if not (math.isfinite(self.t_final) and self.t_final > 0):
            raise ParameterError(f"t_final must be positive and finite, got {self.t_final}")
        if self.t_final / self.dt > 1e7:
            raise ParameterError(f"t_final / dt = {self.t_final / self.dt:.3g} steps; at most 1e7")
        for name, n in (("x0", 4), ("torque_limit", 2), ("plant_input_mask", 2), ("meas_noise_sigmas", 4),
                        ("u_noise_sigmas", 2), ("process_noise_sigmas", 4)):
            v = getattr(self, name)
            if len(v) != n or not all(math.isfinite(float(e)) for e in v):
                raise DimensionError(f"{name} must be {n} finite numbers, got {v!r}")
        for name in ("torque_limit", "meas_noise_sigmas", "u_noise_sigmas", "process_noise_sigmas"):
            if any(float(e) < 0 for e in getattr(self, name)):
                raise ParameterError(f"{name} must not be negative, got {getattr(self, name)!r}")
        if self.delay_mode not in _DELAY_MODES:
            raise ParameterError(f"delay_mode must be one of {_DELAY_MODES}, got {self.delay_mode!r}")
        if not (math.isfinite(self.delay) and self.delay >= 0):
            raise ParameterError(f"delay must be >= 0, got {self.delay}")
        if not math.isfinite(self.u_responsiveness):
            raise ParameterError(f"u_responsiveness must be finite, got {self.u_responsiveness}")
        if self.controller_dt is not None and self.hold_steps < 1:
            raise ParameterError(f"controller_dt must be a positive multiple of dt, got {self.controller_dt}")

    @property
    def hold_steps(self) -> int:
        """Integration steps per controller call (1 in the benchmark)."""
        if self.controller_dt is None:
            return 1
        k = self.controller_dt / self.dt
        m = round(k)
        if m < 1 or abs(k - m) > 1e-9 * max(1.0, k):
            raise ParameterError(f"controller_dt={self.controller_dt} is not a positive multiple of dt={self.dt}")
        return int(m)


@dataclass(frozen=True)
class SimulationResult:
    """One run.  ``T``, ``X``: ``N + 1`` times and true states (``x0`` first); ``U``: the ``N``
    applied torques (what the benchmark records), ``U_cmd``: the controller's outputs,
    ``X_meas``: the states the controller was given (one per call)."""

    T: np.ndarray
    X: np.ndarray
    U: np.ndarray
    U_cmd: np.ndarray
    X_meas: np.ndarray
    controller_calls: int

    def recorded(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(T, X, U)`` as the leaderboard's CSV holds them: the first ``N`` rows of each.

        Source: ``utils/csv_trajectory.py``, ``save_trajectory`` (every column cut to the shortest),
        called by ``leaderboard/*/simulation_v*/sim_controller.py`` with the simulator's
        ``T, X, U`` (stored under the ``pos_meas``/``vel_meas``/``tau_con`` column names).
        """
        n = self.U.shape[0]
        return self.T[:n], self.X[:n], self.U


def rk4_step(f: Plant, x: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
    """``x + dt (k1 + 2 (k2 + k3) + k4) / 6`` with ``u`` held over the step.

    Source: ``simulation/simulation.py``, ``Simulator.runge_integrator`` and ``step``.
    """
    k1 = np.asarray(f(x, u), dtype=float)
    k2 = np.asarray(f(x + 0.5 * dt * k1, u), dtype=float)
    k3 = np.asarray(f(x + 0.5 * dt * k2, u), dtype=float)
    k4 = np.asarray(f(x + dt * k3, u), dtype=float)
    return x + dt * ((k1 + 2.0 * (k2 + k3) + k4) / 6.0)


def _rng(rng):
    return np.random.default_rng() if rng is None else rng


def simulate(f: Plant, controller: Controller, settings: SimulatorSettings, *,
             perturbation: np.ndarray | None = None, rng=None) -> SimulationResult:
    """Run ``controller`` on the plant ``dx/dt = f(x, u)`` as the benchmark's simulator does.

    ``perturbation``: torques of shape ``(2, K)``, entry ``[j, i]`` added to joint ``j`` in the
    step that starts at ``t`` with ``int(t / dt) == i`` (``Simulator.set_disturbances``).
    ``rng``: a ``numpy.random.Generator`` or ``RandomState`` (a fresh generator by default; it
    matters only with nonzero noise).  See the module docstring for the order of operations.
    """
    s = settings
    dt = float(s.dt)
    hold = s.hold_steps
    rng = _rng(rng)
    pert = None
    if perturbation is not None:
        pert = np.asarray(perturbation, dtype=float)
        if pert.ndim != 2 or pert.shape[0] != 2:
            raise DimensionError(f"perturbation must have shape (2, K), got {pert.shape}")
    tl = np.asarray(s.torque_limit, dtype=float)
    mask = np.asarray(s.plant_input_mask, dtype=float)
    meas_sig = np.asarray(s.meas_noise_sigmas, dtype=float)
    u_sig = np.asarray(s.u_noise_sigmas, dtype=float)
    proc_sig = np.asarray(s.process_noise_sigmas, dtype=float)
    n_delay = int(s.delay / dt) + 1  # Simulator.get_measurement

    x = np.array(s.x0, dtype=float)
    t = 0.0
    T: list[float] = [t]
    X: list[np.ndarray] = [x.copy()]
    U: list[np.ndarray] = []
    U_cmd: list[np.ndarray] = []
    X_meas: list[np.ndarray] = []
    u_cmd = np.zeros(2)
    calls = 0
    step = 0
    while t < s.t_final:
        if step % hold == 0:
            x_meas = x.copy()
            if n_delay > 1 and s.delay_mode != "None":
                old = X[max(-n_delay, -len(X))]
                if s.delay_mode == "posvel":
                    x_meas = old.copy()
                else:  # "vel"
                    x_meas[2:] = old[2:]
            x_meas = rng.normal(x_meas, meas_sig, 4)
            X_meas.append(x_meas.copy())
            u_cmd = np.asarray(controller(x_meas, t), dtype=float).reshape(-1)
            if u_cmd.shape != (2,):
                raise DimensionError(f"the controller must return 2 torques, got shape {u_cmd.shape}")
            calls += 1
        # Simulator.get_real_applied_u
        last = U[-1] if U else np.zeros(2)
        nu = last + s.u_responsiveness * (u_cmd - last)
        nu = rng.normal(nu, u_sig, 2)
        nu = np.clip(nu, -tl, tl)
        if pert is not None:
            i = int(t / dt)
            if i < pert.shape[1]:
                nu = nu + pert[:, i]
        x = rk4_step(f, x, mask * nu, dt)
        x = rng.normal(x, proc_sig, 4)
        t += dt
        step += 1
        T.append(t)
        X.append(x.copy())
        U.append(nu)
        U_cmd.append(u_cmd.copy())
    return SimulationResult(T=np.asarray(T), X=np.asarray(X), U=np.asarray(U).reshape(-1, 2),
                            U_cmd=np.asarray(U_cmd).reshape(-1, 2), X_meas=np.asarray(X_meas).reshape(-1, 4),
                            controller_calls=calls)


# --------------------------------------------------------------------------- perturbations

@dataclass(frozen=True)
class PerturbationSpec:
    """Random Gaussian torque pulses (``simulation/perturbations.py``); robustness v2 values from
    ``leaderboard/*/robustness_v2/benchmark_controller.py``."""

    repetitions: int = 50
    per_joint: int = 3
    min_t_dist: float = 1.0
    sigma_minmax: tuple[float, float] = (0.05, 0.1)
    amplitude_minmax: tuple[float, float] = (0.5, 5.0)


def gaussian_perturbations(t_final: float, dt: float, spec: PerturbationSpec = PerturbationSpec(), *, rng=None):
    """One random perturbation profile: ``(array (2, K), mu, sigma, amplitude)``.

    Source: ``simulation/perturbations.py``, ``get_random_gauss_perturbation_array`` and
    ``get_gaussian_perturbation_array``.  ``2 * per_joint`` centres, the first at
    ``min_t_dist + U(0, 1) w`` and each next one ``min_t_dist + U(0, 1) w`` later, with
    ``w = (t_final - (2 per_joint + 1) min_t_dist) / (2 per_joint)``, shuffled over the two
    joints; widths ``sigma ~ U(sigma_min, sigma_max)``; amplitudes of magnitude
    ``U(a_min, a_max)`` and random sign.  Pulse ``a exp(-(t - mu)^2 / (2 sigma^2))`` sampled on
    ``t = arange(0, t_final, dt)``.  The draws come in the benchmark's order.
    """
    rng = _rng(rng)
    n = 2 * spec.per_joint
    wiggle = (t_final - (n + 1) * spec.min_t_dist) / n
    mu: list[float] = []
    for _ in range(n):
        mu.append((mu[-1] if mu else 0.0) + spec.min_t_dist + float(rng.random()) * wiggle)
    rng.shuffle(mu)
    mu_a = np.reshape(mu, (2, spec.per_joint))
    lo, hi = spec.sigma_minmax
    sigma = lo + rng.random((2, spec.per_joint)) * (hi - lo)
    a_lo, a_hi = spec.amplitude_minmax
    amp = rng.uniform(-(a_hi - a_lo), a_hi - a_lo, size=(2, spec.per_joint))
    amp = amp + a_lo * np.sign(amp)
    t = np.arange(0, t_final, dt)
    arr = np.zeros((2, t.size))
    for j in range(2):
        for i in range(spec.per_joint):
            arr[j] += amp[j, i] * np.exp(-np.power(t - mu_a[j, i], 2.0) / (2 * sigma[j, i] ** 2.0))
    return arr, mu_a, sigma, amp
