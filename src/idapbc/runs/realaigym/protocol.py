"""RealAIGym protocols, run on the reference harness (:mod:`idapbc.runs.realaigym.harness`) as the benchmark runs them.

The protocols are frozen dataclasses holding the settings of the DFKI double-pendulum
benchmark (``github.com/dfki-ric-underactuated-lab/double_pendulum``, commit
:data:`idapbc.runs.realaigym.scores.SOURCE_COMMIT`):

* :class:`NominalV2`: the simulation leaderboard v2 (``leaderboard/*/simulation_v2``);
* :class:`RobustnessV2`: the robustness leaderboard v2 (``leaderboard/*/robustness_v2``), six
  families of disturbed runs;
* :class:`GlobalResetV3`: the v3 leaderboard (``leaderboard/*/simulation_v3``), 60 s with
  random resets, scored by the uptime.

:func:`idapbc.runs.realaigym.harness.simulate` is a NumPy re-implementation of the benchmark's simulator loop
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

from idapbc.errors import ParameterError

from . import scores as _scores
from .harness import (
    Controller,
    PendulumParameters,
    PerturbationSpec,
    Plant,
    SimulationResult,
    SimulatorSettings,
    _rng,
    _robot,
    benchmark_parameters,
    gaussian_perturbations,
    gravity_vector,
    simulate,
)

__all__ = ["NominalV2", "RobustnessCase", "RobustnessV2", "GlobalResetV3", "GlobalResetController",
           "run_nominal_v2", "run_robustness_v2", "run_v3"]


# --------------------------------------------------------------------------- model parameters


# --------------------------------------------------------------------------- the harness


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
