"""Symbolic helpers of the Acosta et al. (2005) construction (:mod:`idapbc.design.acosta_derive`).

Antiderivatives within a time budget with their Piecewise branches picked and logarithms made
real (:func:`_antiderivative`), the construction's internal zero guard (:func:`_zero`: exact test,
else 30-digit evaluation at random points), and the tidying of its expressions (factor/cancel,
bounded in time, exp-of-log sums as products, Horner form in the fitted ``h`` of the numeric path).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import sympy as sp

from idapbc.core.zerotest import numeric_zero_certificate, simplify_residual
from idapbc.errors import DesignError, NoClosedForm


# ----------------------------------------------------------------------------- symbolic helpers
def _pick_branches(expr: sp.Expr, sub: Mapping) -> sp.Expr:
    """Replace each Piecewise by its branch whose condition holds at the nominal values."""
    def pick(pw):
        for e, c in pw.args:
            cond = c.subs(sub) if hasattr(c, "subs") else c
            if cond is sp.true or cond is True:
                return e
        raise DesignError(f"no branch of {str(pw)[:80]} holds at the nominal parameter values")
    return expr.replace(lambda e: isinstance(e, sp.Piecewise), pick)


def _real_logs(expr: sp.Expr, at: Mapping) -> sp.Expr:
    """``log(x)`` -> ``log(-x)`` where x < 0 at ``at``: the same derivative, a real antiderivative
    (it changes it by the constant i pi)."""
    def fix(e):
        try:
            v = complex(sp.N(e.args[0].subs(at)))
        except (TypeError, ValueError):
            return e
        return sp.log(-e.args[0]) if v.real < 0 and abs(v.imag) <= 1e-12 * max(1.0, abs(v.real)) else e
    return expr.replace(lambda e: isinstance(e, sp.log), fix)


def _antiderivative(expr: sp.Expr, var: sp.Symbol, sub: Mapping, at: Mapping, what: str,
                    budget: float | None = None) -> sp.Expr:
    from idapbc.design.acosta_numeric import DSOLVE_TIMEOUT_S, time_budget

    try:
        with time_budget(DSOLVE_TIMEOUT_S if budget is None else budget):
            result = sp.integrate(expr, var)
    except TimeoutError as exc:
        raise NoClosedForm(f"acosta2005: sp.integrate of {what} {exc}") from None
    if result.has(sp.Integral):
        raise NoClosedForm(f"acosta2005: SymPy found no closed form for {what} = integral of {str(expr)[:120]} "
                           f"d{var}")
    return _real_logs(_pick_branches(result, sub), {**sub, **at})


def _zero(expr: sp.Expr, coords) -> bool:
    """The construction's internal guards: exact zero test, else 30-digit evaluation at random
    points (exponentials of rational trigonometric functions, as for the Pendubot, defeat the
    exact test; the design's own :meth:`verify` reports which it got)."""
    return simplify_residual(expr, coords).zero or numeric_zero_certificate(expr, coords)[0]


def _tidy(e: sp.Expr) -> sp.Expr:
    return sp.factor(sp.cancel(sp.together(e)))


#: Budget of one tidying step of the numeric path (factor is slow with square roots of trig functions;
#: the synthetic elliptic model's largest took 4.6 s).  Past it the step is skipped, which keeps the
#: design correct but can make its expressions too long for a model file.
TIDY_TIMEOUT_S = 60.0


def _tidy_bounded(e: sp.Expr) -> sp.Expr:
    """:func:`_tidy` within :data:`TIDY_TIMEOUT_S`, else ``together(e)`` (the same function)."""
    from idapbc.design.acosta_numeric import time_budget

    try:
        with time_budget(TIDY_TIMEOUT_S):
            return _tidy(e)
    except TimeoutError:
        return sp.together(e)


def _compact(e: sp.Expr, coords: Sequence[sp.Symbol]) -> sp.Expr:
    """The shorter of two equivalent forms (factored, or trigsimp-ed then factored)."""
    forms = [_tidy(e)]
    forms.append(sp.factor(sp.trigsimp(forms[0])))
    return min(forms, key=lambda f: len(str(f)))


def _tidy_exp(h: sp.Expr) -> sp.Expr:
    """``exp(sum c_i log X_i + rest)`` -> ``prod X_i^c_i exp(rest)``, coefficients cancelled (dsolve
    returns the quadrature of a linear ODE in the first form, which the zero test cannot reduce)."""
    def split(e):
        E = sp.expand(e.args[0])
        parts = sp.collect(E, sorted(E.atoms(sp.log), key=str), evaluate=False)
        out = sp.S.One
        for k, c in parts.items():
            c = sp.cancel(c)
            out *= sp.exp(c) if k == 1 else k.args[0] ** c
        return out
    return sp.powsimp(h.replace(lambda e: isinstance(e, sp.exp), split))


def _exact(v: float) -> sp.Expr:
    return sp.nsimplify(sp.Float(repr(float(v))), rational=True)


def _horner(e: sp.Expr, x: sp.Expr, degree: int, divide: bool = False) -> sp.Expr:
    """``e``, a polynomial of ``degree`` in ``x`` (an exp of a fit), in Horner form, each
    coefficient ``d^k e/dx^k (x = 0) / k!`` tidied: x is written ``degree`` times.  ``divide``:
    the constant coefficient must vanish, and ``e / x`` is returned."""
    xs = sp.Dummy("x")
    E = e.subs(x, xs)
    coeffs = []
    for k in range(degree + 1):
        coeffs.append(_tidy_bounded(E.subs(xs, 0) / sp.factorial(k)))
        E = sp.diff(E, xs)
    rng = np.random.default_rng(3)

    def value(expr):
        free = sorted(expr.free_symbols, key=str)
        return complex(sp.N(expr.subs({v: sp.Float(rng.uniform(0.5, 1.5)) for v in free})))

    if abs(value(E)) > 1e-9 or (divide and abs(value(coeffs[0])) > 1e-9):  # pragma: no cover - guards the form
        raise DesignError(f"acosta2005 (numeric path): internal error: not a polynomial of degree {degree} in h"
                          + (" without constant term" if divide else ""))
    if divide:
        coeffs = coeffs[1:]
    out = sp.S.Zero
    for c in reversed(coeffs):
        out = out * x + c
    return out
