"""IDA-PBC for the ball-and-beam with Md(q1) and J2(q, p), derived here along the route of
Ortega et al. (2002) / Acosta et al. (2005) (not compared with the printed design).

With N = [n1(q1), n2] the first row of Md M^-1 (M = diag(1, L^2 + q1^2)), the pt1^2 coefficient of
the kinetic-energy matching form is ``n1 n1' - 2 q1 n2^2``: with n2 = kappa constant,
``n1 = sqrt(2 kappa^2 q1^2 + c0)``.  Md's first row is N M: md11 = n1, md12 = kappa (L^2 + q1^2);
md22 = md12^2 / md11 + m0 (Md > 0 everywhere).  J2 follows from
:func:`idapbc.design.synthesis.j2_from_kinetic_matching`.  The PE matching PDE
``n1 d1 Vd + kappa d2 Vd = g sin q2`` has the particular solution -(g / kappa) cos q2 and the
characteristic coordinate ``z = q2 - asinh(sqrt(2) kappa q1 / sqrt(c0)) / sqrt(2)``:

    Vd = (g / kappa)(1 - cos q2) + kp z^2 / 2.
"""

from __future__ import annotations

from functools import cache

import sympy as sp

from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.design.synthesis import j2_from_kinetic_matching
from idapbc.errors import DesignError
from idapbc.model.systems.ball_and_beam import ball_and_beam
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

_SRC = "derived here (docs/systems/ball-and-beam.md)"

ZOO_INFO = {
    "name": "ball-and-beam",
    "title": "ball-and-beam with Md(q1) and J2 (Ortega et al. 2002 structure, derived)",
    "x0": (0.5, 0.0, 0.0, 0.0),
    "t1": 30.0,
    "controllers": ("ida-pbc", "adaptive-friction-ce", "adaptive-potential-ce"), "uncertain": ("g",),
    "source": "Ortega, Spong, Gómez-Estern, Blankenstein, IEEE TAC 47(8) 2002; design derived in "
              "idapbc.design.ball_and_beam",
}


@cache
def ball_and_beam_design(system: MechanicalSystem | None = None, *, kappa: float = 1.0, c0: float = 1.0,
                         m0: float = 1.0, kp: float = 3.0, kv: float = 3.0) -> IDAPBCDesign:
    """Md(q1), J2(q, p) IDA-PBC of the ball-and-beam (module docstring)."""
    system = system or ball_and_beam()
    q1, q2 = system.q
    g = system.symbol("g")
    params = (
        Parameter("kappa", kappa, "1", "n2 = kappa (second entry of the first row of Md M^-1)", _SRC, "positive"),
        Parameter("c0", c0, "1", "integration constant of n1^2 = 2 kappa^2 q1^2 + c0", _SRC, "positive"),
        Parameter("m0", m0, "1", "constant added to md22 (Md > 0)", _SRC, "positive"),
        Parameter("kp", kp, "J", "gain of Phi(z) = kp z^2 / 2", _SRC, "positive"),
        Parameter("kv", kv, "1", "damping injection gain Kv", _SRC, "positive"),
    )
    ks, c0s, m0s, kps, kvs = (p.symbol for p in params)
    # sqrt(c0) sqrt(1 + 2 kappa^2 q1^2 / c0): the same radicand as d/dq1 of the asinh in z below,
    # so the zero test sees one square root.
    n1 = sp.sqrt(c0s) * sp.sqrt(1 + 2 * ks ** 2 * q1 ** 2 / c0s)
    row = sp.Matrix([[n1, ks]]) * system.M
    Md = sp.Matrix([[row[0], row[1]], [row[1], sp.cancel(row[1] ** 2 / row[0]) + m0s]])
    J2, alpha, q11 = j2_from_kinetic_matching(system, Md)
    if sp.simplify(q11) != 0:  # pragma: no cover - guards the ODE solution above
        raise DesignError(f"internal error: n1 does not solve the kinetic-energy ODE (residual {q11})")
    z = q2 - sp.asinh(sp.sqrt(2) * ks * q1 / sp.sqrt(c0s)) / sp.sqrt(2)
    Vd = g / ks * (1 - sp.cos(q2)) + kps * z ** 2 / 2
    # Constants are numbers: the functions of q are reported at q = q_e = 0.
    at0 = {q1: 0, q2: 0}
    consts = tuple((f"{k}(q_e)", sp.simplify(v.subs(at0))) for k, v in
                   (("n1", n1), ("alpha1", alpha[0]), ("alpha2", alpha[1])))
    return IDAPBCDesign(system, Md, Vd, sp.Matrix([[kvs]]), J2, (0.0, 0.0), params, consts,
                        name="ball-and-beam IDA-PBC (Md(q1), J2; derived)")
