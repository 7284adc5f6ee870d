"""Certified estimate of the basin of attraction from the storage function's sublevel sets.

If the closed loop's storage ``H`` satisfies ``dH/dt <= 0`` everywhere (classical IDA-PBC
without friction, eq. 11: ``dHd/dt = -p^T Md^-1 Rd Md^-1 p``; Prop. 1 with the true friction,
eq. 27; Prop. 2, eq. 41), then every connected component of every sublevel set ``{H < c}``
is forward invariant.  All three storages have the form ``H = (a PSD quadratic form in p or
z2 and the estimate error) + Vd(q) - Vd(q_e)``, so the component of ``{H < c}`` containing the
target is ``{x : H(x) < c, q in C_c}``, where ``C_c`` is the component of
``{q : Vd(q) - Vd(q_e) < c}`` containing q_e (each fibre over q is a convex ellipsoid, so the
set is connected).  Take the largest ``c*`` for which ``C_c`` is inside the box and holds no
critical point of Vd other than q_e: the set is then bounded and contains no other
equilibrium, and with LaSalle's invariance principle (and the design's detectability, which
the simulations test) every trajectory starting in it converges to the target.

``c*`` = min(the value of Vd - Vd(q_e) at the first other critical point that the growing
component swallows (a saddle, typically), the lowest value where the growing component first
reaches the box boundary).  The
component is computed on a grid (``resolution`` points per axis, ``scipy.ndimage.label``), so
the estimate is resolution-limited; the critical points come from
:func:`idapbc.design.critical_points.analyse_vd`.

Where the certificate does not hold (classical IDA-PBC on a plant with friction and
Md != M: ``dHd/dt`` gains ``-p^T Md^-1 R_f M^-1 p``, which has no sign; Prop. 3, whose Psi4
is indefinite near the target; unmatched joint friction), :func:`certified_basin` says so
instead of drawing a set.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Grid points per axis for the sublevel-set components (2 coordinates).
RESOLUTION = 401


@dataclass(frozen=True, eq=False)
class BasinEstimate:
    """Result of :func:`certified_basin`."""

    certified: bool
    reason: str
    controller: str
    storage: str
    c_star: float | None = None
    limited_by: dict | None = None
    box: tuple = ()
    axes: tuple = ()
    Vd_grid: np.ndarray | None = None
    mask: np.ndarray | None = None
    analysis: Any = None
    storage_fn: Any = None
    q_e: tuple = ()
    extra: dict = field(default_factory=dict)

    def contains_q(self, q) -> bool:
        """Whether q lies in the certified component C_{c*} (nearest grid point)."""
        if not self.certified:
            return False
        assert self.mask is not None  # a certified estimate carries its mask
        q = np.asarray(q, float)
        idx = []
        for a, v in zip(self.axes, q):
            if v < a[0] or v > a[-1]:
                return False
            idx.append(int(np.argmin(np.abs(a - v))))
        return bool(self.mask[tuple(idx)])

    def contains(self, x0, xi0=None) -> bool:
        """Whether the state (q, p) with controller state ``xi0`` is in the certified set:
        storage below c* and q in the component C_{c*}."""
        if not self.certified:
            return False
        x0 = np.asarray(x0, float)
        n = len(self.q_e)
        y = np.concatenate([x0, np.asarray([] if xi0 is None else xi0, float)])
        return bool(self.storage_fn(y) < self.c_star and self.contains_q(x0[:n]))

    def to_dict(self) -> dict:
        out = {"certified": self.certified, "reason": self.reason, "controller": self.controller,
               "storage": self.storage, "c_star": self.c_star, "limited_by": self.limited_by,
               "box": [list(b) for b in self.box], **self.extra}
        if self.certified and self.mask is not None:
            cell = np.prod([a[1] - a[0] for a in self.axes])
            out["certified_area_q"] = float(self.mask.sum() * cell)
        return out

    def format(self) -> str:
        if not self.certified:
            return f"no certified basin for {self.controller}: {self.reason}"
        lim = self.limited_by or {}
        what = lim.get("kind", "?")
        where = ", ".join(f"{v:.4f}" for v in lim.get("q", []))
        return (f"certified basin for {self.controller}: {{{self.storage} < c*}} with c* = {self.c_star:.6g} "
                f"(Vd - Vd(q_e)), limited by the {what} at q = ({where})")


def _certificate(controller, plant) -> tuple[bool, str, str]:
    """(certified, reason, storage name) for this controller on this plant."""
    fr = np.atleast_1d(plant.friction) if plant is not None else np.zeros(1)
    jf = np.atleast_1d(plant.joint_friction) if plant is not None else np.zeros(1)
    key = controller.key
    if np.any(jf != 0):
        return False, "joint friction on an unactuated coordinate is unmatched: no storage is certified", ""
    if key == "ida-pbc":
        if np.any(fr != 0):
            from idapbc.analysis.monitor import md_equals_m

            if not md_equals_m(controller.design):
                return (False, "classical IDA-PBC on a plant with friction: dHd/dt = -p^T Md^-1 Rd Md^-1 p "
                        "- p^T Md^-1 R_f M^-1 p, and the friction term has no sign when Md != M, so the "
                        "sublevel sets of Hd are not invariant (no certificate)", "Hd")
        if getattr(controller, "model_values", None):
            return (False, "the controller believes parameter values other than the plant's: the closed "
                    "loop is not the PCH system (3) with Hd", "Hd")
        return True, "dHd/dt = -p^T Md^-1 Rd Md^-1 p <= 0 (eq. 11)", "Hd"
    if key == "adaptive-friction":
        return True, "dH_z/dt <= 0 with the true friction in H_z (Prop. 1, eq. 27)", "H_z"
    if key == "adaptive-potential":
        if np.any(fr != 0):
            return False, "Prop. 2 is derived without friction; with friction dHd/dt has no sign", "Hd"
        return True, "dHd/dt = -p^T Md^-1 Rd Md^-1 p <= 0 (Prop. 2, eq. 41)", "Hd"
    if key == "adaptive-potential-st":
        return (False, "Prop. 3: dH_z/dt = ... - theta_tilde^T Psi4 theta_tilde and Psi4 is state dependent "
                "(indefinite at the target), so no sublevel set is certified invariant", "H_z")
    return False, f"no certificate is known for controller {key!r}", ""


def _storage_function(controller, plant):
    import jax

    from idapbc.control.compile import compile_loop

    loop = compile_loop(plant, controller)
    prm = np.asarray(plant.parameter_vector())
    f = jax.jit(lambda y: loop.storage(y, prm))
    k = controller.n_states
    th = np.asarray(loop.theta(prm), float)

    def call(y):
        y = np.asarray(y, float)
        if y.size == 2 * controller.system.n and k:
            y = np.concatenate([y, th if th.size == k else np.zeros(k)])
        return float(f(y))

    return call


def _component(mask: np.ndarray, seed: tuple) -> np.ndarray:
    from scipy import ndimage

    if not mask[seed]:
        return np.zeros_like(mask)
    lab, _ = ndimage.label(mask)
    return lab == lab[seed]


def certified_basin(controller, plant=None, *, box=None, resolution: int = RESOLUTION, analysis=None) -> BasinEstimate:
    """Certified basin estimate ``{H < c*}`` (module docstring) for ``controller`` on ``plant``
    (default: the nominal plant without friction).  ``box`` as in
    :func:`idapbc.design.critical_points.analyse_vd` (default |q_i| <= 4 pi for angles)."""
    from idapbc.design.critical_points import analyse_vd, default_box, vd_functions
    from idapbc.model.systems.plant import Plant

    plant = Plant.of(controller.system) if plant is None else plant
    ok, reason, storage = _certificate(controller, plant)
    if not ok:
        return BasinEstimate(False, reason, controller.key, storage)
    design = controller.design
    n = design.system.n
    if n > 3:
        return BasinEstimate(False, f"the grid estimate supports up to 3 coordinates, this system has {n}",
                             controller.key, storage)
    box = default_box(design) if box is None else box
    an = analysis if analysis is not None else analyse_vd(design, box)
    box = an.box
    res = resolution if n == 2 else (max(11, int(round(resolution ** (2 / 3)))) if n == 3 else 20 * resolution)
    axes = tuple(np.linspace(lo, hi, res) for lo, hi in box)
    _f, _g, _h, fvec, *_ = vd_functions(design)
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    V = np.asarray(fvec(grid), float) - an.Vd_qe
    seed = tuple(int(np.argmin(np.abs(a - v))) for a, v in zip(axes, design.q_e))
    others = [p for p in an.points if not p.is_target]
    cells = [tuple(int(np.argmin(np.abs(a - v))) for a, v in zip(axes, p.q)) for p in others]

    def blocked(c: float) -> bool:
        comp = _component(V < c, seed)
        edge = any(np.any(np.take(comp, 0, axis=i)) or np.any(np.take(comp, -1, axis=i)) for i in range(n))
        return edge or any(comp[cell] for cell in cells)

    lo_c, hi_c = 0.0, float(np.nanmax(V))
    if not blocked(hi_c):  # pragma: no cover - the whole box is one valley without other critical points
        hi_c = hi_c * (1 + 1e-9)
    for _ in range(80):
        mid = 0.5 * (lo_c + hi_c)
        if blocked(mid):
            hi_c = mid
        else:
            lo_c = mid
        if hi_c - lo_c <= 1e-9 * max(1.0, abs(hi_c)):
            break
    comp_hi = _component(V < hi_c * (1 + 1e-6) + 1e-12, seed)
    swallowed = [(p.Vd_shifted, p) for p, cell in zip(others, cells) if comp_hi[cell]]
    candidates = []
    edge = np.zeros_like(comp_hi)
    for i in range(n):
        for j in (0, -1):
            sl: list[slice | int] = [slice(None)] * n
            sl[i] = j
            edge[tuple(sl)] = True
    edge &= comp_hi
    if edge.any():
        # The component first reaches the boundary at the bisected level (a minimax value).
        k = np.unravel_index(np.argmin(np.where(edge, V, np.inf)), V.shape)
        candidates.append((lo_c, {"kind": "box boundary", "q": [float(a[i]) for a, i in zip(axes, k)],
                                  "Vd_minus_Vd_qe": lo_c}))
    for v, p in swallowed:
        if v > 0:
            candidates.append((v, {"kind": p.kind, "q": list(p.q), "Vd_minus_Vd_qe": v}))
    if not candidates:  # pragma: no cover - nothing blocks the growth inside the grid
        candidates.append((hi_c, {"kind": "grid level", "q": list(design.q_e), "Vd_minus_Vd_qe": hi_c}))
    c_star, limit = min(candidates, key=lambda c: c[0])
    c_star = min(c_star, hi_c)
    mask = _component(V < c_star, seed)
    extra = {"grid_level": hi_c, "resolution": res,
             "note": "q-space set: the component of {Vd - Vd(q_e) < c*} around q_e; a state is certified "
                     "when its storage is below c* and its q is in that set"}
    return BasinEstimate(True, reason, controller.key, storage, float(c_star), limit, box, axes, V, mask, an,
                         _storage_function(controller, plant), tuple(design.q_e), extra)


_COLOURS = {"converged": "tab:green", "settled_elsewhere": "tab:orange", "diverging": "tab:red",
            "oscillating": "tab:purple", "not_settled": "tab:olive", "failed": "black"}
_MARKERS = {"minimum": "o", "saddle": "x", "maximum": "^", "degenerate": "s"}


def plot_basin(est: BasinEstimate, *, empirical: tuple[Sequence, Sequence[str]] | None = None, ax=None):
    """Vd contours, critical points and the certified set in q space (2 coordinates), with an
    optional empirical basin ``(q0 points (N, 2), verdicts (N,))`` on top.  Returns the Figure."""
    from matplotlib.figure import Figure

    fig = None
    if ax is None:
        fig = Figure(figsize=(7, 6))
        ax = fig.add_subplot(1, 1, 1)
    if est.Vd_grid is None or len(est.axes) != 2:
        ax.text(0.5, 0.5, est.format(), ha="center", va="center", wrap=True, fontsize=9, transform=ax.transAxes)
        ax.set_axis_off()
        return fig if fig is not None else ax.figure
    a1, a2 = est.axes
    V = est.Vd_grid
    assert est.mask is not None  # set with Vd_grid
    ax.contour(a1, a2, V.T, levels=30, linewidths=0.5, colors="gray")
    ax.contourf(a1, a2, est.mask.T.astype(float), levels=[0.5, 1.5], colors=["tab:green"], alpha=0.25)
    ax.contour(a1, a2, est.mask.T.astype(float), levels=[0.5], colors=["tab:green"], linewidths=1.5)
    for p in est.analysis.points:
        ax.plot(p.q[0], p.q[1], _MARKERS.get(p.kind, "."), color="k" if not p.is_target else "tab:green", ms=6,
                mfc="none" if p.kind == "minimum" else None)
    if empirical is not None:
        pts = np.asarray(empirical[0], float)
        verdicts = np.asarray(empirical[1], dtype=object)
        for v in sorted(set(verdicts.tolist())):
            sel = verdicts == v
            ax.plot(pts[sel, 0], pts[sel, 1], ".", ms=3, color=_COLOURS.get(v, "gray"), label=v)
        ax.legend(loc="upper right", fontsize=7)
    names = est.analysis.coordinate_names
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.set_title(f"{est.controller}: certified set {{{est.storage} < {est.c_star:.4g}}} (green); "
                 "o min, x saddle, ^ max", fontsize=9)
    return fig if fig is not None else ax.figure
