"""MuJoCo in the loop: :func:`simulate_mujoco` steps an imported MJCF plant with MuJoCo and samples
``controller.discrete`` at the MuJoCo timestep or at its own period, recording the closed loop as a
:class:`MujocoSolution` (applied and commanded torques, storages, saturation and contacts); the model
itself is imported by :func:`idapbc.model.plants.mujoco.load_mjcf`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from idapbc.errors import SimulationInputError
from idapbc.model.plants.mujoco import MujocoModel, _full_M, _mujoco, load_mjcf


@dataclass(frozen=True)
class MujocoSolution:
    """Closed loop stepped by MuJoCo, sampled at every control period.

    Columns as :class:`idapbc.Solution`: ``t``, ``q``, ``p`` (= M(q) qvel), ``xi``, ``u``
    (the torque applied, gear * ctrl after MuJoCo's clamping), plus ``u_commanded`` (the
    controller's output), ``H`` and ``Hd`` (the controller's storage at the plant's values),
    ``saturated`` (fraction of periods where the limit clipped u) and ``contacts`` (periods
    with MuJoCo contacts, which the PCH model does not have).
    """

    t: np.ndarray
    q: np.ndarray
    p: np.ndarray
    xi: np.ndarray
    u: np.ndarray
    u_commanded: np.ndarray
    H: np.ndarray
    Hd: np.ndarray
    saturated: float
    contacts: int
    dt: float
    coordinate_names: tuple
    momentum_names: tuple
    state_names: tuple

    @property
    def x(self) -> np.ndarray:
        return np.hstack([self.q, self.p, self.xi])

    @property
    def columns(self) -> list[str]:
        return list(self.coordinate_names + self.momentum_names + self.state_names)


def simulate_mujoco(model, controller, x0: ArrayLike, t1: float, *, dt: float | None = None,
                    xi0: Sequence[float] | None = None) -> MujocoSolution:
    """MuJoCo steps the plant; ``controller.discrete`` samples every ``dt`` (default: the MuJoCo
    timestep; else a whole number of timesteps) from t = 0 to ``t1``.

    ``model``: a :class:`MujocoModel`, MJCF path or ``MjModel``; ``x0 = (q, p)`` as for
    :func:`idapbc.sim.runner` (p converted to qvel with MuJoCo's M).  The controller must be
    designed on ``model.system`` (same coordinates).
    """
    from idapbc.core.lambdify import numpy_function

    mj = _mujoco()
    mm = model if isinstance(model, MujocoModel) else load_mjcf(model)
    s = mm.system
    csys = controller.system
    if [v.name for v in csys.q] != [v.name for v in s.q] or csys.G != s.G:
        raise SimulationInputError(
            f"controller designed for coordinates {[v.name for v in csys.q]} and G {csys.G.tolist()} cannot drive the "
            f"MuJoCo model with coordinates {[v.name for v in s.q]} and G {s.G.tolist()}")
    n = s.n
    x0 = np.asarray(x0, dtype=float).ravel()
    if x0.size != 2 * n or not np.all(np.isfinite(x0)):
        raise SimulationInputError(f"x0 must be {2 * n} finite numbers (q then p), got {x0.tolist()}")
    if not (np.isfinite(t1) and t1 > 0):
        raise SimulationInputError(f"t1 must be a finite time > 0, got {t1}")
    h = mm.timestep
    per = 1 if dt is None else int(round(float(dt) / h))
    if per < 1 or abs(per * h - (dt if dt is not None else h)) > 1e-9 * max(h, 1.0):
        raise SimulationInputError(f"dt = {dt} must be a whole multiple of the MuJoCo timestep {h}")
    period = per * h
    m_ = mm.model
    data = mj.MjData(m_)
    data.qpos[:] = x0[:n]
    mj.mj_forward(m_, data)
    full = np.zeros((n, n))
    _full_M(mj, m_, data, full)
    data.qvel[:] = np.linalg.solve(full, x0[n:])
    mj.mj_forward(m_, data)
    st = controller.discrete(period, xi0=xi0)
    count = int(np.floor(t1 / period + 1e-9))
    k = controller.n_states
    T = np.zeros(count + 1)
    Q, P = np.zeros((count + 1, n)), np.zeros((count + 1, n))
    XI, U, UC = np.zeros((count + 1, k)), np.zeros((count + 1, s.m)), np.zeros((count + 1, s.m))
    sat = contacts = 0
    lo, hi = mm.u_limits[:, 0], mm.u_limits[:, 1]
    for i in range(count + 1):
        _full_M(mj, m_, data, full)
        T[i] = data.time
        Q[i] = data.qpos
        P[i] = full @ data.qvel
        XI[i] = st.xi
        if i == count:
            UC[i] = U[i] = U[i - 1] if i else 0.0
            break
        u = st.step_momentum(Q[i], P[i])
        UC[i] = u
        applied = np.clip(u, lo, hi)
        sat += bool(np.any(applied != u))
        U[i] = applied
        data.ctrl[:] = u / mm.gear
        for _ in range(per):
            mj.mj_step(m_, data)
        contacts += bool(data.ncon)
        if not np.all(np.isfinite(data.qpos)):
            T, Q, P, XI, U, UC = (a[:i + 1] for a in (T, Q, P, XI, U, UC))
            break
    vals = mm.plant.value_dict()
    psub = {prm.symbol: vals[prm.name] for prm in s.parameters}
    Hf = numpy_function([s.q, s.p], s.H.subs(psub))
    theta = [vals.get(nm, s.values().get(nm)) if nm in vals else np.nan for nm in controller.uncertain_names]
    Hd_expr = controller.storage().subs(controller.subs())
    Hd_f = numpy_function([s.q, s.p, controller.state_symbols, controller.uncertain_symbols], Hd_expr)
    TH = np.broadcast_to(np.array(theta, dtype=float), (len(T), len(theta)))
    return MujocoSolution(T, Q, P, XI, U, UC, np.asarray(Hf(Q, P)), np.asarray(Hd_f(Q, P, XI, TH)),
                          sat / max(count, 1), contacts, period, tuple(v.name for v in s.q),
                          tuple(v.name for v in s.p), controller.state_names)
