"""Our RealAIGym entry for the Pendubot: the energy swing-up with a certified IDA-PBC catch.

* Model: the leaderboards' design C.1 model 1.0 with ``Ir = b = cf = 0``
  (:func:`~idapbc.runs.realaigym.harness.benchmark_parameters`), in idapbc's two-link form
  ``c1 = I1 + m2 l1^2``, ``c2 = I2``, ``c3 = m2 l1 r2``, ``c4 = m1 r1 + m2 l1``, ``c5 = m2 r2``
  (I1, I2 about the joint axes), q = 0 upright.
* Swing-up: :class:`idapbc.control.swingup.EnergySwingUp` with
  :data:`~idapbc.control.swingup.REALAIGYM_GAINS`, bound 6 N m, midpoint prediction over the
  benchmark's 2 ms hold.
* Catch: classical IDA-PBC (Ryalat et al. 2021, eqs. 9-10) of the zoo's Pendubot design
  (:func:`idapbc.design.pendubot.pendubot_design`, default gains), handed over inside
  ``{Hd <= c}`` with c from :func:`idapbc.analysis.basin_torque.catch_basin` under |u| <= 6 N m
  (:class:`idapbc.control.supervisor.Supervisor`).
* Conventions: the benchmark's state is ``(q1, q2, dq1, dq2)`` with q = 0 hanging down, so
  ``q1_ours = wrap(q1 - pi)``, ``q2_ours = wrap(q2)``; the velocities are the same, and the catch
  law's momentum is ``p = M(q) qd``.

:func:`run_nominal` runs the nominal v2 protocol on :func:`idapbc.runs.realaigym.harness.simulate`
and scores it; :func:`run_robustness` runs the robustness v2 families.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import numpy as np

from idapbc.errors import ParameterError
from idapbc.runs.realaigym import harness as H
from idapbc.runs.realaigym import protocol as P
from idapbc.runs.realaigym import scores as S

ROBOTS = ("pendubot", "acrobot")
ACROBOT_REFUSAL = ("no catch design for the DFKI acrobot exists in idapbc yet (the constant-Md acrobot "
                   "family is infeasible for its parameters)")
#: The catch basin's torque bound (the benchmark's limit on the shoulder).
U_MAX = 6.0


def check_robot(robot: str) -> None:
    if robot == "acrobot":
        raise ParameterError(ACROBOT_REFUSAL)
    if robot != "pendubot":
        raise ParameterError(f"robot must be one of {ROBOTS}, got {robot!r}")


def two_link_constants(p: H.PendulumParameters) -> dict:
    """c1..c5 and g of idapbc's two-link model from the benchmark's parameters (Ir = 0)."""
    return {"c1": p.I1 + p.m2 * p.l1 ** 2, "c2": p.I2, "c3": p.m2 * p.l1 * p.r2,
            "c4": p.m1 * p.r1 + p.m2 * p.l1, "c5": p.m2 * p.r2, "g": p.g}


def make_plant(p: H.PendulumParameters):
    """``dx/dt = f(x, u)`` of the benchmark's model in its convention (``docs/text/dynamics.rst``:
    motor inertia in M, damping and Coulomb friction ``b qd + cf atan(100 qd)``), both torques."""
    hc = p.m2 * p.l1 * p.r2
    a0 = p.I1 + p.I2 + p.m2 * p.l1 ** 2 + p.gr ** 2 * p.Ir + p.Ir
    b0 = p.I2 - p.gr * p.Ir
    d0 = p.I2 + p.gr ** 2 * p.Ir
    g1, g2 = p.g * (p.m1 * p.r1 + p.m2 * p.l1), p.g * p.m2 * p.r2

    def f(x, u):
        q1, q2, dq1, dq2 = (float(v) for v in x)
        c, s = math.cos(q2), math.sin(q2)
        m11, m12 = a0 + 2 * hc * c, b0 + hc * c
        s1, s12 = math.sin(q1), math.sin(q1 + q2)
        # M qdd = u - C qd + G - F
        r1 = (u[0] + 2 * hc * s * dq2 * dq1 + hc * s * dq2 * dq2 - g1 * s1 - g2 * s12
              - p.b1 * dq1 - p.cf1 * math.atan(100 * dq1))
        r2 = u[1] - hc * s * dq1 * dq1 - g2 * s12 - p.b2 * dq2 - p.cf2 * math.atan(100 * dq2)
        det = m11 * d0 - m12 * m12
        return np.array([dq1, dq2, (d0 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det])

    return f


@dataclass(frozen=True)
class CertifiedRegion:
    """The handover set: the component at the target of ``{Hd <= c}`` on the catch basin's grid
    (nearest node in the grid component, as :meth:`idapbc.analysis.basin_torque.CatchBasin.contains`)
    and ``Hd(x) <= c``.  ``summary`` is the basin's :meth:`to_dict`; ``hd`` computes Hd(q, p)."""

    c: float
    R: np.ndarray
    axes: tuple
    h: np.ndarray
    origin: np.ndarray
    mask: np.ndarray
    summary: dict
    hd: Any = None
    certified: bool = True

    def node(self, q) -> tuple | None:
        s = self.R.T @ (np.asarray(q, float) - self.origin)
        idx = []
        for ax, h, v in zip(self.axes, self.h, s):
            if v < ax[0] - h / 2 or v > ax[-1] + h / 2:
                return None
            idx.append(int(np.argmin(np.abs(ax - v))))
        return tuple(idx)

    def contains(self, x) -> bool:
        x = np.asarray(x, float)
        k = self.node(x[:2])
        return bool(k is not None and self.mask[k] and float(self.hd(*x)) <= self.c)


def _region_data(controller) -> dict:
    from idapbc.analysis.basin_torque import catch_basin

    cb = catch_basin(controller, u_max=U_MAX)
    if not cb.certified:
        raise ParameterError(f"no certified catch region for the benchmark Pendubot: {cb.reason}")
    g = cb._grid  # the grid and component of CatchBasin.contains
    assert cb.c is not None  # certified
    return {"c": float(cb.c), "R": np.asarray(g.R), "axes": tuple(np.asarray(a) for a in g.axes),
            "h": np.asarray(g.h), "origin": np.asarray(g.q[g.seed]), "mask": np.asarray(cb._mask, bool),
            "summary": cb.to_dict(), "format": cb.format()}


@cache
def catch_parts():
    """``(system, design, controller, region, region_text)`` for the benchmark Pendubot (cached:
    the certified region is stored in idapbc's artefact cache, about 80 s to compute)."""
    import sympy as sp

    from idapbc.control.controllers.classical import IDAPBC
    from idapbc.core import cache as artefacts
    from idapbc.core._jax import configure
    from idapbc.design.pendubot import pendubot_design
    from idapbc.model.systems.pendubot import pendubot

    configure()  # 64-bit floats: the catch basin's JAX functions need them
    consts = two_link_constants(H.benchmark_parameters("pendubot"))
    system = pendubot(**consts)
    design = pendubot_design(system)
    controller = IDAPBC(design)
    data = artefacts.cached("realaigym-pendubot-catch", {"constants": consts, "u_max": U_MAX},
                            lambda: _region_data(controller))
    hd = sp.lambdify(system.x, controller.numeric_storage(), "math", cse=True)
    region = CertifiedRegion(data["c"], data["R"], data["axes"], data["h"], data["origin"], data["mask"],
                             data["summary"], hd)
    return system, design, controller, region, data["format"]


def wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class PendubotEntry:
    """The entry as the benchmark calls it: ``controller(x, t) -> [u, 0]`` with x in the benchmark's
    convention.  ``reset()`` starts a new run (the robustness benchmark resets before each)."""

    def __init__(self, gains=None, *, predict: float | None = 0.002, exit_level: float | None = None):
        from idapbc.control.supervisor import Supervisor
        from idapbc.control.swingup import REALAIGYM_GAINS, EnergySwingUp

        system, _design, controller, region, _text = catch_parts()
        self.swing = EnergySwingUp(system, REALAIGYM_GAINS if gains is None else gains, predict=predict)
        self.supervisor = Supervisor(self.swing, controller, region, exit_level=exit_level)

    def reset(self) -> None:
        self.supervisor.reset()

    def __call__(self, x, t: float) -> np.ndarray:
        q = (wrap(float(x[0]) - math.pi), wrap(float(x[1])))
        u = self.supervisor(q, (float(x[2]), float(x[3])), t)
        return np.array([u, 0.0])


@dataclass
class EntryRun:
    """One nominal run: the result, the v2 criteria and score, the switches and the wall time."""

    result: P.SimulationResult
    criteria: S.Criteria
    score: float
    switches: list
    wall_s: float
    final_at_goal: bool
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        c = self.criteria
        first = next((s for s in self.switches if s.mode == "catch"), None)
        return {"criteria": {k: float(getattr(c, k)) for k in c.__dataclass_fields__}, "score_v2": self.score,
                "success": bool(c.success), "final_state_at_goal": self.final_at_goal,
                "switch": None if first is None else first.to_dict(),
                "switches": [s.to_dict() for s in self.switches], "wall_s": self.wall_s}


def run_nominal(robot: str = "pendubot", *, entry: PendubotEntry | None = None) -> EntryRun:
    """The nominal v2 protocol (:class:`~idapbc.runs.realaigym.protocol.NominalV2`) with our entry."""
    check_robot(robot)
    proto = P.NominalV2(robot=robot)
    entry = PendubotEntry() if entry is None else entry
    entry.reset()
    t0 = time.perf_counter()
    # no noise in this protocol: the generator's draws have zero spread
    res = H.simulate(make_plant(proto.parameters), entry, proto.settings(), rng=np.random.default_rng(0))
    wall = time.perf_counter() - t0
    crit, score = proto.score(res)
    return EntryRun(res, crit, score, list(entry.supervisor.switches), wall, S.robustness_success(res.X[-1]))


def run_robustness(robot: str = "pendubot", *, families=S.ROBUSTNESS_FAMILIES, seed: int = 0,
                   entry: PendubotEntry | None = None) -> dict:
    """The robustness v2 families (:func:`~idapbc.runs.realaigym.protocol.run_robustness_v2`) with our
    entry, reset before each run; adds ``"wall_s"`` and ``"runs"``."""
    check_robot(robot)
    proto = P.RobustnessV2(robot=robot)
    entry = PendubotEntry() if entry is None else entry

    def make_controller():
        entry.reset()
        return entry

    t0 = time.perf_counter()
    out = P.run_robustness_v2(make_plant, make_controller, proto, families=families,
                              rng=np.random.RandomState(seed))
    out["wall_s"] = time.perf_counter() - t0
    out["runs"] = sum(len(v) for levels in out["successes"].values() for v in levels.values())
    return out
