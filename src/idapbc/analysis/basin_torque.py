"""Certified catch basin under a torque bound: the largest sublevel set of Hd on which |u_i| <= u_max_i.

For classical IDA-PBC (control law ``u = u_es + u_di``, eqs. 7-10, Ryalat et al. 2021) on a plant
where :func:`idapbc.analysis.basin.certified_basin` certifies ``{Hd < c*}`` (dHd/dt <= 0, eq. 11),
:func:`catch_basin` returns the largest ``c <= c*`` such that on the component of
``{Hd <= c}`` containing (q_e, 0) (Hd of eq. 4, ``1/2 p^T Md^-1 p + Vd(q) - Vd(q_e)``) every
actuated input satisfies ``|u_i(q, p)| <= u_max_i``.  On that set the saturation
``clip(u, -u_max, u_max)`` of :class:`idapbc.model.systems.plant.Plant` is inactive, so the
saturated loop is the PCH loop (3), Hd does not increase and the set stays invariant: the
certified basin of the unsaturated loop carries over to the saturated one.

The worst |u| over the set is bounded on a grid of q (:mod:`idapbc.analysis.basin_grid`;
docs/basin.md derives the bound):

* at each node, the exact maximum of |u_i| over the momentum ellipsoid
  ``1/2 p^T Md^-1 p <= l - Vd(q) + Vd(q_e)`` (u is quadratic in p; Lagrangian dual bound of
  :mod:`idapbc.analysis.basin_fibre`, whose gap to a feasible point is reported);
* between nodes, a Lipschitz margin ``sum_j h_j / 2 * max |du_i/ds_j|`` and a level margin
  ``delta = sum_j h_j / 2 * max |dHd/ds_j|`` (maxima over the node's 3^n neighbourhood and
  their fibres), so that the fibres are taken at level ``c + delta``.

The grid follows the set's principal axes and is refitted to its box until the set fills
most of it, so a small or thin set is resolved.  ``c`` is bisected geometrically (relative
``rtol``); a second bisection finds ``c_upper``, the lowest level at which a state of the set
(a node and the maximiser on its fibre) has |u_i| > u_max_i, so the exact level lies in
``[c, c_upper]``.  Rigorous: the fibre maxima.  Resolution-limited: the derivative maxima
are taken at nodes (a second-order error in h), the q-set is a grid component, and c*
itself comes from :func:`certified_basin` (its grid and its critical-point search).

Covered: the classical IDA-PBC controller (``ida-pbc``).  The adaptive controllers of
Props. 1-3 have a state: their u depends on the estimate too, and the set they certify is in
(x, xi); they are refused with that reason.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from idapbc.analysis.basin import RESOLUTION, certified_basin
from idapbc.errors import DesignError, OptionError

#: Torque grid points per axis for 2 coordinates (3: 41, 1: 4001).
TORQUE_RESOLUTION = 201
#: Relative tolerance of the bisection on c.
RTOL = 1e-3
#: The grid is refitted to the set's box (3 nodes + 10 % per side) until that box fills this
#: fraction of the grid on every axis.
MIN_FILL = 0.7


def _limits(u_max, m: int) -> tuple:
    """Per-input bounds: one value (every input) or m values, each > 0 (inf: no bound)."""
    try:
        arr = np.atleast_1d(np.asarray(u_max, dtype=float)).ravel()
    except (TypeError, ValueError):
        raise OptionError(f"u_max must be a number or one number per actuated input ({m}), got {u_max!r:.60}") from None
    if arr.size == 1:
        arr = np.repeat(arr, m)
    if arr.size != m:
        raise OptionError(f"u_max must be one number or {m} (one per actuated input), got {arr.size}")
    if np.any(np.isnan(arr)) or np.any(arr <= 0):
        raise OptionError(f"u_max must be positive (inf: no bound), got {arr.tolist()}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True, eq=False)
class CatchBasin:
    """Result of :func:`catch_basin` (module docstring).  ``worst_u`` is the bound (node maxima plus
    the Lipschitz ``margin``); ``worst_u_nodes`` the exact fibre maxima at the nodes alone."""

    certified: bool
    reason: str
    controller: str
    u_max: tuple
    c: float | None = None
    c_basin: float | None = None
    c_upper: float | None = None
    limited_by: dict | None = None
    worst_u: tuple = ()
    worst_u_nodes: tuple = ()
    margin: tuple = ()
    level_margin: float = 0.0
    extent: dict = field(default_factory=dict)
    resolution: tuple = ()
    duality_gap: float = 0.0
    wall_s: float = 0.0
    method: str = ""
    worst_state: tuple = ()
    worst_u_attained: tuple = ()
    worst_state_u: tuple = ()
    basin: Any = None
    _grid: Any = None
    _mask: Any = None
    _hd: Any = None

    def contains(self, x) -> bool:
        """Whether the state x = (q, p) is in the set: Hd(x) <= c and the node nearest to q is in the
        set's grid component or next to it."""
        if not self.certified or self._grid is None:
            return False
        x = np.asarray(x, float)
        n = len(x) // 2
        k = self._grid.node(x[:n])
        if k is None or not self._mask[k]:
            return False
        h, c = float(self._hd(x[:n], x[n:])), float(self.c or 0.0)
        # at c = c* the set is {Hd < c*}: the critical point that limits c* lies on {Hd = c*}
        return bool(h < c if c == self.c_basin else h <= c)

    def to_dict(self) -> dict:
        """JSON-ready summary (``u_max`` entries without a bound are ``None``)."""
        out = {"certified": self.certified, "reason": self.reason, "controller": self.controller,
               "u_max": [v if math.isfinite(v) else None for v in self.u_max],
               "storage": "Hd (eq. 4) = 1/2 p^T Md^-1 p + Vd(q) - Vd(q_e)"}
        if self.certified:
            out.update({"c": self.c, "c_basin": self.c_basin, "c_upper": self.c_upper, "limited_by": self.limited_by,
                        "worst_u": list(self.worst_u), "worst_u_nodes": list(self.worst_u_nodes),
                        "worst_u_attained": list(self.worst_u_attained), "worst_state": list(self.worst_state),
                        "worst_state_abs_u": list(self.worst_state_u),
                        "margin": {"lipschitz": list(self.margin), "level": self.level_margin},
                        "extent": self.extent, "resolution": list(self.resolution), "duality_gap": self.duality_gap,
                        "method": self.method, "wall_s": self.wall_s})
        return out

    def format(self) -> str:
        """A few lines: c and what limits it, the extent, the worst |u| and the method."""
        bound = ", ".join(f"{v:g}" for v in self.u_max)
        if not self.certified:
            return f"no certified catch basin under |u| <= {bound}: {self.reason}"
        lim = self.limited_by or {}
        if lim.get("kind") == "torque bound":
            why = f"limited by the torque bound on input {lim['input'] + 1} (without it c* = {self.c_basin:.6g})"
            if self.c_upper is not None:
                why += f"; the exact level is below {self.c_upper:.6g} (a state there has |u| > u_max)"
        else:
            where = ", ".join(f"{v:.4f}" for v in lim.get("q", []))
            why = (f"the torque bound is not binding: c = c* of the certified basin, limited by the "
                   f"{lim.get('kind', '?')}" + (f" at q = ({where})" if where else ""))
        lines = [f"catch basin under |u| <= {bound}: {{Hd <= c}} with c = {self.c:.6g} (Hd = 0 at the target), {why}"]
        if not self.extent:
            lines.append(f"  {self.reason}")
            return "\n".join(lines)
        lines.append("  extent (grid estimate): " + "; ".join(f"{k} in [{lo:.5g}, {hi:.5g}]"
                                                              for k, (lo, hi) in self.extent.items()))
        lines.append("  worst |u| in the set <= " + ", ".join(
            f"{w:.5g} (max at the nodes {v:.5g}, largest Lipschitz margin {m:.3g}; a state of the set attains {a:.5g})"
            for w, v, m, a in zip(self.worst_u, self.worst_u_nodes, self.margin, self.worst_u_attained))
            + f"; level margin {self.level_margin:.3g}")
        res = " x ".join(str(r) for r in self.resolution)
        lines.append(f"  method: {self.method}; {res} nodes; {self.wall_s:.1f} s")
        return "\n".join(lines)


class _Search:
    """Grids fitted to the set at each tested level, and the bound there (cached by level)."""

    def __init__(self, setup, est, res: int):
        self.setup, self.est, self.res = setup, est, res
        self.base_box = tuple(tuple(b) for b in est.box)
        self.base_seed = tuple(int(np.argmin(np.abs(a - v))) for a, v in zip(est.axes, setup.q_e))
        self.grids: dict = {}
        self.results: dict = {}
        self.attained: dict = {}
        # every tested set lies in the certified component C_{c*}: nodes farther than one cell of
        # the certified basin's grid from it are left out (at c near c*, a node cover reaching past
        # the limiting saddle would otherwise spill into the next valley)
        from idapbc.analysis.basin_grid import neighbour_max

        self.allowed = neighbour_max(est.mask)
        self.base_lo = np.array([a[0] for a in est.axes])
        self.base_h = np.array([a[1] - a[0] for a in est.axes])

    def domain(self, q: np.ndarray) -> np.ndarray:
        idx = np.rint((q - self.base_lo) / self.base_h).astype(int)
        idx = np.clip(idx, 0, np.array(self.allowed.shape) - 1)
        return self.allowed[tuple(np.moveaxis(idx, -1, 0))]

    def grid(self, R, box):
        from idapbc.analysis.basin_grid import build

        key = (np.round(R, 12).tobytes(), tuple(np.round(np.asarray(box, float).ravel(), 12)))
        if key not in self.grids:
            self.grids[key] = build(self.setup, R, box, self.res, self.base_box, self.domain)
        return self.grids[key]

    def frame(self, c: float):
        """Rotation (the principal axes of the set on the certified basin's grid, or of the Hessian of
        Vd at q_e while that grid resolves no more than a few nodes of it) and a first box in s."""
        from idapbc.analysis.basin_grid import bbox_s, component

        est, q_e = self.est, self.setup.q_e
        comp = component(est.Vd_grid < c, self.base_seed, diagonal=False)
        if comp.sum() >= 30:
            pts = np.stack(np.meshgrid(*est.axes, indexing="ij"), axis=-1)[comp]
            _lam, R = np.linalg.eigh(np.cov((pts - q_e).T).reshape(len(q_e), len(q_e)))
            pad = 3 * float(np.sqrt(sum((a[1] - a[0]) ** 2 for a in est.axes)))
            return R, bbox_s(R, q_e, pts, pad)
        lam, R = np.linalg.eigh(0.5 * (self.setup.hessian + self.setup.hessian.T))
        half = 1.3 * np.sqrt(2 * c / np.maximum(lam, 1e-300))
        return R, [(-float(x), float(x)) for x in half]

    def fits(self, g, c: float) -> bool:
        """Whether the set at level c fills most of grid g without reaching its sides."""
        from idapbc.analysis.basin_grid import bbox_s, component

        S0 = component(g.V < c, g.seed, diagonal=False)
        S0[g.seed] = True
        if any(np.take(S0, sl, axis=j).any() for j in range(S0.ndim) for sl in (0, -1)):
            return False
        new = bbox_s(g.R, self.setup.q_e, g.q[S0], 3 * g.h)
        return all(hi - lo >= MIN_FILL * (ax[-1] - ax[0]) for (lo, hi), ax in zip(new, g.axes))

    def grid_for(self, c: float):
        """The grid of the nearest level already tested if the set at c fits it, else a new frame
        refitted until the set fills it."""
        from idapbc.analysis.basin_grid import bbox_s, component

        if self.results:
            near = min(self.results, key=lambda x: abs(math.log(x / c)))
            g = self.results[near]["grid"]
            if self.fits(g, c):
                return g
        R, box = self.frame(c)
        g = self.grid(R, box)
        for _ in range(8):
            if self.fits(g, c):
                break
            S0 = component(g.V < c, g.seed, diagonal=False)
            S0[g.seed] = True
            g = self.grid(R, bbox_s(R, self.setup.q_e, g.q[S0], 3 * g.h))
        return g

    def test(self, c: float) -> dict:
        """The bound on |u| over the set at level c, on a grid widened until the set (with its level
        margin) stays off the grid's sides."""
        from idapbc.analysis.basin_grid import evaluate

        if c in self.results:
            return self.results[c]
        g = self.grid_for(c)
        r = evaluate(self.setup, g, c)
        for _ in range(12):
            if not (r["ok"] and r["touch"]):
                break
            box = [[float(ax[0]), float(ax[-1])] for ax in g.axes]
            for j, side in r["touch"]:
                box[j][side] += 0.5 * (box[j][1] - box[j][0]) * (1 if side else -1)
            g = self.grid(g.R, box)
            r = evaluate(self.setup, g, c)
        if r["ok"] and r["touch"]:
            r = {"ok": False, "why": "the set's grid could not be widened to hold it"}
        r["grid"] = g
        self.results[c] = r
        return r

    def passes(self, c: float, u_max) -> bool:
        r = self.test(c)
        return bool(r["ok"] and np.all(r["worst"] <= u_max))

    def exceeds(self, c: float, u_max) -> bool:
        """Whether a state of the set at level c (at a node, p on its fibre) has |u_i| > u_max_i."""
        from idapbc.analysis.basin_grid import attained

        if c not in self.attained:
            self.attained[c] = attained(self.setup, self.grid_for(c), c)
        return bool(np.any(self.attained[c] > u_max))


def _bisect(pred, lo: float, hi: float, rtol: float) -> tuple[float, float]:
    """Geometric bisection: pred(lo) true, pred(hi) false, until hi / lo - 1 <= rtol."""
    while hi / lo - 1 > rtol:
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if pred(mid) else (lo, mid)
    return lo, hi


def catch_basin(controller, plant=None, *, u_max=None, box=None, resolution: int = RESOLUTION,
                torque_resolution: int | None = None, analysis=None, basin=None, rtol: float = RTOL) -> CatchBasin:
    """Largest c <= c* with |u_i| <= u_max_i on the component of {Hd <= c} at the target (module
    docstring).  ``u_max``: one bound for every input or one per input (inf: none; default: the
    plant's ``u_max``).  ``box``,
    ``resolution``, ``analysis`` go to :func:`certified_basin` (or pass its result as ``basin``);
    ``torque_resolution``: grid points per axis of the set's own grid."""
    from idapbc.analysis.basin_grid import Setup

    t0 = time.perf_counter()
    key = controller.key
    if u_max is None:
        u_max = getattr(plant, "u_max", None)
        if u_max is None:
            raise OptionError("u_max: give the torque bound, or a plant with u_max set")
    limits = _limits(u_max, controller.system.m)
    if key != "ida-pbc":
        return CatchBasin(False, f"the torque-bounded basin covers classical IDA-PBC (eqs. 7-10) only; {key}'s "
                          "input also depends on its estimate, which the set would have to bound", key, limits)
    n = controller.system.n
    res = torque_resolution or (TORQUE_RESOLUTION if n == 2 else 41 if n == 3 else 4001)
    if isinstance(res, bool) or not isinstance(res, int) or res < 11:
        raise OptionError(f"torque_resolution must be an integer >= 11, got {res!r}")
    if not (isinstance(rtol, float) and 0 < rtol < 1):
        raise OptionError(f"rtol must be a number in (0, 1), got {rtol!r}")
    est = basin if basin is not None else certified_basin(controller, plant, box=box, resolution=resolution,
                                                          analysis=analysis)
    if not est.certified:
        return CatchBasin(False, est.reason, key, limits, basin=est)
    try:
        setup = Setup(controller.design)
    except DesignError as exc:
        return CatchBasin(False, str(exc), key, limits, basin=est)
    search, um = _Search(setup, est, res), np.asarray(limits)
    u_e = np.abs(np.asarray(setup.u_fn(setup.q_e, np.zeros(n)), float).ravel())
    if np.any(u_e > um):  # the input that holds the target (gravity compensation, say) is over the bound
        return CatchBasin(False, "the input at the target itself exceeds the bound: |u(q_e, 0)| = "
                          + ", ".join(f"{v:.6g}" for v in u_e), key, limits, c_basin=est.c_star, basin=est)
    assert est.c_star is not None  # a certified estimate carries its level
    c_b, limited, c_up = float(est.c_star), est.limited_by, None
    if all(math.isinf(v) for v in limits) or search.passes(c_b, um):
        c = c_b
    else:
        hi, lo = c_b, c_b / 4
        for _ in range(80):
            if search.passes(lo, um):
                break
            hi, lo = lo, lo / 4
        else:  # pragma: no cover - the set shrinks to the target, where |u| is within the bound
            return CatchBasin(False, "no level passes the torque bound", key, limits, c_basin=c_b, basin=est)
        c, hi = _bisect(lambda x: search.passes(x, um), lo, hi, rtol)
        r_hi = search.test(hi)
        ratio = r_hi["worst"] / um if r_hi["ok"] else np.ones_like(um)
        limited = {"kind": "torque bound", "input": int(np.argmax(ratio)), "u_max": list(limits)}
        # an upper bound on the exact c: the lowest level where a state of the set exceeds the bound
        top = hi
        while not search.exceeds(top, um) and top < c_b:
            top = min(2 * top, c_b)
        if search.exceeds(top, um):
            lo2 = hi
            if not search.exceeds(lo2, um):
                lo2, top = _bisect(lambda x: not search.exceeds(x, um), lo2, top, rtol)
            else:
                top = lo2
            c_up = top
    r = search.test(c)
    return _result(setup, est, r, c, c_b, c_up, limited, limits, key, time.perf_counter() - t0)


def _result(setup, est, r, c, c_b, c_up, limited, limits, key, wall) -> CatchBasin:
    """The result at the accepted level: extents and the attained |u| from the grid set at level c
    itself (nodes with Vd - Vd(q_e) < c), the bound from the dilated one."""
    if not r["ok"]:
        if c == c_b and all(math.isinf(v) for v in limits):
            return CatchBasin(True, f"{est.reason}; |u| over the set not bounded: {r['why']}", key, limits, c=c,
                              c_basin=c_b, limited_by=est.limited_by, basin=est)
        return CatchBasin(False, r["why"], key, limits, c_basin=c_b, basin=est)
    from idapbc.analysis.basin_grid import neighbour_max

    g, S0 = r["grid"], r["S0"]
    n, m = setup.n, setup.m
    ext = {}
    reach = np.abs(g.R) @ (g.h / 2)  # a cell's half-extent along each q_i
    qs = g.q[S0]
    for j, (blo, bhi) in enumerate(est.box):
        ext[setup.names[j]] = [float(max(qs[:, j].min() - reach[j], blo)), float(min(qs[:, j].max() + reach[j], bhi))]
    r2 = np.where(S0, 2.0 * np.maximum(c - g.V, 0.0), 0.0)
    for j in range(n):  # max p_j over the ellipsoid 1/2 p^T Md^-1 p <= r^2 / 2: r sqrt(Md_jj)
        pm = float(np.sqrt(np.max(r2 * g.Mdd[..., j])))
        ext[setup.names[n + j]] = [-pm, pm]
    # the state of the set where |u_i| is largest at the nodes: its |u| is a lower bound on the worst
    _up, lo, w = g.fibre(list(range(m)), c)
    i = int(np.argmax(r["attained"] / np.asarray(limits))) if np.all(np.isfinite(limits)) else \
        int(np.argmax(r["attained"]))
    k = np.unravel_index(np.argmax(np.where(S0, lo[..., i], -np.inf)), S0.shape)
    q, p = g.q[k], g.state(k, i, w, c)
    u_state = np.abs(np.asarray(setup.u_fn(q, p), float).ravel())
    method = (f"exact max of |u| over each node's momentum ellipsoid (Lagrangian dual, gap {r['gap']:.1e}) + "
              f"Lipschitz margin from du/dq at the 3^{n} neighbours, on a grid along the set's principal axes")
    return CatchBasin(True, est.reason, key, limits, c, c_b, c_up, limited, tuple(map(float, r["worst"])),
                      tuple(map(float, r["worst_nodes"])), tuple(map(float, r["margin"])), r["level_margin"], ext,
                      tuple(len(a) for a in g.axes), r["gap"], wall, method,
                      tuple(map(float, np.concatenate([q, p]))), tuple(map(float, r["attained"])),
                      tuple(map(float, u_state)), est, g, neighbour_max(S0), setup.Hd)
