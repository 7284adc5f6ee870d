"""RealAIGym double-pendulum criteria and scores, computed from a recorded trajectory.

Every formula is carried over from the benchmark's own scoring code, the DFKI double-pendulum
repository (``github.com/dfki-ric-underactuated-lab/double_pendulum``, commit
:data:`SOURCE_COMMIT`); each docstring names the file and function it follows.  Where the
benchmark's published rules (its leaderboard pages) and its code differ, the code is followed,
because the code computes the published numbers (``docs/realaigym-notes.md`` lists the
differences).

Trajectory convention (the leaderboard's ``sim_swingup.csv`` / ``trajectory.csv``):

``T``
    times ``(N,)`` in s.
``X``
    states ``(N, 4)``, order ``[q1, q2, dq1, dq2]`` in rad and rad/s; ``q = 0`` is hanging down,
    ``q2`` is relative to link 1, angles are not wrapped.
``U``
    torques ``(N, 2)`` in N m; row ``i`` is the torque applied on ``[T[i], T[i+1])`` (the last
    row is not used by any time-integral criterion).

The simulator stores ``N + 1`` states and ``N`` torques and the benchmark's CSV writer keeps the
first ``N`` of each (``utils/csv_trajectory.py``, ``save_trajectory``);
:meth:`idapbc.runs.realaigym.protocol.SimulationResult.recorded` gives the same arrays.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from idapbc.errors import DimensionError, ParameterError

#: The benchmark repository and the commit the formulas were read from.
SOURCE_REPOSITORY = "github.com/dfki-ric-underactuated-lab/double_pendulum"
SOURCE_COMMIT = "1e8544e67f3da72a51ee52fbbb278e131ce2a43f"

#: Fraction of ``l1 + l2`` the end effector has to exceed to count as up
#: (``analysis/leaderboard.py``: ``height=0.9`` in every leaderboard call).
UP_HEIGHT = 0.9

__all__ = [
    "SOURCE_REPOSITORY", "SOURCE_COMMIT", "UP_HEIGHT",
    "end_effector_height", "is_up", "swingup_time", "swingup_success",
    "max_torque", "energy", "integrated_torque", "torque_cost", "torque_smoothness", "velocity_cost",
    "uptime", "number_of_swingups",
    "Criteria", "criteria", "Normalisation",
    "SIMULATION_V1", "SIMULATION_V2", "HARDWARE_V2", "HARDWARE_PERTURBED_V2_ACROBOT",
    "HARDWARE_PERTURBED_V2_PENDUBOT", "V3_UPTIME",
    "score_v1", "score_v2", "score_v3",
    "ROBUSTNESS_FAMILIES", "REPEATED_FAMILIES", "ROBUSTNESS_GOAL", "ROBUSTNESS_EPSILON",
    "wrap_angles_top", "robustness_success", "robustness_family_score", "robustness_score_v2",
]


# --------------------------------------------------------------------------- input checks

def _times(T) -> np.ndarray:
    t = np.asarray(T, dtype=float)
    if t.ndim != 1 or t.size < 1:
        raise DimensionError(f"T must be a 1-D array of times, got shape {t.shape}")
    return t


def _states(X, n: int | None = None) -> np.ndarray:
    x = np.asarray(X, dtype=float)
    if x.ndim != 2 or x.shape[1] != 4:
        raise DimensionError(f"X must have shape (N, 4) with columns [q1, q2, dq1, dq2], got {x.shape}")
    if n is not None and x.shape[0] != n:
        raise DimensionError(f"X has {x.shape[0]} rows but T has {n}; pass the recorded arrays (same length)")
    return x


def _torques(U, n: int | None = None) -> np.ndarray:
    u = np.asarray(U, dtype=float)
    if u.ndim != 2 or u.shape[1] != 2:
        raise DimensionError(f"U must have shape (N, 2) with columns [u1, u2], got {u.shape}")
    if n is not None and u.shape[0] != n:
        raise DimensionError(f"U has {u.shape[0]} rows but T has {n}; pass the recorded arrays (same length)")
    return u


def _lengths(l1: float, l2: float) -> tuple[float, float]:
    l1, l2 = float(l1), float(l2)
    if not (np.isfinite(l1) and np.isfinite(l2) and l1 > 0 and l2 > 0):
        raise ParameterError(f"link lengths must be positive and finite, got l1={l1}, l2={l2}")
    return l1, l2


# --------------------------------------------------------------------------- the up condition

def end_effector_height(X, l1: float, l2: float) -> np.ndarray:
    """Height of the end effector above the mounting point, ``-l1 cos q1 - l2 cos(q1 + q2)``.

    Source: ``model/plant.py``, ``DoublePendulumPlant.forward_kinematics`` (the second point's
    ``y``), the kinematics every leaderboard check uses.
    """
    x = _states(X)
    l1, l2 = _lengths(l1, l2)
    return -l1 * np.cos(x[:, 0]) - l2 * np.cos(x[:, 0] + x[:, 1])


def is_up(X, l1: float, l2: float, height: float = UP_HEIGHT) -> np.ndarray:
    """Boolean per sample: end-effector height strictly above ``height * (l1 + l2)``.

    Source: ``analysis/leaderboard.py``, ``get_swingup_time`` / ``get_uptime`` /
    ``check_if_up_height`` (``method="height"``, ``ee_pos_y > goal_height``).  With the
    benchmark's links (0.2 m and 0.3 m) the line is at 0.45 m.
    """
    l1, l2 = _lengths(l1, l2)
    return end_effector_height(X, l1, l2) > float(height) * (l1 + l2)


def swingup_time(T, X, l1: float, l2: float, *, height: float = UP_HEIGHT, t_final: float = 10.0,
                 has_to_stay: bool = True) -> float:
    """Time at which the end effector enters the up region for the last time (and stays there).

    Source: ``analysis/leaderboard.py``, ``get_swingup_time`` (``method="height"``).  Rules kept
    from the code:

    * ``inf`` when the recording ends before ``0.99 * t_final``;
    * with ``has_to_stay`` (every leaderboard) the samples are scanned backwards from the
      second-to-last one (index ``N - 2``; the last sample is not looked at) down to index 1 while
      they are up; the time is ``T`` at the earliest sample of that run, or ``T[-1]`` when sample
      ``N - 2`` is not up;
    * without ``has_to_stay`` it is the first up sample (``inf`` if there is none; the benchmark
      raises an ``IndexError`` there).
    """
    t = _times(T)
    n = t.size
    up = is_up(_states(X, n), l1, l2, height)
    if t[-1] < 0.99 * float(t_final):
        return float("inf")
    if not has_to_stay:
        hits = np.flatnonzero(up)
        return float(t[hits[0]]) if hits.size else float("inf")
    index = n - 1
    if n >= 3 and up[n - 2]:
        down = np.flatnonzero(~up[1:n - 1])  # entry k is sample k + 1
        index = 1 if down.size == 0 else int(down[-1]) + 2
    return float(t[index])


def swingup_success(T, X, l1: float, l2: float, *, height: float = UP_HEIGHT, t_final: float = 10.0) -> int:
    """1 when the swing-up succeeded, else 0: ``swingup_time < T[-1]``.

    Source: ``analysis/leaderboard.py``, ``leaderboard_scores``
    (``successes.append(int(swingup_times[-1] < T[-1]))``).  In effect: the recording reaches
    ``0.99 * t_final`` and the end effector is above the line at the second-to-last sample.
    """
    t = _times(T)
    return int(swingup_time(t, X, l1, l2, height=height, t_final=t_final) < t[-1])


# --------------------------------------------------------------------------- effort and smoothness

def max_torque(U) -> float:
    """Largest absolute torque of either joint.  Source: ``analysis/leaderboard.py``, ``get_max_tau``."""
    return float(np.max(np.abs(_torques(U))))


def energy(X, U) -> float:
    """Mechanical work of the motors, ``sum_j sum_i |(q_j[i+1] - q_j[i]) * u_j[i]|`` in J.

    Source: ``analysis/leaderboard.py``, ``get_energy`` (``np.diff`` of each angle times the
    torque of the interval's first sample, absolute value per interval, both joints added).
    """
    x = _states(X)
    u = _torques(U, x.shape[0])
    return float(np.sum(np.abs(np.diff(x[:, :2], axis=0) * u[:-1])))


def integrated_torque(T, U) -> float:
    """``sum_j sum_i |u_j[i]| (T[i+1] - T[i])`` in N m s.

    Source: ``analysis/leaderboard.py``, ``get_integrated_torque``.
    """
    t = _times(T)
    u = _torques(U, t.size)
    return float(np.sum(np.abs(u[:-1]) * np.diff(t)[:, None]))


def torque_cost(T, U, R=None) -> float:
    """``sum_i u[i]^T R u[i] (T[i+1] - T[i])`` with ``R = I`` by default, in N^2 m^2 s.

    Source: ``analysis/leaderboard.py``, ``get_torque_cost``
    (``np.einsum("ij, i, jk, ik", U[:-1], delta_t, R, U[:-1])``).  The leaderboard pages write
    the cost without the time step; the code (which gives the published numbers) has it.
    """
    t = _times(T)
    u = _torques(U, t.size)
    r = np.eye(2) if R is None else np.asarray(R, dtype=float)
    if r.shape != (2, 2):
        raise DimensionError(f"R must be 2x2, got {r.shape}")
    return float(np.einsum("ij,i,jk,ik->", u[:-1], np.diff(t), r, u[:-1]))


def torque_smoothness(U) -> float:
    """``std(diff(u1)) + std(diff(u2))`` (population standard deviation), in N m.

    Source: ``analysis/leaderboard.py``, ``get_tau_smoothness``.  The passive joint's torque is
    zero, so only the actuated joint contributes on the acrobot and the pendubot.
    """
    u = _torques(U)
    d = np.diff(u, axis=0)
    return float(np.std(d[:, 0]) + np.std(d[:, 1]))


def velocity_cost(T, X, Q=None) -> float:
    """``sum_i dq[i]^T Q dq[i] (T[i+1] - T[i])`` with ``Q = I`` by default, in rad^2/s.

    Source: ``analysis/leaderboard.py``, ``get_velocity_cost`` (same ``einsum`` as the torque
    cost, on the velocity columns).  The leaderboard pages give the unit as m^2/s^2 and omit the
    time step; the code computes it as written here.
    """
    t = _times(T)
    v = _states(X, t.size)[:, 2:]
    q = np.eye(2) if Q is None else np.asarray(Q, dtype=float)
    if q.shape != (2, 2):
        raise DimensionError(f"Q must be 2x2, got {q.shape}")
    return float(np.einsum("ij,i,jk,ik->", v[:-1], np.diff(t), q, v[:-1]))


# --------------------------------------------------------------------------- uptime (v3)

def uptime(T, X, l1: float, l2: float, *, height: float = UP_HEIGHT) -> float:
    """Total time up: ``sum of DT[i]`` over the up samples, ``DT = diff(T, prepend=0)``.

    Source: ``analysis/leaderboard.py``, ``get_uptime`` (``method="height"``): each up sample
    counts the interval that ends at it (the first sample counts ``T[0]``).
    """
    t = _times(T)
    up = is_up(_states(X, t.size), l1, l2, height)
    return float(np.sum(np.diff(t, prepend=0.0)[up]))


def number_of_swingups(T, X, l1: float, l2: float, *, height: float = UP_HEIGHT, deadtime: float = 1.0) -> int:
    """Number of entries into the up region that come more than ``deadtime`` after the last counted one.

    Source: ``analysis/leaderboard.py``, ``get_number_of_swingups`` (``method="height"``): an
    entry is a sample that is up while the previous one is not; the first one may be counted
    at ``T > deadtime - deadtime = 0``.  Shown on the v3 leaderboards, not part of the score.
    """
    t = _times(T)
    up = is_up(_states(X, t.size), l1, l2, height)
    last_up_time = -float(deadtime)
    previous = False
    count = 0
    for ti, ui in zip(t, up):
        if ui and not previous and (ti - last_up_time) > deadtime:
            count += 1
            last_up_time = ti
        previous = bool(ui)
    return count


# --------------------------------------------------------------------------- performance scores

@dataclass(frozen=True)
class Criteria:
    """The criteria of one recorded swing-up (``analysis/leaderboard.py``, ``leaderboard_scores``)."""

    success: int
    swingup_time: float
    energy: float
    max_torque: float
    integrated_torque: float
    torque_cost: float
    torque_smoothness: float
    velocity_cost: float


def criteria(T, X, U, l1: float, l2: float, *, height: float = UP_HEIGHT, t_final: float = 10.0) -> Criteria:
    """All criteria of :class:`Criteria` from recorded arrays of equal length (see the module doc)."""
    t = _times(T)
    x = _states(X, t.size)
    u = _torques(U, t.size)
    return Criteria(
        success=swingup_success(t, x, l1, l2, height=height, t_final=t_final),
        swingup_time=swingup_time(t, x, l1, l2, height=height, t_final=t_final),
        energy=energy(x, u),
        max_torque=max_torque(u),
        integrated_torque=integrated_torque(t, u),
        torque_cost=torque_cost(t, u),
        torque_smoothness=torque_smoothness(u),
        velocity_cost=velocity_cost(t, x),
    )


_CRITERIA = ("swingup_time", "energy", "max_torque", "integrated_torque", "torque_cost",
             "torque_smoothness", "velocity_cost")


@dataclass(frozen=True)
class Normalisation:
    """Weights ``w`` and normalisers ``n`` of the performance criteria of one leaderboard.

    A criterion with weight 0 drops out (its term is 0 and, in v2, it is not counted in the
    mean).  The instances below are the ``weights``/``normalize`` arguments of the
    leaderboards' ``create_leaderboard.py`` / ``calculate_leaderboard_score.py``.
    """

    weights: Mapping[str, float]
    norms: Mapping[str, float]

    def __post_init__(self):
        for name in ("weights", "norms"):
            table = dict(getattr(self, name))
            unknown = set(table) - set(_CRITERIA)
            if unknown:
                raise ParameterError(f"unknown criteria in {name}: {sorted(unknown)}; known: {list(_CRITERIA)}")
            # stored as sorted (name, value) pairs so that the instance stays hashable
            object.__setattr__(self, name, tuple(sorted((k, float(v)) for k, v in table.items())))
        for key, value in self.norms:
            if not (np.isfinite(value) and value > 0):
                raise ParameterError(f"normaliser of {key} must be positive and finite, got {value}")

    def weight(self, key: str) -> float:
        return dict(self.weights).get(key, 0.0)

    def norm(self, key: str) -> float:
        return dict(self.norms).get(key, 1.0)


#: Simulation v2 (acrobot and pendubot alike): ``leaderboard/{acrobot,pendubot}/simulation_v2/
#: create_leaderboard.py``.  Max. torque and integrated torque have weight 0.
SIMULATION_V2 = Normalisation(
    weights={"swingup_time": 1.0, "energy": 1.0, "torque_cost": 1.0, "torque_smoothness": 1.0, "velocity_cost": 1.0},
    norms={"swingup_time": 20.0, "energy": 60.0, "torque_cost": 20.0, "torque_smoothness": 0.1, "velocity_cost": 400.0},
)
#: Real hardware v2 (acrobot and pendubot), ``leaderboard/*/real_hardware_v2/create_leaderboard.py``.
HARDWARE_V2 = Normalisation(
    weights=SIMULATION_V2.weights,
    norms={"swingup_time": 20.0, "energy": 60.0, "torque_cost": 100.0, "torque_smoothness": 4.0, "velocity_cost": 400.0},
)
#: Real hardware with perturbations v2, acrobot: ``leaderboard/acrobot/real_hardware_perturbed_v2``.
HARDWARE_PERTURBED_V2_ACROBOT = Normalisation(
    weights=SIMULATION_V2.weights,
    norms={"swingup_time": 20.0, "energy": 60.0, "torque_cost": 20.0, "torque_smoothness": 1.0, "velocity_cost": 400.0},
)
#: Real hardware with perturbations v2, pendubot: ``leaderboard/pendubot/real_hardware_perturbed_v2``.
HARDWARE_PERTURBED_V2_PENDUBOT = HARDWARE_V2
#: v1 (simulation and hardware, both robots): ``leaderboard/*/simulation_v1/create_leaderboard.py``.
SIMULATION_V1 = Normalisation(
    weights={"swingup_time": 0.2, "max_torque": 0.1, "energy": 0.1,
             "integrated_torque": 0.1, "torque_cost": 0.1, "torque_smoothness": 0.2, "velocity_cost": 0.2},
    norms={"swingup_time": 10.0, "max_torque": 6.0, "energy": 100.0, "integrated_torque": 60.0,
           "torque_cost": 360.0, "torque_smoothness": 12.0, "velocity_cost": 1000.0},
)


def _terms(c: Criteria, norm: Normalisation) -> list[tuple[float, float, float]]:
    return [(norm.weight(k), float(getattr(c, k)), norm.norm(k)) for k in _CRITERIA]


def score_v1(c: Criteria, norm: Normalisation = SIMULATION_V1) -> float:
    """``success * (1 - sum_i w_i c_i / n_i)``.

    Source: ``analysis/leaderboard.py``, ``leaderboard_scores`` (``score_version == "v1"``).
    A failed swing-up scores 0 (the benchmark would compute ``0 * (1 - ...)``).
    """
    if not c.success:
        return 0.0
    return float(1.0 - sum(w * v / n for w, v, n in _terms(c, norm) if w != 0.0))


def score_v2(c: Criteria, norm: Normalisation = SIMULATION_V2) -> float:
    """``success * (1 - (1/K) sum_i tanh(pi * w_i * c_i / n_i))``, ``K`` = number of nonzero weights.

    Source: ``analysis/leaderboard.py``, ``leaderboard_scores`` (``score_version == "v2"``,
    ``nonzero_weigths``).  With the v2 weights (five criteria of weight 1) this is
    ``1 - (1/5) sum tanh(pi c_i / n_i)`` over swing-up time, energy, torque cost, torque smoothness
    and velocity cost.  The leaderboard pages print the formula without the factor ``pi``; the
    published scores are reproduced only with it.  Each term lies in [0, 1), so the score is in (0, 1].
    """
    if not c.success:
        return 0.0
    active = [(w, v, n) for w, v, n in _terms(c, norm) if w != 0.0]
    if not active:
        raise ParameterError("the normalisation has no criterion with a nonzero weight")
    return float(1.0 - sum(np.tanh(np.pi * w * v / n) for w, v, n in active) / len(active))


#: Normaliser of the v3 score: the 60 s run (``leaderboard/*/simulation_v3/sim_parameters.py``).
V3_UPTIME = 60.0


def score_v3(T, X, l1: float, l2: float, *, t_final: float = V3_UPTIME, height: float = UP_HEIGHT) -> float:
    """``uptime / t_final`` (weight 1 on the uptime, normalised by ``t_final = 60`` s).

    Source: ``analysis/leaderboard.py``, ``leaderboard_scores`` (``score_version == "v3"``:
    ``weights["uptime"] * uptime / normalize["uptime"]``) with the arguments of
    ``leaderboard/*/simulation_v3/create_leaderboard.py``.  There is no success factor.
    """
    if not (np.isfinite(t_final) and t_final > 0):
        raise ParameterError(f"t_final must be positive and finite, got {t_final}")
    return uptime(T, X, l1, l2, height=height) / float(t_final)


# --------------------------------------------------------------------------- robustness (v2)

#: The six families in the order of the leaderboard table
#: (``leaderboard/*/robustness_v2/create_leaderboard.py``); the names are ``get_scores``' keys.
ROBUSTNESS_FAMILIES = ("model", "measurement_noise", "u_noise", "u_responsiveness", "delay", "perturbation")
#: Families with repeated noisy runs per level (a level counts when more than half succeed).
REPEATED_FAMILIES = ("measurement_noise", "u_noise")
#: Goal and tolerances of a robustness run (``leaderboard/*/robustness_v2/benchmark_controller.py``).
ROBUSTNESS_GOAL = (np.pi, 0.0, 0.0, 0.0)
ROBUSTNESS_EPSILON = (0.35, 0.35, 1.0, 1.0)


def wrap_angles_top(x) -> np.ndarray:
    """``q1 mod 2 pi`` in [0, 2 pi) and ``q2`` in [-pi, pi); velocities unchanged.

    Source: ``utils/wrap_angles.py``, ``wrap_angles_top``.
    """
    y = np.array(x, dtype=float)
    y[..., 0] = np.mod(y[..., 0], 2 * np.pi)
    y[..., 1] = np.mod(y[..., 1] + np.pi, 2 * np.pi) - np.pi
    return y


def robustness_success(x_final, goal: Sequence[float] = ROBUSTNESS_GOAL,
                       epsilon: Sequence[float] = ROBUSTNESS_EPSILON) -> bool:
    """Success of one robustness run: the wrapped final state within ``epsilon`` of ``goal`` (strictly).

    Source: ``analysis/benchmark.py``, ``benchmarker.check_goal_success`` with
    ``goal_check_method="epsilon"`` and ``check_only_final_state=True`` (the settings of
    ``leaderboard/*/robustness_v2/benchmark_controller.py``).  Only the last simulated state
    counts (the simulator's ``N + 1``-th state, not the CSV's last row).
    """
    x = np.asarray(x_final, dtype=float)
    if x.shape != (4,):
        raise DimensionError(f"x_final must have shape (4,), got {x.shape}")
    y = wrap_angles_top(x)
    return bool(np.all(np.abs(y - np.asarray(goal, dtype=float)) < np.asarray(epsilon, dtype=float)))


def robustness_family_score(successes, *, repeated: bool = False) -> float:
    """Fraction of successful settings of one family.

    Source: ``analysis/benchmark_scores.py``: ``get_model_score``, ``get_uresponsiveness_score``,
    ``get_delay_score`` and ``get_perturbation_score`` take the mean of the successes;
    ``get_measurement_noise_score`` and ``get_unoise_score`` (``repeated=True``, successes of
    shape ``(levels, repetitions)``) first count a level as passed when its mean success is
    strictly above 0.5 (5 of 10 is a fail), then take the fraction of passed levels.
    """
    s = np.asarray(successes, dtype=float)
    if s.size == 0:
        raise DimensionError("no successes given")
    if repeated:
        if s.ndim != 2:
            raise DimensionError(f"repeated families need successes of shape (levels, repetitions), got {s.shape}")
        return float(np.mean(np.mean(s, axis=1) > 0.5))
    return float(np.mean(s))


def robustness_score_v2(family_scores: Mapping[str, float]) -> float:
    """Mean of the six family scores, ``(1/6) sum_f c_f``.

    Source: ``leaderboard/{acrobot,pendubot}/robustness_v2/create_leaderboard.py``
    (``final_score``).  All six families are required.
    """
    missing = [f for f in ROBUSTNESS_FAMILIES if f not in family_scores]
    if missing:
        raise ParameterError(f"missing robustness families: {missing}; need all of {list(ROBUSTNESS_FAMILIES)}")
    return float(sum(float(family_scores[f]) for f in ROBUSTNESS_FAMILIES) / len(ROBUSTNESS_FAMILIES))

