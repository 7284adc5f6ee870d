"""Grids of q fitted to a sublevel set of Hd, and the bound on |u| over the set at one level.

A grid is axis-aligned in rotated coordinates ``q = q_e + R s`` (R orthogonal: the principal
axes of the set, so that a thin diagonal set, like the Acrobot's near its target, fills its
grid).  At each node the fibre maxima of :mod:`idapbc.analysis.basin_fibre` bound |u_i| over
the momentum ellipsoid exactly; between nodes, with h_j the spacing along s_j and a state
(q', p) of the set whose nearest node is q (|s'_j - s_j| <= h_j / 2):

* level margin: ``Hd(q, p) <= Hd(q', p) + sum_j h_j / 2 * max |dHd/ds_j| <= c + delta(q)``, the
  maximum taken over the 3^n neighbouring nodes and their fibres at their own levels
  ``c + delta``; delta is iterated (over-relaxed by 2 %) until ``delta >= sum_j ...`` holds at
  every node, so p lies in the node's fibre at level ``c + delta``;
* Lipschitz margin: ``|u_i(q', p)| <= |u_i(q, p)| + sum_j h_j / 2 * max |du_i/ds_j|`` (same
  neighbourhood, fibres at ``c + delta``).

``du/ds_j = sum_l R_lj du/dq_l`` and ``dHd/ds_j`` are quadratic in p like u, so their fibre
maxima are exact too.  What is not rigorous: the maximum of a derivative over a cell is taken
at the surrounding nodes (the error is second order in h), and the set's q-projection is a
grid component (nodes with Vd - Vd(q_e) below the level, diagonal neighbours connected).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from idapbc.errors import DesignError


def component(mask: np.ndarray, seed: tuple, diagonal: bool = True) -> np.ndarray:
    """The component of ``mask`` holding ``seed``.  ``diagonal``: diagonal neighbours connect (the
    nearest nodes of a connected set of q form such a set: the node cover of the set); without,
    face neighbours only, as :func:`idapbc.analysis.basin.certified_basin` draws the set itself
    (a diagonal step can cross a saddle between two nodes)."""
    from scipy import ndimage

    if not mask[seed]:
        return np.zeros_like(mask)
    structure = np.ones((3,) * mask.ndim, bool) if diagonal else None
    lab, _ = ndimage.label(mask, structure=structure)
    return lab == lab[seed]


def neighbour_max(x: np.ndarray) -> np.ndarray:
    """Maximum over each node's 3^n neighbourhood (itself included)."""
    from scipy import ndimage

    return ndimage.maximum_filter(x, size=3, mode="nearest")


class Setup:
    """Compiled pieces of a design: Vd - Vd(q_e), Md, Hd (eq. 4), u (eqs. 7-10) and the quadratic
    parts in p of u, du/dq_l and dHd/dq_l (families ``0..m-1``, ``m + i n + l``, ``m + m n + l``)."""

    def __init__(self, design):
        from idapbc.analysis.basin_fibre import coefficient_function, quadratic_residual
        from idapbc.core.lambdify import numpy_function
        from idapbc.core.symbolic import Matrix
        from idapbc.design.critical_points import vd_functions

        s = design.system
        self.n, self.m, self.q_e = s.n, s.m, np.asarray(design.q_e, float)
        u = design.numeric(design.u)
        exprs = [u[i] for i in range(s.m)]
        exprs += [u[i].diff(ql) for i in range(s.m) for ql in s.q]
        exprs += list(design.numeric(design.grad_q_Hd))
        self.coef = coefficient_function(exprs, s.q, s.p)
        resid = quadratic_residual(exprs, s.q, s.p, self.coef, design.sample_states(16, seed=1))
        if not resid < 1e-8:  # J2 of higher degree in p
            raise DesignError(f"u is not quadratic in the momenta (relative residual {resid:.2g} of its quadratic "
                              "part): the ellipsoid bound does not apply")
        self.Vd = numpy_function([s.q], design.numeric(design.Vd_shifted))
        self.Md = numpy_function([s.q], design.numeric(design.Md))
        self.Hd = numpy_function([s.q, s.p], design.numeric(design.Hd))
        self.u_fn = numpy_function([s.q, s.p], Matrix(exprs[:s.m]))
        self.hessian = np.asarray(vd_functions(design)[2](self.q_e), float).reshape(s.n, s.n)
        self.names = [v.name for v in s.q] + [v.name for v in s.p]


@dataclass(eq=False)
class Grid:
    """Nodes ``q = q_e + R s`` (s on ``axes``, s = 0 at ``seed``) with the fibre data of every family
    (derivative families in s); nodes outside the certified box have V = inf (never in the set)."""

    R: np.ndarray
    axes: tuple
    h: np.ndarray
    q: np.ndarray
    V: np.ndarray
    L: np.ndarray
    Mdd: np.ndarray
    a: np.ndarray
    beta0: np.ndarray
    k0: np.ndarray
    vecs: np.ndarray
    seed: tuple

    def fibre(self, idx, level) -> tuple:
        """Bounds on max |f_k| over each node's fibre at ``level`` (scalar or per node) for the
        families ``idx``, and the maximising w (eigenbasis of each family's quadratic part)."""
        from idapbc.analysis.basin_fibre import fibre_abs_max

        r2 = 2.0 * (level - self.V)
        act = r2 > 0
        up = np.abs(self.a[..., idx])
        lo = up.copy()
        w = np.zeros(up.shape + (len(self.axes),))
        if act.any():
            up[act], lo[act], w[act] = fibre_abs_max(self.a[act][:, idx], self.beta0[act][:, idx],
                                                     self.k0[act][:, idx], np.sqrt(r2[act]))
        return up, lo, w

    def node(self, q) -> tuple | None:
        """Index of the node nearest to q (None outside the grid)."""
        s = self.R.T @ (np.asarray(q, float) - self.q[self.seed])
        idx = []
        for ax, h, v in zip(self.axes, self.h, s):
            if v < ax[0] - h / 2 or v > ax[-1] + h / 2:
                return None
            idx.append(int(np.argmin(np.abs(ax - v))))
        return tuple(idx)

    def state(self, k, i: int, w_all: np.ndarray, level: float) -> np.ndarray:
        """The momentum ``r L V w`` at node k for family i (w from :meth:`fibre` at ``level``)."""
        r = math.sqrt(max(2.0 * (level - self.V[k]), 0.0))
        return r * (self.L[k] @ (self.vecs[k][i] @ w_all[k][i]))


def build(setup: Setup, R: np.ndarray, box_s, res: int, base_box, domain=None) -> Grid:
    """Grid with about ``res`` points per axis over ``box_s`` (in s), shifted so that q_e is a node;
    nodes outside ``base_box`` or where ``domain(q)`` (bool array) is false are left out."""
    from idapbc.analysis.basin_fibre import ball_parts

    n, m = setup.n, setup.m
    axes, seed = [], []
    for lo, hi in box_s:
        h = (hi - lo) / (res - 1)
        i0, i1 = int(math.ceil(-lo / h - 1e-9)), int(math.ceil(hi / h - 1e-9))
        axes.append(h * np.arange(-i0, i1 + 1))
        seed.append(i0)
    S = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    q = setup.q_e + S @ R.T
    lo_b, hi_b = np.array(base_box, float).T
    inside = np.all((q >= lo_b) & (q <= hi_b), axis=-1)
    if domain is not None:
        inside &= domain(q)
    with np.errstate(all="ignore"):  # outside the box the expressions need not be defined
        V = np.where(inside, np.asarray(setup.Vd(q), float), np.inf)
        Md = np.asarray(setup.Md(q), float).reshape(*V.shape, n, n)
    Md = 0.5 * (Md + np.swapaxes(Md, -1, -2))
    # nodes where Md is not positive definite (the edge of a local design's box) are left out, like
    # those outside the box: Hd is no storage there
    pd = inside & np.all(np.isfinite(Md), axis=(-2, -1))
    pd[pd] = np.linalg.eigvalsh(Md[pd])[..., 0] > 0
    V = np.where(pd, V, np.inf)
    Md = np.where(pd[..., None, None], Md, np.eye(n))
    L = np.linalg.cholesky(Md)
    with np.errstate(all="ignore"):
        a, b, C = (np.where(pd.reshape(pd.shape + (1,) * k), np.nan_to_num(x), 0.0)
                   for k, x in zip((1, 2, 3), setup.coef(q)))
    # derivative families in s: d/ds_j = sum_l R_lj d/dq_l
    for start, count in ((m, m), (m + m * n, 1)):
        blk = slice(start, start + count * n)
        for x, extra in ((a, 0), (b, 1), (C, 2)):
            y = np.moveaxis(x, x.ndim - 1 - extra, -1)  # a view: writing y writes x
            part = y[..., blk]
            y[..., blk] = (part.reshape(*part.shape[:-1], count, n) @ R).reshape(part.shape)
    beta0, k0, vecs = ball_parts(b, C, L)
    return Grid(R, tuple(axes), np.array([ax[1] - ax[0] for ax in axes]), q, V, L,
                np.diagonal(Md, 0, -2, -1).copy(), a, beta0, k0, vecs, tuple(seed))


def evaluate(setup: Setup, g: Grid, c: float) -> dict:
    """The bound on |u| over the set at level c on grid g (module docstring), the sides of the grid
    the set reaches, and the attained maximum (a lower bound) at the nodes of the set at level c."""
    n, m = setup.n, setup.m
    iu, idu, ih = list(range(m)), list(range(m, m + m * n)), list(range(m + m * n, m + m * n + n))
    half = 0.5 * g.h
    delta = np.zeros_like(g.V)
    for _ in range(20):
        D, _lo, _w = g.fibre(ih, c + delta)
        need = np.sum([half[j] * neighbour_max(D[..., j]) for j in range(n)], axis=0)
        # only the set and its neighbours use delta (their fibres enter the neighbourhood maxima)
        near = neighbour_max(component(g.V < c + delta, g.seed))
        if np.all(need[near] <= delta[near]):
            break
        if np.max(need[near]) > c:  # the margin outgrows the level: the grid cannot resolve the set
            break
        delta = np.where(near, 1.02 * need, np.minimum(need, delta + c))  # over-relaxed: delta >= need will do
    if not np.all(need[near] <= delta[near]):
        return {"ok": False, "touch": [], "why": "the level margin between nodes does not settle below the level "
                "(the set's grid is too coarse, or the dilated set leaks past a saddle)"}
    level = c + delta
    S = component(g.V < level, g.seed)
    touch = [(j, side) for j in range(n) for side, sl in ((0, 0), (1, -1)) if np.take(S, sl, axis=j).any()]
    F, F_lo, _w = g.fibre(iu, level)
    G, _lo, _w = g.fibre(idu, level)
    margin = np.stack([np.sum([half[j] * neighbour_max(G[..., i * n + j]) for j in range(n)], axis=0)
                       for i in range(m)], -1)
    on = S[..., None]
    S0 = component(g.V < c, g.seed, diagonal=False)
    return {"ok": True, "touch": touch, "S": S, "S0": S0, "level": level,
            "worst": np.where(on, F + margin, -np.inf).reshape(-1, m).max(axis=0),
            "worst_nodes": np.where(on, F, -np.inf).reshape(-1, m).max(axis=0),
            "margin": np.where(on, margin, -np.inf).reshape(-1, m).max(axis=0),
            "attained": attained(setup, g, c),
            "level_margin": float(np.max(np.where(S, delta, 0.0))),
            "gap": float(np.max(np.where(on, F - F_lo, 0.0)))}


def attained(setup: Setup, g: Grid, c: float) -> np.ndarray:
    """Per input, the largest |u_i| at a state of the set at level c: a node of the grid component
    of {Vd - Vd(q_e) < c} and the maximiser on its fibre (a lower bound on the worst |u_i|)."""
    S0 = component(g.V < c, g.seed, diagonal=False)
    _up, lo, _w = g.fibre(list(range(setup.m)), c)
    return np.where(S0[..., None], lo, 0.0).reshape(-1, setup.m).max(axis=0)


def bbox_s(R: np.ndarray, q_e: np.ndarray, q: np.ndarray, pad) -> list:
    """Box in s holding the points q (rows), ``pad`` (per axis) plus 10 % of the width added per side."""
    s = (q - q_e) @ R
    lo, hi = s.min(axis=0) - pad, s.max(axis=0) + pad
    w = hi - lo
    return [(float(a - 0.1 * d), float(b + 0.1 * d)) for a, b, d in zip(lo, hi, w)]
