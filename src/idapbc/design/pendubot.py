"""IDA-PBC for the Pendubot with Md(q2) and J2(q, p): the constructive route of Acosta, Ortega,
Astolfi & Mahindrakar (IEEE TAC 50(12), 2005), derived here (no published Pendubot design of this
kind was found to compare with; docs/systems/pendubot.md).

The Pendubot (G = [1, 0]^T, G_perp = [0, 1]) has M(q2): M depends on the unactuated coordinate
only.  Write the second row of ``Md M^-1`` as ``N = [n1(q2), n2(q2)]`` and
``J2 = [[0, j], [-j, 0]]``, ``j = alpha(q)^T Md^-1 p``.  In ``pt = Md^-1 p`` the kinetic-energy
matching equation is the quadratic form ``pt^T Q pt - 2 (alpha^T pt) pt1`` with
``Q = Md dM^-1/dq2 Md + n2 dMd/dq2`` (:func:`ke_form`):

* ``Q22 = 0`` is the one ODE (J2 cannot reach pt2^2).  With ``sigma = n1 + n2`` and
  ``m = md22`` it reads ``n2 m' + 2 c3 sin q2 n1 sigma = 0`` (:func:`ke_ode`);
* ``Q11`` and ``Q12`` fix ``alpha = (Q11 / 2, Q12)``: J2 comes from the construction.

The PE matching PDE is ``n1 d1 Vd + n2 d2 Vd = d2 V = -c5 g sin(q1 + q2)``.  Choosing
``sigma = -gamma`` constant makes ``Vp = c5 g (1 - cos(q1 + q2)) / gamma`` a particular solution
for every n2; the ODE then is separable in ``y = n2 / gamma``,
``cos q2 y y' = sin q2 (y + 1)(y + 2)`` (:func:`sigma_ode`, solved by ``sympy.dsolve``:
``y = C/(2 cos q2) -/+ sqrt(C (C - 4 cos q2)) / (2 cos q2) - 2``).  ``C = -4`` (minus root) gives
the elementary ``y = -2 sqrt2 h / (sqrt2 h - 1)``, ``h = cos(q2/2)``, whose characteristics
``dq1/dq2 = n1 / n2`` integrate to (:func:`characteristic`)

    z = q1 + q2/2 + ln((1 + sin(q2/2)) / cos(q2/2)) / sqrt2.

Then ``md22 = gamma (c3 (sqrt2 h + 1)^2 - c2)``, ``md21 = n1 M11 + n2 M12``,
``md11 = md21^2 / md22 + m0`` (det Md = m0 md22) and ``Vd = Vp + kp z^2 / 2``.  Md > 0 needs
``c3 (sqrt2 cos(q2/2) + 1)^2 > c2``; n1, n2 (hence md21) are singular at |q2| = pi/2, so the
design is local: it is declared on |q2| <= Q2_LIMIT (:meth:`PendubotDesign.coordinate_box`).
Every equation is re-checked by :meth:`verify` (symbolically, J2 included).  The expressions
are written in ``R = sqrt(1 + cos q2) = sqrt2 cos(q2/2)`` (:func:`root`), one square root of
cos q2, so that :func:`idapbc.core.zerotest.simplify_residual` can prove the residuals zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, cached_property
from typing import ClassVar

import numpy as np
import sympy as sp

from idapbc.core.zerotest import simplify_residual
from idapbc.design.local import LocalDesign, zoo_info
from idapbc.errors import DesignError
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

_SRC = "derived here (docs/systems/pendubot.md)"

#: Half-width of the q2 interval the design is declared on (n1, n2 are singular at |q2| = pi/2).
Q2_LIMIT = 1.2

ZOO_INFO = zoo_info(
    "pendubot", "Pendubot with Md(q2) and J2 (Acosta et al. 2005 route, derived)", (0.1, 0.0, 0.0, 0.0), 20.0,
    ("ida-pbc",), source="Acosta, Ortega, Astolfi, Mahindrakar, IEEE TAC 50(12) 2005 route; design derived in "
    "idapbc.design.pendubot")


@dataclass(frozen=True)
class PendubotDesign(LocalDesign):
    """An IDA-PBC design valid on |q2| < pi/2 only: verification samples q2 in ±Q2_LIMIT."""

    LOCAL_INDEX: ClassVar[int] = 1

    def local_limit(self) -> float:
        return Q2_LIMIT

    @cached_property
    def Md_inv(self) -> sp.Matrix:
        """Adjugate over det Md (= m0 md22 after cancelling); Matrix.inv() takes minutes here."""
        return _inv2(self.Md, self.system.q[1])


# ---------------------------------------------------------------- derivation steps
def root(q2) -> sp.Expr:
    """R = sqrt(1 + cos q2) = sqrt2 cos(q2/2) for |q2| < pi.  The design is written in R, one
    square root of cos q2, because :func:`idapbc.core.zerotest.simplify_residual` treats cos(q2/2)
    and cos q2 (and square roots of different bases) as independent generators."""
    return sp.sqrt(1 + sp.cos(q2))


def _inv2(Md: sp.Matrix, q2) -> sp.Matrix:
    """Md^-1 of a 2x2 Md as [[1, -b/c], [-b/c, a/c]] / d with d = a - b^2/c (the Schur complement,
    m0 for this design) cancelled by :func:`compact`: short expressions keep the symbolic checks
    under SYMBOLIC_MAX_OPS."""
    a, b, c = Md[0, 0], Md[0, 1], Md[1, 1]
    d = compact(a - b ** 2 / c, q2)
    return sp.Matrix([[1 / d, -b / (c * d)], [-b / (c * d), a / (c * d)]])


def compact(expr, q2) -> sp.Expr:
    """``expr`` rewritten as a rational function of R = sqrt(1 + cos q2) and sin q2 (cos q2 =
    R^2 - 1, sin^2 q2 = 2 R^2 - R^4), cancelled: the same function, far fewer operations."""
    r, S = sp.Dummy("r", positive=True), sp.Dummy("S")
    e = sp.sympify(expr).xreplace({root(q2): r}).subs({sp.cos(q2): r ** 2 - 1, sp.sin(q2): S})
    if e.has(q2):  # pragma: no cover - guards the rewrite
        raise DesignError(f"internal error: {q2} left after the rewrite in R and sin q2")
    num, den = sp.fraction(sp.cancel(sp.together(e)))
    rel = sp.Poly(S ** 2 - 2 * r ** 2 + r ** 4, S)
    num, den = (sp.Poly(x, S).rem(rel).as_expr() for x in (num, den))
    e = sp.factor(sp.cancel(num / den))
    return e.xreplace({r: root(q2), S: sp.sin(q2)})


def _zero(expr, system: MechanicalSystem) -> bool:
    return simplify_residual(expr, system.q).zero


def _check_class(system: MechanicalSystem) -> None:
    q1, q2 = system.q
    if system.G != sp.Matrix([1, 0]) or system.M.has(q1) or not system.M.has(q2):
        raise DesignError("the Pendubot design needs G = [1, 0]^T and M depending on q2 only (the "
                          "two-link arm actuated at the shoulder); use idapbc.model.systems.pendubot.pendubot")


def md_from_row(system: MechanicalSystem, n1, n2, md11=None) -> sp.Matrix:
    """Md whose second row is ``N M`` (N = [n1, n2] = second row of Md M^-1); ``md11`` defaults to
    a free symbol (it does not enter the ODE Q22 = 0)."""
    row = sp.Matrix([[n1, n2]]) * system.M
    md11 = sp.Symbol("md11") if md11 is None else md11
    return sp.Matrix([[md11, row[0]], [row[0], row[1]]])


def ke_form(system: MechanicalSystem, Md: sp.Matrix, n2) -> sp.Matrix:
    """Q of the kinetic-energy matching form ``pt^T Q pt - 2 (alpha^T pt) pt1`` (pt = Md^-1 p):
    ``Q = Md dM^-1/dq2 Md + n2 dMd/dq2`` (M, Md depend on q2 only, G_perp = [0, 1])."""
    q2 = system.q[1]
    return Md * sp.diff(system.Minv, q2) * Md + n2 * sp.diff(Md, q2)


@cache
def ke_ode(system: MechanicalSystem) -> tuple[sp.Expr, sp.Expr]:
    """``(Q22, closed)`` for unknown functions n1(q2), n2(q2): Q22 from :func:`ke_form` and the
    form ``n2 md22' + 2 c3 sin q2 n1 (n1 + n2)`` it equals (compare with ``sp.simplify``)."""
    _check_class(system)
    q2 = system.q[1]
    n1, n2 = sp.Function("n1")(q2), sp.Function("n2")(q2)
    Md = md_from_row(system, n1, n2)
    c3 = system.symbol("c3")
    closed = n2 * sp.diff(Md[1, 1], q2) + 2 * c3 * sp.sin(q2) * n1 * (n1 + n2)
    return ke_form(system, Md, n2)[1, 1], closed


@cache
def sigma_ode(system: MechanicalSystem) -> sp.Eq:
    """The KE ODE with ``n1 + n2 = -gamma`` and ``n2 = gamma y(q2)``, divided by ``gamma^2 c3``:
    ``cos q2 y y' = sin q2 (y + 1)(y + 2)`` (derived from :func:`ke_ode`, not typed in)."""
    _check_class(system)
    q2 = system.q[1]
    gam = sp.Symbol("gamma", positive=True)
    y = sp.Function("y")(q2)
    q22, _ = ke_ode(system)
    n1, n2 = sp.Function("n1")(q2), sp.Function("n2")(q2)
    expr = q22.subs({n1: -gam - gam * y, n2: gam * y}).doit()
    expr = sp.factor(sp.simplify(expr / (gam ** 2 * system.symbol("c3"))))
    target = sp.cos(q2) * y * sp.diff(y, q2) - sp.sin(q2) * (y + 1) * (y + 2)
    ratio = sp.simplify(expr / target)
    if ratio.free_symbols or ratio == 0:  # pragma: no cover - guards the derivation
        raise DesignError(f"internal error: the sigma = const KE ODE is not the separable form ({expr})")
    return sp.Eq(sp.cos(q2) * y * sp.diff(y, q2), sp.sin(q2) * (y + 1) * (y + 2))


@cache
def solve_y(system: MechanicalSystem) -> sp.Expr:
    """y = n2 / gamma: ``sympy.dsolve`` of :func:`sigma_ode`, root with the minus sign and
    C1 = -4, written in h = cos(q2/2) (sqrt(1 + cos q2) = sqrt2 cos(q2/2) for |q2| < pi).

    C1 = -4 is the integration constant for which C1 (C1 - 4 cos q2) = 32 h^2 is a square, so that
    the characteristics are elementary; C1 = 0 gives y = -2 (constant N, the u = -1/2 design),
    infeasible when c2 > c3 (docs/systems/pendubot.md)."""
    q2 = system.q[1]
    ode = sigma_ode(system)
    y = sp.Function("y")(q2)
    sols = sp.dsolve(ode, y)
    C1 = sp.Symbol("C1")
    R = root(q2)
    closed = -2 * R / (R - 1)
    for sol in sols:
        cand = sol.rhs.subs(C1, -4)
        if abs(complex(cand.subs(q2, 0.3)) - complex(closed.subs(q2, 0.3))) < 1e-12 \
                and abs(complex(cand.subs(q2, -1.0)) - complex(closed.subs(q2, -1.0))) < 1e-12:
            break
    else:  # pragma: no cover - guards the closed form
        raise DesignError(f"internal error: dsolve returned no root equal to the closed form ({sols})")
    residual = (ode.lhs - ode.rhs).subs(y, closed).doit()
    if not _zero(residual, system):  # pragma: no cover
        raise DesignError("internal error: y does not solve the KE ODE")
    return closed


def characteristic(system: MechanicalSystem) -> sp.Expr:
    """z(q) constant along ``dq1/dq2 = n1/n2 = -1/2 - 1/(2 sqrt2 cos(q2/2))``:
    ``z = q1 + q2/2 + ln((1 + sin(q2/2)) / cos(q2/2)) / sqrt2``."""
    q1, q2 = system.q
    R = root(q2)
    # (1 + sin(q2/2)) / cos(q2/2) with sin(q2/2) = sin q2 / (sqrt2 R), cos(q2/2) = R / sqrt2
    return q1 + q2 / 2 + sp.log((sp.sqrt(2) * R + sp.sin(q2)) / (1 + sp.cos(q2))) / sp.sqrt(2)


def particular_vd(system: MechanicalSystem, gamma) -> sp.Expr:
    """A particular solution of ``n1 d1 Vd + n2 d2 Vd = d2 V`` when n1 + n2 = -gamma: the second
    link's gravity term, inverted and scaled, ``c5 g (1 - cos(q1 + q2)) / gamma``."""
    q1, q2 = system.q
    c5, g = system.symbol("c5"), system.symbol("g")
    return c5 * g * (1 - sp.cos(q1 + q2)) / gamma


def md_feasible(system: MechanicalSystem) -> float:
    """min over |q2| <= Q2_LIMIT of ``c3 (sqrt2 cos(q2/2) + 1)^2 - c2`` (md22 / gamma); > 0 is needed."""
    v = system.values()
    return v["c3"] * (np.sqrt(2) * np.cos(Q2_LIMIT / 2) + 1) ** 2 - v["c2"]


@cache
def pendubot_design(system: MechanicalSystem | None = None, *, gamma: float = 0.2, m0: float = 0.01,
                    kp: float = 1.0, kv: float = 0.1) -> PendubotDesign:
    """Md(q2), J2(q, p) IDA-PBC of the Pendubot (module docstring)."""
    from idapbc.model.systems.pendubot import pendubot

    system = system or pendubot()
    _check_class(system)
    if md_feasible(system) <= 0:
        v = system.values()
        raise DesignError(f"the Pendubot Md(q2) design needs c3 (sqrt2 cos(q2/2) + 1)^2 > c2 on |q2| <= {Q2_LIMIT} "
                          f"(c2 < {(np.sqrt(2) * np.cos(Q2_LIMIT / 2) + 1) ** 2:.3f} c3); got c2 = {v['c2']:g}, "
                          f"c3 = {v['c3']:g}")
    q1, q2 = system.q
    params = (
        Parameter("gamma", gamma, "1", "scale of Md: n1 + n2 = -gamma", _SRC, "positive"),
        Parameter("m0", m0, "kg m^2", "constant added to md11 (det Md = m0 md22)", _SRC, "positive"),
        Parameter("kp", kp, "J", "gain of Phi(z) = kp z^2 / 2", _SRC, "positive"),
        Parameter("kv", kv, "kg m^2/s", "damping injection gain Kv", _SRC, "positive"),
    )
    gs, m0s, kps, kvs = (p.symbol for p in params)
    y = solve_y(system)
    n2 = gs * y
    n1 = -gs - n2
    c2, c3 = system.symbol("c2"), system.symbol("c3")
    R = root(q2)
    md22 = gs * (c3 * (R + 1) ** 2 - c2)
    row = sp.Matrix([[n1, n2]]) * system.M
    if not _zero(row[1] - md22, system):  # pragma: no cover - guards the closed form
        raise DesignError("internal error: md22 is not (N M)_2")
    # Entries cancelled in R = sqrt(1 + cos q2) and sin q2 (compact); sp.factor would rewrite the root
    # into other bases, which simplify_residual treats as independent generators.
    md21, md22 = compact(row[0], q2), compact(row[1], q2)
    Md = sp.Matrix([[compact(md21 ** 2 / md22, q2) + m0s, md21], [md21, md22]])
    # In pt = Md^-1 p the KE form is pt^T Q pt - 2 (alpha^T pt) pt1: Q22 = 0 is the ODE solved above,
    # the pt1^2 and pt1 pt2 coefficients fix alpha = (Q11 / 2, Q12).
    Q = ke_form(system, Md, n2)
    if not _zero(Q[1, 1], system):  # pragma: no cover - guards the construction
        raise DesignError("internal error: the pt2^2 coefficient of the KE matching form does not vanish")
    alpha = sp.Matrix([Q[0, 0] / 2, Q[0, 1]])  # unexpanded: compact() would make them 10x longer
    ptil = _inv2(Md, q2) * sp.Matrix(system.p)
    j = (alpha.T * ptil)[0]
    J2 = sp.Matrix([[0, j], [-j, 0]])
    z = characteristic(system)
    Vd = particular_vd(system, gs) + kps * z ** 2 / 2
    at0 = {q1: 0, q2: 0}
    consts = tuple((f"{k}(q_e)", sp.simplify(v.subs(at0))) for k, v in
                   (("n1", n1), ("n2", n2), ("alpha1", alpha[0]), ("alpha2", alpha[1])))
    return PendubotDesign(system, Md, Vd, sp.Matrix([[kvs]]), J2, (0.0, 0.0), params, consts,
                          name="Pendubot IDA-PBC (Md(q2), J2; Acosta et al. 2005 route)")
