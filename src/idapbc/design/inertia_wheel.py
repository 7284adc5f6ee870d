"""IDA-PBC for the inertia-wheel pendulum with a constant Md (structure of Ortega et al. 2002, §V).

Md = [[a1, a2], [a2, a3]] constant, J2 = 0.  M is constant, so the kinetic-energy matching
equation holds trivially and the potential-energy matching PDE has the constant direction of
``G_perp Md M^-1``.  Solving it (:func:`solve_potential_matching`) gives

    Vd = m3 (I1 - I2) / (a1 - a2) cos q1 + Phi(z),   z = q1 + gamma q2,
    gamma = I2 (a1 - a2) / (I2 a1 - I1 a2),

and with ``Phi(z) = kp z^2 / 2`` the Hessian of Vd at 0 is positive definite iff
``kp > 0`` and ``(I1 - I2) m3 / (a1 - a2) < 0``, i.e. ``a2 > a1`` (I1 > I2 always).  With
``a1 > 0`` and ``a1 a3 > a2^2`` (Md > 0) this is the feasible set; the constants and these
conditions are derived here (and checked in tests/test_zoo.py), not transcribed from the
publication.  Gains are illustrative, chosen so that the linearised
closed loop at the upright is well damped; see docs/systems/inertia-wheel.md.
"""

from __future__ import annotations

from functools import cache

import sympy as sp

from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.design.matching import solve_potential_matching
from idapbc.errors import DesignError
from idapbc.model.systems.inertia_wheel import inertia_wheel
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

_SRC = "derived here (docs/systems/inertia-wheel.md)"

#: Registration data for the zoo (the coordinator adds it to the registry).
ZOO_INFO = {
    "name": "inertia-wheel",
    "title": "inertia-wheel pendulum (Ortega et al. 2002), constant Md",
    # From 2.5 rad the closed loop settles at (q1, q2) = (-2 pi, 2 pi / gamma): upright, but another
    # minimum of Vd (Vd is not 2 pi-periodic in q1); docs/systems/inertia-wheel.md.
    "x0": (1.0, 0.0, 0.0, 0.0),
    "t1": 20.0,
    "controllers": ("ida-pbc", "adaptive-friction", "adaptive-friction-ce", "adaptive-potential-ce",
                    "adaptive-potential", "adaptive-potential-st"), "uncertain": ("m3",),
    "source": "Ortega, Spong, Gómez-Estern, Blankenstein, IEEE TAC 47(8) 2002; constants derived in "
              "idapbc.design.inertia_wheel",
    # x0 is not the publication's (unavailable here).  With Gamma >= 1e-3 Prop. 1 ends in a sustained
    # rotation from x0 = 2.5 rad (docs/systems/inertia-wheel.md), hence the small default.
    "controller_defaults": {"adaptive-friction": {"gamma": 1e-6}, "adaptive-friction-ce": {"gamma": 1e-6}},
}


@cache
def inertia_wheel_design(system: MechanicalSystem | None = None, *, a1: float = 1.0, a2: float = 2.0,
                         a3: float = 4.8, kp: float = 0.01, kv: float = 10.0) -> IDAPBCDesign:
    """Constant-Md IDA-PBC of the inertia-wheel pendulum (module docstring).

    Raises :class:`DesignError` naming the violated condition when the constants cannot give
    Md > 0 or a minimum of Vd at the upright (``a1 > 0``, ``a1 a3 > a2^2``, ``a2 > a1``, ``kp > 0``).
    """
    system = system or inertia_wheel()
    if not a1 > 0 or not a1 * a3 > a2 ** 2:
        raise DesignError(f"Md = [[a1, a2], [a2, a3]] must be positive definite: need a1 > 0 and a1 a3 > a2^2, "
                          f"got a1 = {a1}, a2 = {a2}, a3 = {a3}")
    if not a2 > a1:
        raise DesignError(f"Vd needs a2 > a1 for a minimum at the upright: its particular part "
                          f"m3 (I1 - I2)/(a1 - a2) cos q1 must curve upward there; got a1 = {a1}, a2 = {a2}")
    params = (
        Parameter("a1", a1, "1", "(1,1) entry of Md", _SRC),
        Parameter("a2", a2, "1", "(1,2) entry of Md", _SRC),
        Parameter("a3", a3, "1", "(2,2) entry of Md", _SRC),
        Parameter("kp", kp, "J", "gain of Phi(z) = kp z^2 / 2", _SRC, "positive"),
        Parameter("kv", kv, "1", "damping injection gain Kv", _SRC, "positive"),
    )
    a1s, a2s, a3s, kps, kvs = (p.symbol for p in params)
    Md = sp.Matrix([[a1s, a2s], [a2s, a3s]])
    sol = solve_potential_matching(system, Md)
    q1, q2 = system.q
    z = sol.homogeneous[0]
    Vd = sol.particular + kps * z ** 2 / 2
    consts = (("gamma", sp.simplify(sp.diff(z, q2))), ("Vd_cos_coefficient", sp.simplify(sol.particular / sp.cos(q1))))
    return IDAPBCDesign(system, Md, Vd, sp.Matrix([[kvs]]), None, (0.0, 0.0), params, consts,
                        name="inertia-wheel pendulum IDA-PBC (constant Md)")
