"""IDA-PBC for the cart-pole with Md(q1) and J2(q, p): the constructive route of Acosta, Ortega,
Astolfi & Mahindrakar (IEEE TAC 50(12), 2005), derived here (not compared with the printed design).

With G_perp = [1, 0] write the first row of ``Md M^-1`` as ``N = [n1(q1), n2(q1)]`` and
``J2 = [[0, j], [-j, 0]]``, ``j = alpha(q)^T Md^-1 p``.  In ``pt = Md^-1 p`` the kinetic-energy
matching equation is a quadratic form in pt:

* its pt1^2 coefficient is ``n1 (J n1' + beta cos q1 n2' + beta sin q1 n2)`` (M11 = J,
  M12 = beta cos q1): an ODE in q1.  With ``n2 = kappa cos^2 q1`` it gives
  ``n1 = -beta kappa cos^3 q1 / (3 J)``;
* its pt1 pt2 and pt2^2 coefficients are linear in alpha1 and alpha2, which they fix (J2 "comes
  from the construction").

Then ``Md = [[N M]; md22]`` with ``md11 = (2/3) kappa l m cos^3 q1`` and
``md22 = md12^2 / md11 + m0`` (Md > 0 for |q1| < pi/2, m0 > 0).  The PE matching PDE
``n1 d1 Vd + n2 d2 Vd = d1 V`` has characteristics ``dq2/dq1 = n2/n1 = -3 l / cos q1``, so

    Vd = 3 m g l^2 / (2 kappa cos^2 q1) + kp z^2 / 2,   z = q2 + 3 l ln((1 + sin q1) / cos q1).

The design is local: it is defined on |q1| < pi/2 (cos q1 > 0), where :class:`CartPoleDesign`
samples its verification states.  Every equation is re-checked by :meth:`verify` (symbolically,
J2 included).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import ClassVar

import sympy as sp

from idapbc.design.local import LocalDesign, zoo_info
from idapbc.errors import DesignError
from idapbc.model.systems.cart_pole import cart_pole
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

_SRC = "derived here (docs/systems/cart-pole.md)"

#: Half-width of the sampled q1 interval (the design needs cos q1 > 0).
Q1_LIMIT = 1.2

ZOO_INFO = zoo_info(
    "cart-pole", "cart-pole with Md(q1) and J2 (Acosta et al. 2005 route, derived)", (0.5, 0.0, 0.0, 0.0), 30.0,
    ("ida-pbc", "adaptive-friction-ce", "adaptive-potential-ce"), uncertain=("g",),
    source="Acosta, Ortega, Astolfi, Mahindrakar, IEEE TAC 50(12) 2005; design derived in idapbc.design.cart_pole")


@dataclass(frozen=True)
class CartPoleDesign(LocalDesign):
    """An IDA-PBC design valid on |q1| < pi/2 only: verification samples q1 in ±Q1_LIMIT."""

    LOCAL_INDEX: ClassVar[int] = 0

    def local_limit(self) -> float:
        return Q1_LIMIT


@cache
def cart_pole_design(system: MechanicalSystem | None = None, *, kappa: float = 0.1, m0: float = 1.0,
                     kp: float = 3.0, kv: float = 10.0) -> CartPoleDesign:
    """Md(q1), J2(q, p) IDA-PBC of the cart-pole (module docstring)."""
    system = system or cart_pole()
    q1, q2 = system.q
    m, ell, g = (system.symbol(n) for n in ("m", "l", "g"))
    params = (
        Parameter("kappa", kappa, "1", "scale of Md: n2 = kappa cos^2 q1", _SRC, "positive"),
        Parameter("m0", m0, "1", "constant added to md22 (Md > 0)", _SRC, "positive"),
        Parameter("kp", kp, "J/m^2", "gain of Phi(z) = kp z^2 / 2", _SRC, "positive"),
        Parameter("kv", kv, "1", "damping injection gain Kv", _SRC, "positive"),
    )
    ks, m0s, kps, kvs = (p.symbol for p in params)
    c, s = sp.cos(q1), sp.sin(q1)
    J, beta = system.M[0, 0], sp.simplify(system.M[0, 1] / c)
    n2 = ks * c ** 2
    n1 = -beta * ks * c ** 3 / (3 * J)
    ode = J * sp.diff(n1, q1) + beta * (c * sp.diff(n2, q1) + s * n2)  # the pt1^2 coefficient / n1
    if sp.simplify(ode) != 0:  # pragma: no cover - guards the closed form above
        raise DesignError(f"internal error: n1 does not solve the kinetic-energy ODE (residual {ode})")
    row = (sp.Matrix([[n1, n2]]) * system.M).applyfunc(sp.factor)
    md11, md12 = row[0], row[1]
    Md = sp.Matrix([[md11, md12], [md12, sp.factor(md12 ** 2 / md11) + m0s]])
    # In pt = Md^-1 p the KE matching form is pt^T Q pt + 2 (alpha^T pt) pt2 with
    # Q = Md d(M^-1)/dq1 Md + n1 dMd/dq1; Q11 = 0 is the ODE above, and the pt1 pt2 and pt2^2
    # coefficients fix alpha = (-Q12, -Q22 / 2).
    Q = Md * sp.diff(system.Minv, q1) * Md + n1 * sp.diff(Md, q1)
    if sp.simplify(sp.cancel(Q[0, 0])) != 0:  # pragma: no cover - guards the construction
        raise DesignError("internal error: the pt1^2 coefficient of the KE matching form does not vanish")
    alpha = sp.Matrix([sp.cancel(-Q[0, 1]), sp.cancel(-Q[1, 1] / 2)])
    ptil = Md.inv() * sp.Matrix(system.p)
    j = (alpha.T * ptil)[0]
    J2 = sp.Matrix([[0, j], [-j, 0]])
    z = q2 + 3 * ell * sp.log((1 + s) / c)
    Vd = 3 * m * g * ell ** 2 / (2 * ks * c ** 2) + kps * z ** 2 / 2
    # Constants are numbers: the functions of q are reported at q = q_e = 0.
    at0 = {q1: 0, q2: 0}
    consts = tuple((f"{k}(q_e)", sp.simplify(v.subs(at0))) for k, v in
                   (("n1", n1), ("n2", n2), ("alpha1", alpha[0]), ("alpha2", alpha[1])))
    return CartPoleDesign(system, Md, Vd, sp.Matrix([[kvs]]), J2, (0.0, 0.0), params, consts,
                          name="cart-pole IDA-PBC (Md(q1), J2; Acosta et al. 2005 route)")
