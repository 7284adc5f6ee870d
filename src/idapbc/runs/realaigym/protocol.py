"""RealAIGym protocols and a reference harness that simulates them as the benchmark does.

The protocols are frozen dataclasses holding the settings of the DFKI double-pendulum
benchmark (``github.com/dfki-ric-underactuated-lab/double_pendulum``, commit
:data:`idapbc.runs.realaigym.scores.SOURCE_COMMIT`):

* :class:`NominalV2`: the simulation leaderboard v2 (``leaderboard/*/simulation_v2``);
* :class:`RobustnessV2`: the robustness leaderboard v2 (``leaderboard/*/robustness_v2``), six
  families of disturbed runs;
* :class:`GlobalResetV3`: the v3 leaderboard (``leaderboard/*/simulation_v3``), 60 s with
  random resets, scored by the uptime.

:func:`simulate` is a NumPy re-implementation of the benchmark's simulator loop
(``simulation/simulation.py``, ``Simulator.simulate`` / ``controller_step``): a fixed-step
classical RK4 with the torque held constant over each step (zero-order hold), the controller
called once per step, and in each step, in this order:

1. measurement: the state, delayed by ``int(delay / dt) + 1`` recorded states when that is
   more than 1 (``delay_mode`` ``"posvel"`` or ``"vel"``), plus Gaussian noise;
2. the controller, called with the measured state and the time;
3. the applied torque: ``u_last + k (u - u_last)`` (``u_last`` the torque applied in the
   previous step, 0 at first), plus Gaussian noise, clipped to the torque limits, plus the
   perturbation at index ``int(t / dt)`` (after the clip, so it can exceed the limit);
4. one RK4 step with that torque, then Gaussian process noise on the state;
5. ``t += dt`` (accumulated, as in the benchmark), record.

The loop runs while ``t < t_final`` (5000 steps for 10 s at ``dt = 0.002``).  The random draws
(4 measurement, 2 torque and 4 process normals per step, even with zero spread) come in the
benchmark's order, so a ``numpy.random.RandomState(seed)`` reproduces the draws of the
benchmark run under ``numpy.random.seed(seed)`` when the controller draws none of its own.

The harness imports nothing from the benchmark and nothing from idapbc but its errors.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike

from idapbc.errors import DimensionError, ParameterError

from . import scores as _scores

Plant = Callable[[np.ndarray, np.ndarray], np.ndarray]
Controller = Callable[[np.ndarray, float], ArrayLike]

__all__ = [
    "PendulumParameters", "DESIGN_C1_MODEL_1_0", "benchmark_parameters", "gravity_vector",
    "SimulatorSettings", "SimulationResult", "rk4_step", "simulate",
    "PerturbationSpec", "gaussian_perturbations", "NominalV2", "RobustnessCase", "RobustnessV2",
    "GlobalResetV3", "GlobalResetController", "run_nominal_v2", "run_robustness_v2", "run_v3",
]


# --------------------------------------------------------------------------- model parameters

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


# --------------------------------------------------------------------------- the harness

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


# --------------------------------------------------------------------------- nominal v2

@dataclass(frozen=True)
class NominalV2:
    """Simulation leaderboard v2 (``leaderboard/{acrobot,pendubot}/simulation_v2``).

    ``sim_parameters.py``: ``integrator = "runge_kutta"``, ``dt = 0.002``, ``t_final = 10.0``,
    ``x0 = [0, 0, 0, 0]``, ``goal = [pi, 0, 0, 0]``, the model of :func:`benchmark_parameters`.
    ``create_leaderboard.py``: score v2 with :data:`~idapbc.runs.realaigym.scores.SIMULATION_V2`.
    No noise, delay or perturbation.
    """

    robot: str = "acrobot"
    dt: float = 0.002
    t_final: float = 10.0
    x0: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    goal: tuple[float, float, float, float] = (math.pi, 0.0, 0.0, 0.0)
    height: float = _scores.UP_HEIGHT
    normalisation: _scores.Normalisation = _scores.SIMULATION_V2

    def __post_init__(self):
        _robot(self.robot)

    @property
    def parameters(self) -> PendulumParameters:
        return benchmark_parameters(self.robot)

    def settings(self) -> SimulatorSettings:
        p = self.parameters
        return SimulatorSettings(dt=self.dt, t_final=self.t_final, x0=self.x0, torque_limit=p.torque_limit)

    def score(self, result: SimulationResult) -> tuple[_scores.Criteria, float]:
        """Criteria and v2 score of a run, computed on the recorded (CSV) arrays."""
        p = self.parameters
        T, X, U = result.recorded()
        c = _scores.criteria(T, X, U, p.l1, p.l2, height=self.height, t_final=self.t_final)
        return c, _scores.score_v2(c, self.normalisation)


def run_nominal_v2(f: Plant, controller: Controller, protocol: NominalV2 | None = None, *, rng=None):
    """Simulate and score one nominal v2 run: returns ``(result, criteria, score)``."""
    protocol = NominalV2() if protocol is None else protocol
    result = simulate(f, controller, protocol.settings(), rng=rng)
    c, s = protocol.score(result)
    return result, c, s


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


# --------------------------------------------------------------------------- robustness v2

#: Model parameters varied one at a time (``benchmark_controller.py``, ``mpar_vars``).
MODEL_PARAMETERS = ("Ir", "m1r1", "I1", "b1", "cf1", "m2r2", "m2", "I2", "b2", "cf2")


def _par_list(x0: float, min_rel: float, max_rel: float, n: int) -> np.ndarray:
    """``analysis/utils.py``, ``get_par_list``: ``linspace(min_rel, max_rel, n) * x0`` (n made odd)."""
    if x0 != 0:
        if n % 2 == 0:
            n += 1
        li = np.linspace(min_rel, max_rel, n)
    else:
        li = np.linspace(0, max_rel, n)
    return li * x0


@dataclass(frozen=True)
class RobustnessCase:
    """One run of the robustness benchmark: ``value`` is the family's setting at ``level`` (the
    model parameter's value for the model family, ``None`` for a perturbation profile)."""

    family: str
    level: int
    value: float | None
    repetition: int
    parameters: PendulumParameters
    settings: SimulatorSettings
    perturbed: bool = False
    parameter: str | None = None


@dataclass(frozen=True)
class RobustnessV2:
    """Robustness leaderboard v2 (``leaderboard/{acrobot,pendubot}/robustness_v2``).

    Settings from ``benchmark_controller.py`` (and the defaults of ``analysis/benchmark.py``,
    ``benchmarker.benchmark``, for what it does not pass):

    * model: each of :data:`MODEL_PARAMETERS` over 21 values while the controller keeps the
      nominal model; ``m1r1``, ``I1``, ``m2r2``, ``m2``, ``I2`` at 0.75 ... 1.25 times nominal
      (``m1r1`` and ``m2r2`` change ``r`` at fixed mass), ``Ir`` on ``linspace(0, 1e-4)``,
      ``b1``, ``b2`` on ``linspace(-0.1, 0.1)``, ``cf1``, ``cf2`` on ``linspace(-0.2, 0.2)``
      (absolute values; negative friction included): 210 runs;
    * measurement noise on the velocities, sigma on ``linspace(0, 0.5, 21)``, 10 repetitions: 210 runs;
    * torque noise on the actuated joint, sigma on ``linspace(0, 1.1, 21)``, 10 repetitions: 210 runs;
    * torque responsiveness ``k`` on ``linspace(0.1, 2.0, 21)``: 21 runs;
    * measurement delay of position and velocity on ``linspace(0, 0.04, 21)`` s: 21 runs;
    * 50 random perturbation profiles (:class:`PerturbationSpec`): 50 runs.

    A run succeeds when its final state is within ``(0.35, 0.35, 1.0, 1.0)`` of ``(pi, 0, 0, 0)``
    (:func:`~idapbc.runs.realaigym.scores.robustness_success`); the score is
    :func:`~idapbc.runs.realaigym.scores.robustness_score_v2`.  Every run has
    ``plant_input_mask = (tl != 0)`` (see :class:`SimulatorSettings`).
    """

    robot: str = "acrobot"
    dt: float = 0.002
    t_final: float = 10.0
    x0: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    goal: tuple[float, float, float, float] = _scores.ROBUSTNESS_GOAL
    epsilon: tuple[float, float, float, float] = _scores.ROBUSTNESS_EPSILON
    n_var: int = 21
    repetitions: int = 10
    meas_noise_max: float = 0.5
    u_noise_max: float = 1.1
    responsiveness_range: tuple[float, float] = (0.1, 2.0)
    delay_max: float = 0.04
    meas_noise_mode: str = "vel"
    delay_mode: str = "posvel"
    perturbation: PerturbationSpec = field(default_factory=PerturbationSpec)

    def __post_init__(self):
        _robot(self.robot)
        if self.n_var < 1 or self.repetitions < 1:
            raise ParameterError("n_var and repetitions must be at least 1")

    @property
    def parameters(self) -> PendulumParameters:
        return benchmark_parameters(self.robot)

    def base_settings(self) -> SimulatorSettings:
        p = self.parameters
        return SimulatorSettings(dt=self.dt, t_final=self.t_final, x0=self.x0, torque_limit=p.torque_limit,
                                 plant_input_mask=(float(p.tl1 != 0), float(p.tl2 != 0)))

    # the grids of benchmark_controller.py
    def model_values(self, name: str) -> np.ndarray:
        p, n = self.parameters, self.n_var
        grids = {
            "Ir": lambda: np.linspace(0.0, 1e-4, n),
            "m1r1": lambda: _par_list(p.m1 * p.r1, 0.75, 1.25, n),
            "I1": lambda: _par_list(p.I1, 0.75, 1.25, n),
            "b1": lambda: np.linspace(-0.1, 0.1, n),
            "cf1": lambda: np.linspace(-0.2, 0.2, n),
            "m2r2": lambda: _par_list(p.m2 * p.r2, 0.75, 1.25, n),
            "m2": lambda: _par_list(p.m2, 0.75, 1.25, n),
            "I2": lambda: _par_list(p.I2, 0.75, 1.25, n),
            "b2": lambda: np.linspace(-0.1, 0.1, n),
            "cf2": lambda: np.linspace(-0.2, 0.2, n),
        }
        if name not in grids:
            raise ParameterError(f"unknown model parameter {name!r}; known: {list(MODEL_PARAMETERS)}")
        return grids[name]()

    def model_case_parameters(self, name: str, value: float) -> PendulumParameters:
        """The simulated plant for one model variation (``benchmarker.check_modelpar_robustness``)."""
        p = self.parameters
        v = float(value)
        if name == "m1r1":
            return replace(p, r1=v / p.m1)
        if name == "m2r2":
            return replace(p, r2=v / p.m2)
        if name in ("Ir", "I1", "I2", "m2", "b1", "b2", "cf1", "cf2"):
            return replace(p, **{name: v})
        raise ParameterError(f"unknown model parameter {name!r}; known: {list(MODEL_PARAMETERS)}")

    def meas_noise_sigmas(self) -> np.ndarray:
        return np.linspace(0.0, self.meas_noise_max, self.n_var)

    def u_noise_sigmas(self) -> np.ndarray:
        return np.linspace(0.0, self.u_noise_max, self.n_var)

    def u_responsivenesses(self) -> np.ndarray:
        return np.linspace(self.responsiveness_range[0], self.responsiveness_range[1], self.n_var)

    def delays(self) -> np.ndarray:
        return np.linspace(0.0, self.delay_max, self.n_var)

    def cases(self, families: Sequence[str] = _scores.ROBUSTNESS_FAMILIES) -> Iterator[RobustnessCase]:
        """Every run of the given families, in the benchmark's order."""
        base = self.base_settings()
        p = self.parameters
        for fam in families:
            if fam not in _scores.ROBUSTNESS_FAMILIES:
                raise ParameterError(f"unknown family {fam!r}; known: {list(_scores.ROBUSTNESS_FAMILIES)}")
            if fam == "model":
                for name in MODEL_PARAMETERS:
                    for i, v in enumerate(self.model_values(name)):
                        yield RobustnessCase("model", i, float(v), 0, self.model_case_parameters(name, v), base,
                                             parameter=name)
            elif fam == "measurement_noise":
                for i, sg in enumerate(self.meas_noise_sigmas()):
                    v = float(sg)
                    sig4 = (v, v, v, v) if self.meas_noise_mode == "posvel" else (0.0, 0.0, v, v)
                    st = replace(base, meas_noise_sigmas=sig4)
                    for r in range(self.repetitions):
                        yield RobustnessCase(fam, i, float(sg), r, p, st)
            elif fam == "u_noise":
                for i, sg in enumerate(self.u_noise_sigmas()):
                    # benchmarker.check_unoise_robustness: noise only where the torque limit is nonzero
                    sig2 = (float(sg) if p.tl1 != 0 else 0.0, float(sg) if p.tl2 != 0 else 0.0)
                    st = replace(base, u_noise_sigmas=sig2)
                    for r in range(self.repetitions):
                        yield RobustnessCase(fam, i, float(sg), r, p, st)
            elif fam == "u_responsiveness":
                for i, k in enumerate(self.u_responsivenesses()):
                    yield RobustnessCase(fam, i, float(k), 0, p, replace(base, u_responsiveness=float(k)))
            elif fam == "delay":
                for i, d in enumerate(self.delays()):
                    yield RobustnessCase(fam, i, float(d), 0, p, replace(base, delay=float(d), delay_mode=self.delay_mode))
            else:
                for r in range(self.perturbation.repetitions):
                    yield RobustnessCase(fam, r, None, r, p, base, perturbed=True)

    def simulation_count(self, families: Sequence[str] = _scores.ROBUSTNESS_FAMILIES) -> int:
        return sum(1 for _ in self.cases(families))


def run_robustness_v2(make_plant: Callable[[PendulumParameters], Plant], make_controller: Callable[[], Controller],
                      protocol: RobustnessV2 | None = None, *, families: Sequence[str] = _scores.ROBUSTNESS_FAMILIES,
                      rng=None) -> dict:
    """Run the robustness benchmark: ``{"families": {name: score}, "successes": {...}, "score": ...}``.

    ``"successes"`` maps each family to ``{(model parameter or None, level): [success per run]}``.

    ``make_plant(parameters)`` returns ``f(x, u)`` for the simulated model (the model family
    varies it); ``make_controller()`` returns a fresh controller for each run (the benchmark
    calls ``controller.reset()`` and ``controller.init()`` before each).  ``"score"`` is present
    when all six families ran.  The full benchmark is 722 runs of 5000 steps.
    """
    protocol = RobustnessV2() if protocol is None else protocol
    rng = _rng(rng)
    succ: dict[str, dict[tuple, list[bool]]] = {}
    for case in protocol.cases(families):
        pert = None
        if case.perturbed:
            pert = gaussian_perturbations(protocol.t_final, protocol.dt, protocol.perturbation, rng=rng)[0]
        res = simulate(make_plant(case.parameters), make_controller(), case.settings, perturbation=pert, rng=rng)
        ok = _scores.robustness_success(res.X[-1], protocol.goal, protocol.epsilon)
        succ.setdefault(case.family, {}).setdefault((case.parameter, case.level), []).append(ok)
    fam_scores = {}
    for fam, levels in succ.items():
        if fam in _scores.REPEATED_FAMILIES:
            fam_scores[fam] = _scores.robustness_family_score(list(levels.values()), repeated=True)
        else:
            fam_scores[fam] = _scores.robustness_family_score([v for runs in levels.values() for v in runs])
    out = {"families": fam_scores, "successes": succ}
    if all(f in fam_scores for f in _scores.ROBUSTNESS_FAMILIES):
        out["score"] = _scores.robustness_score_v2(fam_scores)
    return out


# --------------------------------------------------------------------------- v3: random resets

@dataclass(frozen=True)
class GlobalResetV3:
    """The v3 leaderboard (``leaderboard/{acrobot,pendubot}/simulation_v3``).

    ``sim_parameters.py``: design C.1 model 1.1 (the numbers of :func:`benchmark_parameters`),
    ``dt = 0.002``, ``t_final = 60``, ``x0 = 0``; the plant is simulated with torque limits of
    6 N m on *both* joints (``mpar_nolim``), so the reset controller can move the passive joint;
    the swing-up controller's torque on the passive joint is not clipped to 0 either.
    ``create_leaderboard.py``: ``GlobalPolicyTestingControllerV2`` with 15 resets, reset length
    0.2 s and its defaults (PID gains 10, 0.1, 1.0 with its own ``dt = 0.001``); score
    ``uptime / 60`` (:func:`~idapbc.runs.realaigym.scores.score_v3`).

    The hardware runs of the 2025 competition (``experiments/icra_2025/parameters.py`` and
    ``leaderboard_score_run.py``) used ``n_resets=10``, ``reset_length=1.0``, gains 2, 0, 0.3,
    ``pos_limit=3.5 pi``, ``vel_limit=20`` and ``pid_position_limit=(3, 3)``.
    """

    robot: str = "acrobot"
    dt: float = 0.002
    t_final: float = 60.0
    x0: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    n_resets: int = 15
    reset_length: float = 0.2
    kp: float = 10.0
    ki: float = 0.1
    kd: float = 1.0
    pid_dt: float = 0.001
    pid_position_limit: tuple[float, float] = (math.inf, math.inf)
    run_torque_limit: tuple[float, float] = (6.0, 6.0)
    pos_limit: float = math.inf
    vel_limit: float = math.inf
    height: float = _scores.UP_HEIGHT

    def __post_init__(self):
        _robot(self.robot)
        if self.n_resets < 0:
            raise ParameterError(f"n_resets must be >= 0, got {self.n_resets}")

    @property
    def parameters(self) -> PendulumParameters:
        return benchmark_parameters(self.robot)

    def settings(self) -> SimulatorSettings:
        return SimulatorSettings(dt=self.dt, t_final=self.t_final, x0=self.x0, torque_limit=self.run_torque_limit)

    def score(self, result: SimulationResult) -> float:
        p = self.parameters
        T, X, _ = result.recorded()
        return _scores.score_v3(T, X, p.l1, p.l2, t_final=self.t_final, height=self.height)


class GlobalResetController:
    """The v3 wrapper around a swing-up controller (``controller/global_policy_testing_controller.py``,
    ``GlobalPolicyTestingControllerV2``), re-implemented.

    At construction it draws ``10 n + 1`` reset targets (positions uniform in [-pi, pi),
    velocities 0) and then ``n`` reset times ``linspace(t/(n+1), t - t/(n+1), n) + U(-1, 1)``.
    From a reset time on, a PID controller on the joint angles (unwrapped, gains ``kp, ki, kd``,
    integral and derivative with ``pid_dt``, error history kept over all resets) plus gravity
    compensation ``-G(q)`` on both joints drives the pendulum towards the next target until more
    than ``reset_length`` has passed; then the swing-up controller takes over again.  The
    swing-up controller is called only outside resets (the benchmark calls its
    ``get_control_output_``, so its own filter and compensation terms are skipped).
    """

    def __init__(self, controller: Controller, protocol: GlobalResetV3 | None = None, *, rng=None):
        self.protocol = p = GlobalResetV3() if protocol is None else protocol
        self.inner = controller
        self.model = replace(p.parameters, tl1=p.run_torque_limit[0], tl2=p.run_torque_limit[1])
        rng = _rng(rng)
        n = p.n_resets
        states = rng.uniform(0.0, 2 * np.pi, (10 * n + 1, 4)) - np.pi
        states[:, 2:] *= 0.0
        self.reset_states = states
        avg = p.t_final / float(n + 1)
        times = np.linspace(avg, p.t_final - avg, n) + 2.0 * (rng.random(n) - 0.5)
        self.reset_times = np.append(times, [np.inf])
        self.reset_counter = 0
        self.reset_mode = False
        self.reset_timer = 0.0
        self.reset_t_start = 0.0
        self.last_t = 0.0
        self.use_gravity_compensation = False
        self.limit_violations: list[bool] = []
        self.reset_intervals: list[tuple[float, float]] = []
        self._goal = np.array([np.pi, 0.0, 0.0, 0.0])
        self._errors: tuple[list[float], list[float]] = ([], [])

    def _pid(self, x) -> np.ndarray:
        # controller/pid/point_pid_controller.py, PointPIDController.get_control_output_
        # (modulo_angles=False; the proportional part clipped to pid_position_limit)
        p = self.protocol
        e = (self._goal[0] - x[0], self._goal[1] - x[1])
        self._errors[0].append(e[0])
        self._errors[1].append(e[1])
        u = np.zeros(2)
        for j in range(2):
            hist = self._errors[j]
            integral = p.ki * np.sum(np.asarray(hist)) * p.pid_dt
            deriv = p.kd * (hist[-1] - hist[-2]) / p.pid_dt if len(hist) > 2 else 0.0
            prop = np.clip(p.kp * e[j], -p.pid_position_limit[j], p.pid_position_limit[j])
            u[j] = np.clip(prop + integral + deriv, -self.model.torque_limit[j], self.model.torque_limit[j])
        return u

    def __call__(self, x, t: float) -> np.ndarray:
        p = self.protocol
        x = np.asarray(x, dtype=float)
        violation = bool(abs(x[0]) > p.pos_limit or abs(x[1]) > p.pos_limit
                         or abs(x[2]) > p.vel_limit or abs(x[3]) > p.vel_limit)
        self.limit_violations.append(violation)
        if (violation or t >= self.reset_times[self.reset_counter]) and not self.reset_mode:
            self.reset_mode = True
            self._goal = self.reset_states[self.reset_counter]
            self.reset_timer = 0.0
            self.reset_t_start = t
            self.use_gravity_compensation = True
            if violation:
                self.reset_times = np.insert(self.reset_times, self.reset_counter, [t])
                delay = t if self.reset_counter == 0 else t - self.reset_times[self.reset_counter - 1]
                self.reset_times[self.reset_counter + 1:] += delay
            self.reset_counter += 1
        if not any(self.limit_violations[-10:]) and self.reset_timer > p.reset_length and self.reset_mode:
            self.reset_mode = False
            self.reset_intervals.append((self.reset_t_start, t))
            self.use_gravity_compensation = False
        if self.reset_mode:
            u = self._pid(x)
            self.reset_timer += t - self.last_t
        else:
            u = np.asarray(self.inner(x, t), dtype=float).reshape(2)
        self.last_t = t
        # AbstractController.get_control_output: the gravity term after get_control_output_
        if self.use_gravity_compensation:
            u = u - gravity_vector(self.model, x)
        return u


def run_v3(f: Plant, controller: Controller, protocol: GlobalResetV3 | None = None, *, rng=None):
    """Simulate and score one v3 run: returns ``(result, wrapper, score)``.

    The same ``rng`` draws the reset schedule (at wrapper construction, as in the benchmark)
    and then the simulator's (zero-spread) noise.
    """
    protocol = GlobalResetV3() if protocol is None else protocol
    rng = _rng(rng)
    wrapper = GlobalResetController(controller, protocol, rng=rng)
    result = simulate(f, wrapper, protocol.settings(), rng=rng)
    return result, wrapper, protocol.score(result)
