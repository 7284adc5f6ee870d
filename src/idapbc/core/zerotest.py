"""The exact zero test of SymPy expressions and its numeric fallback certificate.

:func:`simplify_residual` is the workhorse of every verification in the package: it turns
trigonometric expressions of the coordinates into rational functions of sine/cosine symbols
(:func:`_trig_reduce`), reduces the numerator modulo ``sin^2 + cos^2 = 1`` and only falls back
to :func:`sympy.simplify` when that fails, which keeps verification fast; past its budgets the
answer is the 30-digit evaluation at random points of :func:`numeric_zero_certificate`, flagged
as not proven (:class:`ZeroTest`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy as sp
from sympy import ImmutableMatrix as Matrix

from idapbc.core.symbolic import as_expr

# --------------------------------------------------------------------------- exact zero test

@dataclass(frozen=True)
class ZeroTest:
    """Outcome of :func:`simplify_residual`.

    ``exact`` is True when the residual simplifies to exactly zero; ``rounding`` is True
    when it is zero up to floating-point coefficients below ``1e-12`` relative size
    (models typed with decimal numbers); ``residual`` is the simplified residual.
    ``numeric`` is set when the symbolic work exceeded its budget and the residual was found
    zero only at ``numeric`` random points (not proven); ``budget`` says which budget.
    """

    exact: bool
    rounding: bool
    residual: sp.Expr
    numeric: int = 0
    budget: str = ""

    @property
    def zero(self) -> bool:
        return self.exact or self.rounding or self.numeric > 0

    @property
    def proven(self) -> bool:
        return self.exact or self.rounding

    def describe(self) -> str:
        if self.exact:
            return "0 (exact)"
        if self.rounding:
            return "0 up to floating-point rounding of the coefficients"
        if self.numeric:
            from idapbc.core import defaults

            return (f"0 at {self.numeric} random points within {defaults.ZERO_CERT_TOL:g}, not proven "
                    f"({self.budget})")
        return str(self.residual)


class _OverBudget(Exception):
    """Internal: the symbolic zero test ran out of its budget."""


def _check_deadline(deadline: float | None) -> None:
    if deadline is not None and time.monotonic() > deadline:
        raise _OverBudget("time")


def numeric_zero_certificate(expr: sp.Expr, coords: Sequence[sp.Symbol] = (), *, points: int | None = None,
                             tol: float | None = None, seed: int = 0) -> tuple[bool, float]:
    """Evaluate ``expr`` at random points with 30 significant digits.

    Returns (zero within ``tol`` relative to the size of its terms at every point, worst
    relative value).  Coordinates are drawn in [-pi, pi], positive symbols in [0.5, 2], others
    in [-2, 2].  Evidence, not proof.
    """
    import mpmath

    from idapbc.core import defaults

    points = defaults.ZERO_CERT_POINTS if points is None else points
    tol = defaults.ZERO_CERT_TOL if tol is None else tol
    syms = sorted(expr.free_symbols, key=sp.default_sort_key)
    coord_set = set(coords)
    terms = list(sp.Add.make_args(expr))
    dummies = [sp.Dummy() for _ in syms]
    rep = dict(zip(syms, dummies))
    fn = sp.lambdify(dummies, [t.xreplace(rep) for t in terms], modules="mpmath", cse=False)
    rng = np.random.default_rng(seed)
    worst = 0.0
    with mpmath.workdps(30):
        for _ in range(points):
            vals = []
            for s in syms:
                lo, hi = (-np.pi, np.pi) if s in coord_set else (0.5, 2.0) if s.is_positive else (-2.0, 2.0)
                vals.append(mpmath.mpf(float(rng.uniform(lo, hi))))
            try:
                parts = [mpmath.mpc(v) for v in fn(*vals)]
            except (ZeroDivisionError, ValueError, TypeError, OverflowError):
                return False, float("inf")
            total = abs(mpmath.fsum(parts))
            scale = max(1.0, float(max(abs(p) for p in parts)))
            rel = float(total) / scale
            if not np.isfinite(rel):
                return False, float("inf")
            worst = max(worst, rel)
            if rel > tol:
                return False, worst
    return True, worst


def _positive_sqrt_aux(expr: sp.Expr) -> tuple[dict, dict]:
    """Map positive symbols s that appear under a square root to aux**2 (and back)."""
    forward, backward = {}, {}
    for power in expr.atoms(sp.Pow):
        base, exp = power.as_base_exp()
        if isinstance(base, sp.Symbol) and base.is_positive and exp.is_Rational and exp.q == 2:
            if base not in forward:
                aux = sp.Dummy(f"_sqrt_{base.name}", positive=True)
                forward[base] = aux ** 2
                backward[aux] = sp.sqrt(base)
    return forward, backward


def _to_poly(expr: sp.Expr, gens: Sequence[sp.Symbol], deadline: float | None = None,
             max_terms: int | None = None) -> sp.Poly:
    """Polynomial of an (unexpanded) polynomial expression, built with Poly arithmetic.

    ``Poly(expr)`` would first ``expand`` the expression tree, which explodes on products
    of long sums; multiplying Polys is far cheaper.  The deadline and the term count are
    checked after every operation (:class:`_OverBudget`).
    """
    def check(p):
        _check_deadline(deadline)
        if max_terms is not None and p.length() > max_terms:
            raise _OverBudget("size")
        return p

    if expr.is_Add:
        out = None
        for arg in expr.args:
            term = _to_poly(arg, gens, deadline, max_terms)
            out = term if out is None else check(out + term)
        return out
    if expr.is_Mul:
        out = None
        for arg in expr.args:
            factor = _to_poly(arg, gens, deadline, max_terms)
            out = factor if out is None else check(out * factor)
        return out
    if expr.is_Pow and expr.exp.is_Integer and expr.exp >= 0:
        base = _to_poly(expr.base, gens, deadline, max_terms)
        out = base
        for _ in range(int(expr.exp) - 1):
            out = check(out * base)
        return out if int(expr.exp) > 0 else sp.Poly(1, *gens)
    return sp.Poly(expr, *gens)


def _trig_reduce(expr: sp.Expr, coords: Sequence[sp.Symbol], deadline: float | None = None,
                 max_terms: int | None = None) -> tuple[sp.Expr, sp.Expr, dict]:
    """Return (numerator, denominator, back-substitution) of ``expr`` as polynomials in
    sin/cos symbols, the numerator reduced modulo sin^2 + cos^2 - 1.

    With a ``deadline`` (time.monotonic) or ``max_terms``, raises :class:`_OverBudget` between
    steps once either is exceeded."""
    coord_set = set(coords)
    e = expr.rewrite(sp.sin, sp.cos) if expr.has(sp.tan) else expr
    e = sp.expand_trig(e)
    trig_sub: dict[str, tuple[sp.Expr, sp.Dummy, sp.Dummy]] = {}
    pyth = []
    for fn in e.atoms(sp.sin, sp.cos):
        arg = fn.args[0]
        if not (arg.free_symbols & coord_set):
            continue
        key = sp.srepr(arg)
        if key not in trig_sub:
            # Dummies: distinct from any user symbol, even one named _S0 (design.matching reads the names).
            s, c = sp.Dummy(f"_S{len(trig_sub)}"), sp.Dummy(f"_C{len(trig_sub)}")
            trig_sub[key] = (arg, s, c)
            pyth.append(s ** 2 + c ** 2 - 1)
    repl = {}
    for arg, s, c in trig_sub.values():
        repl[sp.sin(arg)] = s
        repl[sp.cos(arg)] = c
    e = e.xreplace(repl)
    # Other transcendental functions of q (log in the cart-pole's Vd) become extra generators:
    # a polynomial that vanishes with them independent vanishes identically.
    others = {fn: sp.Dummy(f"_F{i}") for i, fn in enumerate(
        sorted((f for f in e.atoms(sp.Function) if f.free_symbols), key=sp.srepr))}
    e = e.xreplace(others)
    forward, backward = _positive_sqrt_aux(e)
    for arg, s_, c_ in trig_sub.values():
        backward[s_], backward[c_] = sp.sin(arg), sp.cos(arg)
    for fn, sym in others.items():
        backward[sym] = fn.xreplace({v: k for k, v in repl.items()})
    if forward:
        e = e.subs(forward)
    _check_deadline(deadline)
    num, den = sp.fraction(sp.together(e))
    _check_deadline(deadline)
    gens = sorted(num.free_symbols.union(*(q.free_symbols for q in pyth)), key=sp.default_sort_key)
    if not gens:
        return sp.simplify(num), den, backward
    try:
        poly = _to_poly(num, gens, deadline, max_terms)
    except sp.PolynomialError:
        # Square roots of expressions in q (the ball-and-beam's Md): generators R with the
        # relation R^2 = base added to the ideal, like s^2 + c^2 = 1.
        qsyms = coord_set | {v for _, s_, c_ in trig_sub.values() for v in (s_, c_)}
        roots: dict = {}
        for pw in num.atoms(sp.Pow):
            if pw.exp.is_Rational and pw.exp.q == 2 and pw.base.free_symbols & qsyms:
                roots.setdefault(pw.base, sp.Dummy(f"_R{len(roots)}"))
        if roots:
            num = num.replace(lambda x: x.is_Pow and x.base in roots and x.exp.is_Rational and x.exp.q == 2,
                              lambda x: roots[x.base] ** int(x.exp * 2))
            pyth = pyth + [sym ** 2 - base for base, sym in roots.items()]
            for base, sym in roots.items():
                backward[sym] = sp.sqrt(base.xreplace(backward))
            gens = sorted(num.free_symbols.union(*(q.free_symbols for q in pyth)), key=sp.default_sort_key)
        try:
            poly = _to_poly(num, gens, deadline, max_terms)
        except sp.PolynomialError:
            if (deadline is not None or max_terms is not None) and sp.count_ops(num) > 200:
                raise _OverBudget("size") from None  # expand would be unbounded
            try:
                poly = sp.Poly(sp.expand(num), *gens)
            except sp.PolynomialError:  # not polynomial in sin/cos (abs, sign...): no reduction
                return sp.expand(num), den, backward
    num = poly.as_expr()
    _check_deadline(deadline)
    if pyth and num != 0:
        try:
            if len(pyth) > len(trig_sub):
                # Root relations R^2 = base (base in cos q) and s^2 + c^2 = 1 are not a Groebner basis
                # together (the Pendubot's sqrt(1 + cos q2)): divide by one of the same ideal.
                pyth = list(sp.groebner(pyth, *gens))
            _, num = sp.reduced(num, pyth, *gens)
        except (sp.PolynomialError, sp.GeneratorsNeeded):  # pragma: no cover - exotic input
            pass
        num = sp.expand(num)
    return num, den, backward


def simplify_residual(expr: Any, coords: Sequence[sp.Symbol] = (), *, max_ops: int | None = None,
                      timeout_s: float | None = None) -> ZeroTest:
    """Decide whether ``expr`` is identically zero (for all coordinates and parameters).

    Returns a :class:`ZeroTest`; never raises on non-zero input.  Symbolic work is bounded by
    ``max_ops`` (operations of the input) and ``timeout_s`` (checked between steps), defaults
    :data:`idapbc.core.defaults.SYMBOLIC_MAX_OPS` and :data:`~idapbc.core.defaults.SYMBOLIC_TIMEOUT_S`;
    beyond them the answer is the numeric certificate of :func:`numeric_zero_certificate`,
    flagged as not proven (``ZeroTest.numeric``).
    """
    from idapbc.core import defaults

    max_ops = defaults.SYMBOLIC_MAX_OPS if max_ops is None else max_ops
    timeout_s = defaults.SYMBOLIC_TIMEOUT_S if timeout_s is None else timeout_s
    expr = as_expr(expr, "zero test")
    if expr == 0:
        return ZeroTest(True, False, sp.S.Zero)
    e = expr
    ops = sp.count_ops(expr)
    try:
        if ops > max_ops:
            raise _OverBudget(f"{ops} operations > SYMBOLIC_MAX_OPS = {max_ops}")
        num, den, back = _trig_reduce(e, coords, time.monotonic() + timeout_s, 20 * max_ops)
    except _OverBudget as exc:
        reason = str(exc)
        reason = {"time": f"symbolic reduction ran past SYMBOLIC_TIMEOUT_S = {timeout_s:g} s",
                  "size": f"symbolic reduction grew past {20 * max_ops} terms"}.get(reason, reason)
        ok, _worst = numeric_zero_certificate(expr, coords)
        from idapbc.core import defaults as _d

        return ZeroTest(False, False, sp.S.Zero if ok else expr, _d.ZERO_CERT_POINTS if ok else 0, reason)
    if num == 0:
        return ZeroTest(True, False, sp.S.Zero)
    # Zero up to float rounding: every coefficient tiny compared to the numbers typed in.
    magnitudes = []
    for t in sp.Add.make_args(num):
        coeff, _ = t.as_coeff_Mul()
        try:
            magnitudes.append(abs(float(coeff)))
        except TypeError:  # pragma: no cover - symbolic coefficient
            magnitudes.append(1.0)
    floats = e.atoms(sp.Float)
    if floats and magnitudes:
        scale = max(max(abs(float(f)) for f in floats), 1.0)
        if max(magnitudes) <= 1e-12 * scale:
            return ZeroTest(False, True, (num / den).xreplace(back))
    residual = (num / den).xreplace(back)
    # Full simplify only for small residuals: on large ones it is slow and rarely helps.
    if sp.count_ops(expr) <= 40:
        simplified = sp.simplify(expr)
        if simplified == 0:
            return ZeroTest(True, False, sp.S.Zero)
        if sp.count_ops(simplified) < sp.count_ops(residual):
            residual = simplified
    return ZeroTest(False, False, residual)


def matrix_residual(mat: sp.MatrixBase, coords: Sequence[sp.Symbol] = ()) -> list[ZeroTest]:
    """Apply :func:`simplify_residual` to every entry of ``mat``."""
    return [simplify_residual(entry, coords) for entry in Matrix(mat)]
