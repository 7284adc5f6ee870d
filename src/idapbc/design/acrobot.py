"""The Acrobot IDA-PBC design of §6.1 (from refs. [22, 31]), derived rather than transcribed.

Md = [[m1, m2], [m2, m3]] is constant, J2 = 0.  The kinetic-energy matching equation holds
because M depends on q2 only and G_perp = [1, 0].  The potential-energy matching equation
is a constant-direction PDE only if m1 = m2 (1 -+ sqrt(c1/c2)) (:func:`solve_direction_conditions`);
the printed m1 = 0.3386 is the "-" root rounded, and mu = -0.6019 is the rounded slope of the
characteristic, mu = m2 / (m1 - 2 m2).  The constants b1..b4 (never printed: "given in [22]")
come out of the particular solution; the free part is Phi(z) = k0 cos z + ku z^2 / 2 with
z = q1 - mu q2, which reproduces the printed gradient of Vd.
"""

from __future__ import annotations

from functools import cache

import sympy as sp

from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.design.matching import harmonic_coefficients, solve_direction_conditions, solve_potential_matching
from idapbc.errors import DesignError
from idapbc.model.systems.acrobot import acrobot
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

_SRC = "paper §6.2"

#: Values printed in §6.2 (rounded to four digits by the paper).
PRINTED = {"m1": 0.3386, "m2": 1.0, "m3": 5.9073, "mu": -0.6019, "k0": -350.0, "ku": 10.0, "kv": 12.0}

#: Harmonics of d Vd / d q1 and the names §6.1 gives their (negated) coefficients.
_HARMONICS = {"b1": (1, 0), "b2": (1, 1), "b3": (1, 2), "b4": (1, -1)}


def _design_parameters(m2: float, m3: float, k0: float, ku: float, kv: float) -> tuple[Parameter, ...]:
    return (
        Parameter("m2", m2, "1", "off-diagonal entry of Md", _SRC, "real"),
        Parameter("m3", m3, "1", "(2,2) entry of Md (free in the matching equations)", _SRC, "real"),
        Parameter("k0", k0, "J", "gain of the cos(z) term of Vd", _SRC, "real"),
        Parameter("ku", ku, "J", "gain of the z^2/2 term of Vd", _SRC, "real"),
        Parameter("kv", kv, "1", "damping injection gain Kv", _SRC, "positive"),
    )


@cache
def acrobot_design(system: MechanicalSystem | None = None, *, constants: str = "derived",
                   m2: float = 1.0, m3: float = 5.9073, k0: float = -350.0, ku: float = 10.0,
                   kv: float = 12.0, root: str = "paper") -> IDAPBCDesign:
    """IDA-PBC design of §6.1 for the Acrobot.

    ``root`` picks the root of the direction condition: ``"paper"`` (default) is
    ``m1 = m2 (1 - sqrt(c1/c2))``, the family of the printed m1 = 0.3386; ``"other"`` is
    ``m1 = m2 (1 + sqrt(c1/c2))``.  The choice is symbolic, so it does not depend on the
    parameter values; whether the chosen family is feasible (Md > 0, Vd with a minimum) for
    a given geometry is for :meth:`IDAPBCDesign.verify` and :mod:`idapbc.design.synthesis`.

    ``constants="derived"`` (default) uses the m1 and mu fixed by the matching equation;
    ``constants="printed"`` substitutes the printed, rounded m1 = 0.3386 and mu = -0.6019
    (keeping the derived b1..b4), to measure how far the printed design is from matching.
    """
    system = system or acrobot()
    if constants not in ("derived", "printed"):
        raise ValueError(f"constants must be 'derived' or 'printed', got {constants!r}")
    if root not in ("paper", "other"):
        raise DesignError(f"root must be 'paper' (m1 = m2 (1 - sqrt(c1/c2))) or 'other' "
                          f"(m1 = m2 (1 + sqrt(c1/c2))), got {root!r}")
    params = _design_parameters(m2, m3, k0, ku, kv)
    m2s, m3s, k0s, kus, kvs = (p.symbol for p in params)
    m1 = sp.Symbol("m1", real=True)
    Md_free = sp.Matrix([[m1, m2s], [m2s, m3s]])
    roots = solve_direction_conditions(system, Md_free, [m1])
    sub = system.nominal_subs()
    sub.update({p.symbol: p.value for p in params})
    m1_expr = _pick_root(roots, m1, system, m2s, root)
    Md = Md_free.subs(m1, m1_expr)
    sol = solve_potential_matching(system, Md)
    q1, q2 = system.q
    z = sol.homogeneous[0]
    mu = -sp.diff(z, q2)
    b = {}
    harmonics = harmonic_coefficients(sp.diff(sol.particular, q1), system.q)
    by_arg = {(sp.diff(a, q1), sp.diff(a, q2)): c for a, c in harmonics.items()}
    for name, key in _HARMONICS.items():
        b[name] = sp.simplify(-by_arg.pop(key, sp.S.Zero))
    if by_arg:
        raise DesignError(f"unexpected harmonics in the Acrobot Vd: {by_arg}")
    if constants == "printed":
        Md = Md_free.subs(m1, PRINTED["m1"])
        z = q1 - PRINTED["mu"] * q2
        b = {k: v.subs(sub) for k, v in b.items()}
        Vd_p = sum(bk * sp.cos(q1 + nk * q2) for (name, (_, nk)), bk in
                   zip(_HARMONICS.items(), b.values()))
    else:
        Vd_p = sol.particular
    Vd = Vd_p + k0s * sp.cos(z) + kus * z ** 2 / 2
    consts = [("m1", Md[0, 0]), ("mu", mu if constants == "derived" else sp.Float(PRINTED["mu"])),
              ("lambda", sol.direction[1]), *b.items(), ("det_Md", sp.simplify(Md.det()))]
    return IDAPBCDesign(system, Md, Vd, sp.Matrix([[kvs]]), None, (0.0, 0.0), params, tuple(consts),
                        tuple(PRINTED.items()),
                        name=f"Acrobot IDA-PBC (§6.1, {constants} constants)")


def _pick_root(roots: list[dict], m1: sp.Symbol, system: MechanicalSystem, m2: sp.Symbol, root: str) -> sp.Expr:
    """The root ``m2 (1 -+ sqrt(c1/c2))`` named by ``root``, identified symbolically.

    (Before, the root closest to the printed 0.3386 was taken at the nominal values: for other
    geometries that silently switched family, e.g. to m1 < 0 for dm_control's Acrobot.)
    """
    c1, c2 = system.symbol("c1"), system.symbol("c2")
    target = m2 * (1 - sp.sqrt(c1 / c2)) if root == "paper" else m2 * (1 + sp.sqrt(c1 / c2))
    for r in roots:
        if sp.simplify(r[m1] - target) == 0:
            return r[m1]
    raise DesignError(f"the direction condition has no root m1 = {target}; its roots are "
                      f"{[str(r[m1]) for r in roots]}: this is not the §6.1 Acrobot structure")


def printed_grad_Vd(design: IDAPBCDesign) -> sp.Matrix:
    """The gradient of Vd as printed in §6.1, built from the design's k0, ku, mu and b1..b4."""
    q1, q2 = design.system.q
    k0, ku = design.parameters[2].symbol, design.parameters[3].symbol
    mu = design.constant("mu")
    b1, b2, b3, b4 = (design.constant(f"b{i}") for i in range(1, 5))
    z = q1 - mu * q2
    d1 = (-k0 * sp.sin(z) - b1 * sp.sin(q1) - b2 * sp.sin(q1 + q2) - b3 * sp.sin(q1 + 2 * q2)
          - b4 * sp.sin(q1 - q2) + ku * z)
    d2 = (k0 * mu * sp.sin(z) - b2 * sp.sin(q1 + q2) - ku * mu * z - 2 * b3 * sp.sin(q1 + 2 * q2)
          + b4 * sp.sin(q1 - q2))
    return sp.Matrix([d1, d2])


def printed_control_law(design: IDAPBCDesign) -> sp.Expr:
    """Eq. (57) as printed, in the design's symbols."""
    s = design.system
    q1, q2 = s.q
    p = sp.Matrix(s.p)
    m1, m2, m3 = design.Md[0, 0], design.Md[0, 1], design.Md[1, 1]
    kv = design.Kv[0, 0]
    kin = (p.T * sp.diff(s.Minv, q2) * p)[0, 0] / 2
    return (sp.diff(s.V, q2) + kin - (sp.Matrix([[0, 1]]) * design.Md * s.Minv * design.grad_Vd)[0, 0]
            + kv / (m1 * m3 - m2 ** 2) * (m2 * s.p[0] - m1 * s.p[1]))
