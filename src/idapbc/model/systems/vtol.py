"""The planar VTOL aircraft (PVTOL): thrust and rolling moment, three degrees of freedom.

q = (x, y, theta): horizontal and vertical position of the centre of mass and the roll angle;
u1 the thrust and u2 the rolling moment, both per unit mass / inertia.  The normalised model of
Hauser, Sastry & Meyer (Automatica 28(4), 1992), as used by Acosta, Ortega, Astolfi &
Mahindrakar (IEEE TAC 50(12), 2005, §VI):

    x'' = -u1 sin(theta) + eps u2 cos(theta),   y'' = u1 cos(theta) + eps u2 sin(theta) - g,
    theta'' = u2,

i.e. M = I, V = g y and the input matrix

    G(theta) = [[-sin(theta), eps cos(theta)], [cos(theta), eps sin(theta)], [0, 1]],

which depends on the unactuated geometry: the one system of the zoo without the paper's
Assumption 1 (constant G), so classical IDA-PBC only.  The hover equilibrium is q = 0 with
u = (g, 0).  Nominal values are assumptions, not taken from the publication: see
docs/systems/vtol.md.
"""

from __future__ import annotations

from functools import cache
from typing import Any, cast

import sympy as sp

from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

_SRC = "assumed value, not the publication's (docs/systems/vtol.md)"


@cache
def vtol(**values: float) -> MechanicalSystem:
    """The normalised PVTOL model; ``values`` (eps, g) override the nominal values."""
    x, y, th = sp.symbols("x y theta", real=True)
    params = (
        Parameter("eps", 0.1, "m", "coupling of the rolling moment into the lateral force "
                  "(wing-tip thrusters inclined to the body axis)", _SRC, "positive"),
        Parameter("g", 9.81, "m/s^2", "gravitational acceleration", "standard gravity", "positive"),
    )
    eps, g = (p.symbol for p in params)
    c, s = sp.cos(th), sp.sin(th)
    G = sp.Matrix([[-s, eps * c], [c, eps * s], [0, 1]])
    system = MechanicalSystem(
        "vtol", (x, y, th), sp.eye(3), g * y, G, params, angles=(False, False, True),
        description="planar VTOL aircraft, normalised (M = I): thrust u1 and rolling moment u2; "
                    "G depends on theta",
        source="Hauser, Sastry, Meyer, Automatica 28(4) 1992; IDA-PBC of Acosta, Ortega, Astolfi, "
               "Mahindrakar, IEEE TAC 50(12) 2005, §VI",
        coordinate_units=("m", "m", "rad"),
    )
    return system.with_values(**cast(dict[str, Any], values)) if values else system
