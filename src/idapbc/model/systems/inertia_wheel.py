"""The inertia-wheel pendulum (Ortega, Spong, Gómez-Estern & Blankenstein, IEEE TAC 47(8), 2002).

A pendulum with a rotating wheel at its tip; the motor between pendulum and wheel is the only
actuator.  q1 is the pendulum angle from the upright (q1 = 0 balanced on top), q2 the wheel
angle, G = [0, 1]^T (the torque acts on the wheel coordinate).  The inertia matrix is constant,

    M = [[I1, I2], [I2, I2]],   V = m3 (cos q1 - 1),

with I1 the inertia of pendulum plus wheel about the pivot, I2 the wheel inertia and
m3 = (m_p l_p + m_w l) g the gravity constant.  The publication writes the model in absolute
angles with M = diag(I1', I2), G = [-1, 1]^T; with q2 the relative wheel angle, I1 = I1' + I2
(docs/systems/inertia-wheel.md, "Comparison with the publication").
"""

from __future__ import annotations

from functools import cache
from typing import Any, cast

import sympy as sp

from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

# Laboratory values, not those of the publication's simulations; what a literature search found
# is in docs/systems/inertia-wheel.md ("Comparison with the publication").
_SRC_J = ("laboratory reaction-wheel pendulum: this value occurs in a public MATLAB parameter file "
          "(docs/systems/inertia-wheel.md, Comparison with the publication)")
_SRC_M3 = ("illustrative: not found in any searched source; the same parameter file gives m g l = 0.3548 "
           "(docs/systems/inertia-wheel.md)")


@cache
def inertia_wheel(**values: float) -> MechanicalSystem:
    """The inertia-wheel pendulum; ``values`` (I1, I2, m3) override the nominal values."""
    q1, q2 = sp.symbols("q1 q2", real=True)
    params = (
        Parameter("I1", 4.572e-3, "kg m^2", "inertia of pendulum and wheel about the pivot", _SRC_J, "positive"),
        Parameter("I2", 2.495e-5, "kg m^2", "inertia of the wheel", _SRC_J, "positive"),
        Parameter("m3", 0.3544, "N m", "gravity constant (m_p l_p + m_w l) g", _SRC_M3, "positive"),
    )
    I1, I2, m3 = (p.symbol for p in params)
    M = sp.Matrix([[I1, I2], [I2, I2]])
    V = m3 * (sp.cos(q1) - 1)
    system = MechanicalSystem(
        "inertia-wheel", (q1, q2), M, V, sp.Matrix([0, 1]), params, angles=(True, True),
        description="inertia-wheel pendulum, wheel actuated; q1 = 0 upright",
        source="Ortega, Spong, Gómez-Estern, Blankenstein, IEEE TAC 47(8) 2002, §V",
    )
    # cast: mypy reads **values as possibly binding with_values(source=...) to a float
    return system.with_values(**cast(dict[str, Any], values)) if values else system
