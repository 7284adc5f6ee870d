"""Solving the potential-energy matching equation (eq. 32 without Psi terms).

For underactuation degree one and a constant Md the PE matching equation

    G_perp (grad V - Md M^-1 grad Vd) = 0

is one linear first-order PDE ``a(q) w(q)^T grad Vd = G_perp grad V`` with
``a(q) w(q)^T = G_perp Md M^-1``.  When the direction w is constant, its characteristics
are straight lines: the general solution is a particular solution plus an arbitrary
function of the n - 1 linear forms ``z`` orthogonal to w (for the Acrobot, z = q1 - mu q2).
Free entries of Md can be fixed by requiring w to be constant
(:func:`solve_direction_conditions`); this is how the Acrobot's m1 and mu follow.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import sympy as sp
from sympy.simplify.fu import TR8

from idapbc.core.symbolic import Matrix, gradient
from idapbc.core.zerotest import _positive_sqrt_aux, _trig_reduce, simplify_residual
from idapbc.errors import DesignError
from idapbc.model.systems.mechanical import MechanicalSystem


@dataclass(frozen=True)
class PotentialMatchingSolution:
    """Solution of the PE matching PDE for a constant-direction characteristic.

    Attributes
    ----------
    direction: constant column vector w, normalised so its first non-zero entry is 1.
    scale: a(q) with ``G_perp Md M^-1 = a(q) w^T``.
    rhs: ``f(q) = G_perp grad V / a(q)`` (simplified), so that ``w^T grad Vd = f``.
    particular: a particular solution Vd_p(q).
    homogeneous: linear forms z_j(q) with ``w^T grad z_j = 0``; any smooth Phi(z) may be
        added to Vd_p.  Each is normalised so that its first non-zero coefficient is 1.
    method: ``"trigonometric ansatz"`` or ``"integration along characteristics"``.
    """

    direction: Matrix
    scale: sp.Expr
    rhs: sp.Expr
    particular: sp.Expr
    homogeneous: tuple
    method: str


def _check_applicable(system: MechanicalSystem, Md: Matrix) -> None:
    if system.underactuation_degree != 1:
        raise DesignError(
            f"the PE matching solver handles underactuation degree one (n - m = 1); {system.name} "
            f"has n - m = {system.underactuation_degree}. Supply Vd yourself and verify it.")
    if Md.free_symbols & set(system.q):
        raise DesignError("the PE matching solver needs a constant Md; this Md depends on q")


def _direction_row(system: MechanicalSystem, Md: Matrix) -> Matrix:
    """``G_perp Md adj(M)``: proportional to G_perp Md M^-1 (by 1/det M) and fraction-free."""
    return Matrix(sp.expand(system.G_perp * Md * system.M.adjugate()))


def _pivot(row: Matrix, coords: Sequence[sp.Symbol]) -> int:
    for k, entry in enumerate(row):
        if not simplify_residual(entry, coords).zero:
            return k
    raise DesignError("G_perp Md M^-1 vanishes identically: Md is singular")


def solve_direction_conditions(system: MechanicalSystem, Md: Matrix,
                               unknowns: Sequence[sp.Symbol]) -> list[dict]:
    """Values of ``unknowns`` (free entries of Md) making the direction of G_perp Md M^-1 constant.

    Returns every solution as a dict ``{symbol: expression}``; the ratio constants are
    included under the dummy symbols ``lambda_j``.  For the Acrobot with
    ``Md = [[m1, m2], [m2, m3]]`` this gives ``m1 = m2 (1 -+ sqrt(c1/c2))``.
    """
    Md = Matrix(Md)
    _check_applicable(system, Md)
    row = _direction_row(system, Md)
    k = _pivot(row, system.q)
    lams: list = []
    equations: list = []
    for j, entry in enumerate(row):
        if j == k:
            continue
        lam = sp.Symbol(f"lambda_{j + 1}", real=True)
        lams.append(lam)
        num, _den, _ = _trig_reduce(entry - lam * row[k], system.q)
        trig = [s for s in num.free_symbols if s.name.startswith(("_S", "_C"))]
        poly = sp.Poly(num, *trig) if trig else sp.Poly(num)
        equations.extend(poly.coeffs() if trig else [num])
    sols = sp.solve(equations, list(unknowns) + lams, dict=True)
    if not sols:
        raise DesignError(
            f"no values of {', '.join(map(str, unknowns))} give G_perp Md M^-1 a constant direction; "
            "the PE matching PDE then has curved characteristics and this solver does not apply")
    return sols


def _tidy(coeff: sp.Expr) -> sp.Expr:
    return sp.factor(sp.cancel(coeff))


def _trig_polynomial(expr: sp.Expr, coords: Sequence[sp.Symbol]) -> list[tuple[sp.Expr, sp.Expr]]:
    """Split ``expr`` into (coefficient, function-of-q) pairs after product-to-sum expansion,
    one pair per distinct function of q, coefficients factored."""
    grouped: dict[sp.Expr, sp.Expr] = {}
    for term in sp.Add.make_args(sp.expand(TR8(sp.expand(expr)))):
        coeff, rest = term.as_independent(*coords, as_Add=False)
        grouped[rest] = grouped.get(rest, sp.S.Zero) + coeff
    return [(_tidy(c), fn) for fn, c in grouped.items() if _tidy(c) != 0]


def _simplify_rhs(expr: sp.Expr, coords: Sequence[sp.Symbol]) -> sp.Expr:
    """Cancel common factors of a trigonometric rational function (sqrt-aware)."""
    e = sp.expand_trig(expr)
    forward, backward = _positive_sqrt_aux(e)
    if forward:
        e = e.subs(forward)
    e = sp.cancel(sp.together(e))
    return sp.expand(e.xreplace(backward)) if backward else sp.expand(e)


def _integrate_term(term: sp.Expr, w: Matrix, k: int, coords: Sequence[sp.Symbol]) -> sp.Expr:
    """phi with ``w^T grad phi = term``: integrate along q = y + s w, s = q_k.

    A term whose denominator depends on the coordinates is refused, not integrated: along the
    characteristics it is a quotient such as ``sin(a + b s) / (c + d cos(e + f s))``, in general
    without an elementary integral, and SymPy's heuristic integrator has no time bound on it (a
    two-link arm with motor inertia, where det M and the direction row of G_perp Md M^-1 share no
    factor, did not finish in 15 minutes).
    """
    _num, den = sp.fraction(sp.together(term))
    deps = sorted(s.name for s in den.free_symbols & set(coords))
    if deps:
        shown = str(den) if len(str(den)) <= 80 else str(den)[:77] + "..."
        raise DesignError(f"the right-hand side of the potential-energy matching equation has a term whose "
                          f"denominator depends on {', '.join(deps)} ({shown}): its integral along the "
                          "characteristics is in general not elementary and is not attempted; give Vd yourself")
    s = sp.Dummy("s")
    qk = coords[k]
    base = {qi: qi - qk * w[i] for i, qi in enumerate(coords)}
    along = term.xreplace({qi: base[qi] + s * w[i] for i, qi in enumerate(coords)})
    result = sp.integrate(along, (s, 0, qk))
    if result.has(sp.Integral):
        raise DesignError(f"could not integrate the matching right-hand side term {term} along the characteristics")
    return result


def solve_potential_matching(system: MechanicalSystem, Md: sp.MatrixBase) -> PotentialMatchingSolution:
    """Solve ``G_perp (grad V - Md M^-1 grad Vd) = 0`` for Vd (see module docstring).

    Raises :class:`DesignError` when the equation is not a constant-direction PDE.  The
    returned particular solution is verified by substitution before it is returned.
    """
    Md = Matrix(Md)
    _check_applicable(system, Md)
    coords = system.q
    row = _direction_row(system, Md)
    k = _pivot(row, coords)
    w = Matrix([_tidy(_simplify_rhs(entry / row[k], coords)) for entry in row])
    for j, wj in enumerate(w):
        for qi in coords:
            if not simplify_residual(sp.diff(wj, qi), coords).zero:
                raise DesignError(
                    f"the direction of G_perp Md M^-1 is not constant (entry {j + 1} is {wj}); "
                    "choose Md so that it is (see solve_direction_conditions) or supply Vd yourself")
    det = sp.factor(sp.trigsimp(system.M.det()))
    scale = sp.simplify(row[k] / det)
    lhs = (system.G_perp * system.grad_V)[0]
    rhs = _simplify_rhs(lhs * det / row[k], coords)

    particular, method = sp.S.Zero, "trigonometric ansatz"
    for coeff, fn in _trig_polynomial(rhs, coords):
        if isinstance(fn, (sp.sin, sp.cos)) and sp.Poly(fn.args[0], *coords).total_degree() == 1:
            arg = fn.args[0]
            a = Matrix([sp.diff(arg, qi) for qi in coords])
            rate = _tidy((w.T * a)[0])
            if rate != 0:
                # w^T grad cos(arg) = -rate sin(arg); w^T grad sin(arg) = rate cos(arg)
                particular += (_tidy(-coeff / rate) * sp.cos(arg)) if isinstance(fn, sp.sin) else (
                    _tidy(coeff / rate) * sp.sin(arg))
                continue
        particular += _integrate_term(coeff * fn, w, k, coords)
        method = "integration along characteristics"

    homogeneous = []
    for j, qj in enumerate(coords):
        if j == k:
            continue
        zj = qj - w[j] * coords[k]
        lead = next(c for c in (sp.diff(zj, qi) for qi in coords) if c != 0)
        homogeneous.append(sum(_tidy(sp.diff(zj, qi) / lead) * qi for qi in coords))

    check = (system.G_perp * (system.grad_V - Md * system.Minv * gradient(particular, coords)))[0]
    if not simplify_residual(check, coords).zero:
        raise DesignError(f"internal error: the particular solution {particular} does not satisfy the PDE")
    return PotentialMatchingSolution(w, scale, rhs, particular, tuple(homogeneous), method)


def harmonic_coefficients(expr: sp.Expr, coords: Sequence[sp.Symbol]) -> dict[sp.Expr, sp.Expr]:
    """Coefficients of ``sin(arg)`` in a sum of sines, args normalised to a positive first coefficient.

    Used to read off the Acrobot's b1..b4 from ``d Vd_p / d q1 = -sum b_k sin(q1 + n_k q2)``.
    Raises :class:`DesignError` for terms that are not sines of linear forms.
    """
    out: dict[sp.Expr, sp.Expr] = {}
    for coeff, fn in _trig_polynomial(expr, coords):
        if not isinstance(fn, sp.sin):
            raise DesignError(f"{fn} is not a sine of a linear form")
        arg = fn.args[0]
        lead = next(sp.diff(arg, qi) for qi in coords if sp.diff(arg, qi) != 0)
        if lead.is_negative:
            arg, coeff = -arg, -coeff
        arg = sp.expand(arg)
        out[arg] = _tidy(out.get(arg, 0) + coeff)
    return out
