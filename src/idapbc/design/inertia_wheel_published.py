"""The inertia-wheel design of Ortega et al. (2002) entered with the publication's constants.

Ortega, Spong, Gómez-Estern & Blankenstein (IEEE TAC 47(8), 2002) write the pendulum in absolute
angles (M = diag(I1', I2), G = [-1, 1]^T) with Md' = [[b1, b2], [b2, b3]] and
Vd = I1' m3/(b1 + b2) cos q1 + k/2 (q2 + gamma2 q1)^2, as transcribed by two public
re-implementations (docs/systems/inertia-wheel.md, "Comparison with the publication").  The zoo
model uses the relative wheel angle, where this is exactly the family of
:func:`idapbc.design.inertia_wheel.inertia_wheel_design` with

    I1 = I1' + I2,  a1 = b1 + 2 b2 + b3,  a2 = b2 + b3,  a3 = b3,  kp = k (1 + gamma2)^2

(checked symbolically in tests/test_literature.py).  This function only maps the constants.
"""

from __future__ import annotations

from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.design.inertia_wheel import inertia_wheel_design
from idapbc.errors import DesignError
from idapbc.model.systems.inertia_wheel import inertia_wheel


def inertia_wheel_design_published(*, I1: float = 0.1, I2: float = 0.2, m3: float = 10.0, b1: float = 1.0,
                                   b2: float = -1.5, b3: float = 6.0, k: float = 0.1,
                                   kv: float = 10.0) -> IDAPBCDesign:
    """Our inertia-wheel design built from the publication's absolute-angle constants.

    ``I1`` is the publication's pendulum inertia (without the wheel), ``b1..b3`` its Md entries,
    ``k`` the gain of ``k/2 z^2`` in Vd and ``kv`` the damping gain.  The defaults are the numbers of
    the IFAC 2020 replication (Sandoval et al.): m11 = 0.1, m22 = 0.2, m3 = 10, a = (1, -1.5, 6), Vd gain
    0.1 (its law's kp = 3.75), kv = 10.  Raises :class:`DesignError` when b1 + b2 = 0 (gamma2 undefined)
    or when the mapped constants violate the conditions of :func:`inertia_wheel_design`.
    """
    if b1 + b2 == 0:
        raise DesignError("b1 + b2 must be non-zero: gamma2 = -I1 (b2 + b3)/(I2 (b1 + b2)) is undefined; "
                          "choose Md entries with b1 + b2 < 0 for a minimum of Vd at the upright")
    gamma2 = -I1 * (b2 + b3) / (I2 * (b1 + b2))
    system = inertia_wheel(I1=I1 + I2, I2=I2, m3=m3)
    return inertia_wheel_design(system, a1=b1 + 2 * b2 + b3, a2=b2 + b3, a3=b3, kp=k * (1 + gamma2) ** 2, kv=kv)
