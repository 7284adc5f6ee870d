"""The disk-on-disk (§7.1, eqs. 59-60): a disk rolling without slipping on an actuated disk.

q1 is the angle of the actuated (lower) disk, q2 the angle from the vertical of the line
joining the disk centres; q = (0, 0) is the upper disk balanced on top.  G = [1, 0]^T.

Inertia matrix.  The printed m22 = 2 m2 (r1 + r2) has units kg m while m11 and m12 are in
kg m^2, so it cannot be right as printed.  The Lagrangian of two thin rings (moments of
inertia m_i r_i^2) rolling without slipping gives exactly the printed m11 and m12 and
m22 = 2 m2 (r1 + r2)^2: the printed entry lacks the square.  ``inertia="lagrangian"``
(default) uses that entry; ``inertia="printed"`` the literal one, for comparison.  The
derivation is :func:`disk_on_disk_inertia_from_lagrangian` and is checked in the tests.
"""

from __future__ import annotations

from functools import cache
from typing import Any, cast

import sympy as sp

from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

_SRC = "paper §7.2 (values from its ref. [22])"


def _parameters():
    return (
        Parameter("m1", 0.235, "kg", "mass of the actuated (lower) disk", _SRC, "positive"),
        Parameter("m2", 0.0216, "kg", "mass of the rolling (upper) disk", _SRC, "positive"),
        Parameter("r1", 0.15, "m", "radius of the lower disk", _SRC, "positive"),
        Parameter("r2", 0.075, "m", "radius of the upper disk", _SRC, "positive"),
        Parameter("g", 9.81, "m/s^2",
                  "gravitational acceleration (not printed in §7; 9.81 reproduces the printed "
                  "theta = 0.0477, 9.8 would give 0.0476)", "docs/paper-notes.md", "positive"),
    )


@cache
def disk_on_disk(*, inertia: str = "lagrangian", **values: float) -> MechanicalSystem:
    """The disk-on-disk model (eqs. 59-60) with the inertia entry chosen by ``inertia``;
    ``values`` (m1, m2, r1, r2, g) override the nominal values (``system.with_values``)."""
    if inertia not in ("lagrangian", "printed"):
        raise ValueError(f"inertia must be 'lagrangian' or 'printed', got {inertia!r}")
    q1, q2 = sp.symbols("q1 q2", real=True)
    params = _parameters()
    m1, m2, r1, r2, g = (p.symbol for p in params)
    m11 = r1 ** 2 * (m1 + m2)
    m12 = -m2 * r1 * (r1 + r2)
    m22 = 2 * m2 * (r1 + r2) ** 2 if inertia == "lagrangian" else 2 * m2 * (r1 + r2)
    M = sp.Matrix([[m11, m12], [m12, m22]])
    V = m2 * g * (r1 + r2) * sp.cos(q2)
    G = sp.Matrix([1, 0])
    system = MechanicalSystem(
        "disk-on-disk" if inertia == "lagrangian" else "disk-on-disk-printed-inertia",
        (q1, q2), M, V, G, params, angles=(True, True),
        description="disk-on-disk, lower disk actuated; q = 0 upper disk on top (eqs. 59-60)",
        source="Ryalat, Laila, ElMoaqet (2021) §7.1; Ryu, Ruggiero, Lynch (2013)",
    )
    # cast: mypy reads **values as possibly binding with_values(source=...) to a float
    return system.with_values(**cast(dict[str, Any], values)) if values else system


def disk_on_disk_inertia_from_lagrangian(ring_inertia: bool = True) -> sp.Matrix:
    """Derive M from the kinetic energy of two disks, the upper rolling without slipping.

    With the lower disk angle q1, the line-of-centres angle q2 and the upper disk's absolute
    angle ``phi2 = ((r1 + r2) q2 - r1 q1) / r2`` (rolling constraint), the kinetic energy is
    ``1/2 I1 q1'^2 + 1/2 m2 (r1 + r2)^2 q2'^2 + 1/2 I2 phi2'^2``.  Rings have
    ``I_i = m_i r_i^2``; solid disks ``I_i = m_i r_i^2 / 2``.  Returns M with
    ``T = 1/2 qdot^T M qdot``.
    """
    m1, m2, r1, r2 = (p.symbol for p in _parameters()[:4])
    dq1, dq2 = sp.symbols("dq1 dq2", real=True)
    factor = 1 if ring_inertia else sp.Rational(1, 2)
    I1, I2 = factor * m1 * r1 ** 2, factor * m2 * r2 ** 2
    dphi2 = ((r1 + r2) * dq2 - r1 * dq1) / r2
    T = (I1 * dq1 ** 2 + m2 * (r1 + r2) ** 2 * dq2 ** 2 + I2 * dphi2 ** 2) / 2
    return sp.hessian(sp.expand(T), (dq1, dq2)).applyfunc(sp.factor)
