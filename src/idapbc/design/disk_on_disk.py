"""The disk-on-disk IDA-PBC design of §7.1 (from ref. [22]), derived rather than transcribed.

Md = [[k1, k2], [k2, k3]] constant, J2 = 0.  With M constant the PE matching PDE always has
the constant direction (alpha3, 1) (second row of Md M^-1), so
``Vd = c theta cos q2 + kp (q1 - alpha3 q2)^2 / 2`` with ``c = Delta_M / (k3 m11 - k2 m12)``.
The printed eq. (63) writes ``-alpha4 theta cos q2`` with ``alpha4 = (k3 m11 - k2 m12) / Delta_M``:
that is ``-1/c``, the reciprocal with the wrong sign, and it does not satisfy the matching
equation.  We keep the printed form ``-alpha4 theta cos q2`` and define
``alpha4 = -Delta_M / (k3 m11 - k2 m12)``; alpha1..alpha3 of (61) are confirmed by the derivation.
"""

from __future__ import annotations

from functools import cache

import sympy as sp

from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.design.matching import solve_potential_matching
from idapbc.model.systems.disk_on_disk import disk_on_disk
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

_SRC = "paper §7.2 (modified from ref. [22])"

PRINTED = {"k1": 0.4, "k2": -0.03, "k3": 0.003, "kp": 0.00001, "kv": 0.5, "theta": 0.0477}


def uncertain_disk_on_disk(inertia: str = "lagrangian") -> MechanicalSystem:
    """The disk-on-disk with the uncertain potential term ``theta = m2 g (r1 + r2)`` as a parameter (§7.2)."""
    base = disk_on_disk(inertia=inertia)
    m2, g, r1, r2 = (base.symbol(n) for n in ("m2", "g", "r1", "r2"))
    return base.with_potential_parameters(
        {"theta": m2 * g * (r1 + r2)}, units={"theta": "J"},
        descriptions={"theta": "uncertain potential term m2 g (r1 + r2) (§7.2)"})


@cache
def disk_on_disk_design(system: MechanicalSystem | None = None, *, k1: float = 0.4, k2: float = -0.03,
                        k3: float = 0.003, kp: float = 0.00001, kv: float = 0.5) -> IDAPBCDesign:
    """IDA-PBC design of §7.1 on the model with ``theta`` as a parameter."""
    system = system or uncertain_disk_on_disk()
    params = (
        Parameter("k1", k1, "1", "(1,1) entry of Md", _SRC),
        Parameter("k2", k2, "1", "(1,2) entry of Md", _SRC),
        Parameter("k3", k3, "1", "(2,2) entry of Md", _SRC),
        Parameter("kp", kp, "J", "energy-shaping gain of (q1 - alpha3 q2)^2 / 2", _SRC, "positive"),
        Parameter("kv", kv, "1", "damping injection gain Kv", _SRC, "positive"),
    )
    k1s, k2s, k3s, kps, kvs = (p.symbol for p in params)
    Md = sp.Matrix([[k1s, k2s], [k2s, k3s]])
    sol = solve_potential_matching(system, Md)
    q1, q2 = system.q
    z = sol.homogeneous[0]
    alpha3 = -sp.diff(z, q2)
    Vd = sol.particular + kps * z ** 2 / 2
    design = IDAPBCDesign(system, Md, Vd, sp.Matrix([[kvs]]), None, (0.0, 0.0), params, (),
                          tuple(PRINTED.items()), name="disk-on-disk IDA-PBC (§7.1)")
    m11, m12, m22 = system.M[0, 0], system.M[0, 1], system.M[1, 1]
    dM = sp.factor(system.M.det())
    dMd = k1s * k3s - k2s ** 2
    theta = system.symbol("theta") if "theta" in system.parameter_names else None
    consts = [("alpha3", sp.simplify(alpha3)), ("Delta_M", dM), ("Delta_Md", dMd)]
    if theta is not None:
        u0 = design.u[0].subs({p: 0 for p in system.p})
        consts.append(("alpha1", sp.simplify(sp.diff(u0, theta) / sp.sin(q2))))
        consts.append(("alpha2", sp.simplify(-sp.diff(u0, q1))))
        consts.append(("alpha4", sp.simplify(-sp.diff(sol.particular, theta) / sp.cos(q2))))
    consts += [
        ("alpha1_printed", (k2s * m11 - k1s * m12) / (k3s * m11 - k2s * m12)),
        ("alpha2_printed", kps * dMd / (k3s * m11 - k2s * m12)),
        ("alpha3_printed", (k2s * m22 - k3s * m12) / (k3s * m11 - k2s * m12)),
        ("alpha4_printed", (k3s * m11 - k2s * m12) / dM),
    ]
    return IDAPBCDesign(system, Md, Vd, sp.Matrix([[kvs]]), None, (0.0, 0.0), params, tuple(consts),
                        tuple(PRINTED.items()), name="disk-on-disk IDA-PBC (§7.1)")


def printed_control_law(design: IDAPBCDesign) -> sp.Expr:
    """Eq. (61) with alpha1..alpha3 as printed (they are consistent)."""
    s = design.system
    q1, q2 = s.q
    p1, p2 = s.p
    k1, k2, k3 = design.Md[0, 0], design.Md[0, 1], design.Md[1, 1]
    kv = design.Kv[0, 0]
    a1, a2, a3 = (design.constant(f"alpha{i}_printed") for i in (1, 2, 3))
    theta = s.symbol("theta")
    return a1 * theta * sp.sin(q2) - a2 * (q1 - a3 * q2) - kv / (k1 * k3 - k2 ** 2) * (k3 * p1 - k2 * p2)
