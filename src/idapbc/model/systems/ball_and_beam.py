"""The ball-and-beam in the normalised form of Ortega, Spong, Gómez-Estern & Blankenstein (2002).

q1 is the ball position along the beam, q2 the beam angle; the beam torque is the input,
G = [0, 1]^T.  With the ball a point mass (mass normalised to 1) and the beam inertia J_b = L^2
(times the ball mass),

    M(q1) = diag(1, L^2 + q1^2),   V = g q1 sin q2.

M depends on the unactuated q1, so an IDA-PBC needs Md(q1).  Nominal values are illustrative.
"""

from __future__ import annotations

from functools import cache
from typing import Any, cast

import sympy as sp

from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

_SRC = "illustrative values (docs/systems/ball-and-beam.md)"


@cache
def ball_and_beam(**values: float) -> MechanicalSystem:
    """The normalised ball-and-beam; ``values`` (L, g) override the nominal values."""
    q1, q2 = sp.symbols("q1 q2", real=True)
    params = (
        Parameter("L", 1.0, "m", "beam inertia as a length: J_beam / m_ball = L^2", _SRC, "positive"),
        Parameter("g", 9.81, "m/s^2", "gravitational acceleration", "standard gravity", "positive"),
    )
    L, g = (p.symbol for p in params)
    M = sp.Matrix([[1, 0], [0, L ** 2 + q1 ** 2]])
    V = g * q1 * sp.sin(q2)
    system = MechanicalSystem(
        "ball-and-beam", (q1, q2), M, V, sp.Matrix([0, 1]), params, angles=(False, True),
        description="ball-and-beam, beam torque actuated (normalised, Ortega et al. 2002)",
        source="Ortega, Spong, Gómez-Estern, Blankenstein, IEEE TAC 47(8) 2002",
        coordinate_units=("m", "rad"),
    )
    # cast: mypy reads **values as possibly binding with_values(source=...) to a float
    return system.with_values(**cast(dict[str, Any], values)) if values else system
