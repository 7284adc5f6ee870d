"""Positive (semi)definiteness of a matrix function over a box, without trusting a few samples.

Sampling 64 random points misses an M(q) that is indefinite on a small region.  Two
routes, cheapest first:

* **proof** (symmetric, n <= 3, entries polynomial in sin/cos of the variables): every leading
  principal minor is expanded as a polynomial in independent symbols S_i = sin, C_i = cos and
  bounded below by ``c_0 - sum |c_k|`` (each monomial lies in [-1, 1]).  All bounds > 0 proves
  positive definiteness everywhere (Sylvester's criterion); the bound is conservative, so a
  failure falls through to
* **search**: the smallest eigenvalue on a dense grid of the variables the matrix depends on
  (plus random points), then a bounded local minimisation (scipy L-BFGS-B) from the worst
  points.  Not a proof, and reported as such.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from idapbc.core._pd import PD_RTOL, require_definite_start, start_problem  # noqa: F401  (SymPy-free: the warm plans use them)
from idapbc.core.lambdify import numpy_function
from idapbc.core.symbolic import Matrix
from idapbc.core.zerotest import _OverBudget, _trig_reduce

_SINGULAR = -1e300  # the objective where an entry is not finite

#: Most grid points of the dense search, and local minimisations started from the worst ones.
GRID_POINTS = 4096
LOCAL_STARTS = 4


@dataclass(frozen=True)
class Definiteness:
    """Outcome of :func:`check_definite`.

    ``min_eig`` is the smallest eigenvalue found (or the proven lower bound of the leading
    minors when ``proven``), ``point`` where the search found it, ``method`` how it was decided.
    """

    ok: bool
    proven: bool
    min_eig: float
    scale: float
    point: dict
    method: str

    def describe(self) -> str:
        if self.proven and self.method != "constant matrix":
            return f"{self.method}; smallest minor bound {self.min_eig:.6g}"
        where = ", ".join(f"{k}={v:.4g}" for k, v in self.point.items())
        return f"{self.method}; smallest eigenvalue {self.min_eig:.6g}" + (f" at {where}" if where else "")


def _minor_bound(minor: sp.Expr, variables: Sequence[sp.Symbol], deadline: float | None = None,
                 max_terms: int | None = None) -> float | None:
    """Lower bound of a trigonometric polynomial with numeric coefficients, or None (also when
    the expansion runs past ``deadline`` or ``max_terms``: ``cos(q1 - 0.7)**1000`` expands to
    1001 terms whose bound is useless anyway)."""
    try:
        num, den, _ = _trig_reduce(minor, variables, deadline, max_terms)
    except _OverBudget:
        return None
    if den.free_symbols or num.free_symbols & set(variables):
        return None  # a rational function, or q outside sin/cos: no cheap bound
    try:
        den_v = float(den)
    except TypeError:
        return None
    if num.free_symbols:
        poly = sp.Poly(num, *sorted(num.free_symbols, key=sp.default_sort_key))
        c0 = 0.0
        rest = 0.0
        for monom, coeff in poly.terms():
            c = float(coeff)
            if all(e == 0 for e in monom):
                c0 += c
            elif all(e % 2 == 0 for e in monom):
                rest += min(c, 0.0)  # an even monomial lies in [0, 1]
            else:
                rest -= abs(c)
        low = c0 + rest
    else:
        low = float(num)
    return low / den_v if den_v > 0 else None


@lru_cache(maxsize=64)
def inertia_function(system):
    """M(q) of ``system`` as a vectorised NumPy function of ``(q, parameter values)`` (last axes)."""
    return numpy_function([system.q, system.parameter_symbols], system.M)


def check_start(system, q0s, values) -> None:
    """Raise :class:`SimulationInputError` unless M(q) is positive definite at every start coordinate
    (rows of ``q0s``) for the parameter values (rows of ``values``, or one row)."""
    q0s = np.atleast_2d(np.asarray(q0s, dtype=float))
    vals = np.atleast_2d(np.asarray(values, dtype=float))
    k = max(q0s.shape[0], vals.shape[0])
    with np.errstate(all="ignore"):
        mats = np.broadcast_to(inertia_function(system)(q0s, vals), (k, system.n, system.n))
    require_definite_start(mats, np.broadcast_to(q0s, (k, system.n)), [v.name for v in system.q])


def check_definite(mat, variables: Sequence[sp.Symbol], lows, highs, *, semidefinite: bool = False,
                   seed: int = 0, grid: int = GRID_POINTS, tol: float | None = None,
                   points=None) -> Definiteness:
    """Decide whether the numeric-coefficient matrix function ``mat(variables)`` is positive
    definite (smallest eigenvalue above ``tol`` times its size; default :data:`PD_RTOL`) or, with
    ``semidefinite``, PSD down to ``-tol`` times its size (default 0) on the box [lows, highs].
    ``points``: states (one value per variable) where the matrix must also be finite, e.g. q_e and x0."""
    if tol is None:
        tol = 0.0 if semidefinite else PD_RTOL
    mat = Matrix(mat)
    variables = list(variables)
    lows, highs = np.asarray(lows, dtype=float), np.asarray(highs, dtype=float)
    dep = [i for i, v in enumerate(variables) if mat.has(v)]
    names = [v.name for v in variables]
    n = mat.rows
    if not dep:
        vals = np.array(mat.evalf(), dtype=complex)
        if np.abs(vals.imag).max(initial=0.0) > 0 or not np.all(np.isfinite(vals.real)):
            return Definiteness(False, False, float("nan"), float("nan"), {}, "constant matrix, not real")
        arr = vals.real
        eig = np.linalg.eigvalsh((arr + arr.T) / 2)
        scale = float(np.abs(eig).max(initial=0.0))
        ok = eig.min() >= -tol * max(scale, 1.0) if semidefinite else eig.min() > tol * max(scale, 1.0)
        return Definiteness(bool(ok), True, float(eig.min()), scale, {}, "constant matrix")
    sym = [variables[i] for i in dep]
    # A pole (an infinite entry) at the origin, the box's centre or a given point is never definite,
    # whatever the minors' bounds around it say.
    probe = [np.zeros(len(variables)), (lows + highs) / 2] + [np.asarray(p, float) for p in (points or ())]
    for x in probe:
        vals = mat.subs({v: float(x[i]) for i, v in enumerate(variables)})
        try:
            arr = np.array(vals.evalf(), dtype=complex)
        except (TypeError, ValueError):
            arr = np.array([[np.nan]])
        if not np.all(np.isfinite(arr)) or np.abs(arr.imag).max(initial=0.0) > 0:
            at = {names[i]: float(x[i]) for i in dep}
            return Definiteness(False, False, float("nan"), float("nan"), at,
                                "an entry is not finite (a pole) or not real there")
    if not semidefinite and n <= 3 and sum(sp.count_ops(e) for e in mat) <= 400:
        from idapbc.core import defaults

        # The proof is the cheap route: bounded by its own budget, then the search decides.
        deadline = time.monotonic() + defaults.DEFINITENESS_PROOF_TIMEOUT_S
        bounds = []
        for k in range(1, n + 1):
            bound = _minor_bound(mat[:k, :k].det(method="berkowitz"), sym, deadline, defaults.SYMBOLIC_MAX_OPS)
            bounds.append(bound)
            if bound is None or bound <= 0:
                break
        proven = [b for b in bounds if b is not None and b > 0]
        at0 = np.array(mat.subs({v: 0 for v in sym}).evalf(), dtype=float) if len(proven) == n else None
        with np.errstate(over="ignore"):  # a size beyond 1e308 ** (1/n): the proof's threshold is inf
            need = tol * np.float64(max(float(np.abs(at0).max()), 1.0)) ** n if at0 is not None else np.inf
        if at0 is not None and min(proven) > need:
            return Definiteness(True, True, float(min(proven)), float(np.abs(at0).max()), {},
                                "proven: leading principal minors bounded below with |sin|, |cos| <= 1")
    f = numpy_function([sym], mat)
    lo, hi = lows[dep], highs[dep]
    k = len(dep)
    per = max(2, int(round(grid ** (1.0 / k))))
    if per ** k <= grid and k <= 4:
        axes = [np.linspace(a, b, per) for a, b in zip(lo, hi)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, k)
    else:
        pts = np.empty((0, k))
    rng = np.random.default_rng(seed)
    pts = np.vstack([pts, rng.uniform(lo, hi, size=(max(256, grid // 4), k))])

    def smallest(x):
        m = np.asarray(f(x), dtype=float)
        if not np.all(np.isfinite(m)):
            return _SINGULAR
        return float(np.linalg.eigvalsh((m + m.T) / 2)[0])

    mats = np.asarray(f(pts), dtype=float)
    finite = np.isfinite(mats).all(axis=(-1, -2))
    eig = np.full(len(pts), -np.inf)
    if finite.any():
        sm = mats[finite]
        eig[finite] = np.linalg.eigvalsh((sm + np.swapaxes(sm, -1, -2)) / 2)[:, 0]
    scale = float(np.abs(mats[finite]).max(initial=1.0)) if finite.any() else float("nan")
    order = np.argsort(eig)
    best_x, best = pts[order[0]], float(eig[order[0]])
    if np.isfinite(best):
        from scipy.optimize import minimize

        for j in order[:LOCAL_STARTS]:
            res = minimize(lambda x: float(smallest(x)), pts[j], method="L-BFGS-B",
                           bounds=list(zip(lo, hi)), options={"maxiter": 60})
            if res.fun > _SINGULAR and res.fun < best:
                best, best_x = float(res.fun), res.x
    point = {names[i]: float(x) for i, x in zip(dep, best_x)}
    limit = tol * max(scale, 1.0) if np.isfinite(scale) else 0.0
    ok = bool(np.isfinite(best) and (best >= -limit if semidefinite else best > limit))
    method = (f"searched: {len(pts)} grid/random points and {LOCAL_STARTS} local minimisations of the "
              "smallest eigenvalue (not a proof)")
    if not np.isfinite(best):
        method += "; non-finite entries (singular) found"
    return Definiteness(ok, False, best, scale, point, method)
