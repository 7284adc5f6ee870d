"""The Pendubot: the two-link arm of the Acrobot actuated at the shoulder instead of the elbow.

Coordinates as for :func:`idapbc.model.systems.acrobot.acrobot` (q1 shoulder angle from the upright,
q2 elbow angle relative to link 1; q = 0 upright), the same M(q) and V(q) in c1..c5
(:func:`idapbc.model.systems.acrobot.two_link_constants`), and G = [1, 0]^T.

Nominal values: the parameters theta1..theta5 of the Pendubot of Block and Spong (1995) as
recalled here (0.0308, 0.0106, 0.0095 kg m^2; 0.2086, 0.0630 kg m), not checked against
that text; pass your own values, or use :func:`pendubot_from_physical`.
"""

from __future__ import annotations

from functools import cache
from typing import Any, cast

import sympy as sp

from idapbc.model.systems.acrobot import physical_values, two_link_model
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

_SRC = "Block & Spong (1995) Pendubot, theta1..theta5 as recalled (not checked against the text)"


@cache
def pendubot(**values: float) -> MechanicalSystem:
    """The Pendubot model; ``values`` (g, c1..c5) override the nominal values."""
    q1, q2 = sp.symbols("q1 q2", real=True)
    params = (
        Parameter("g", 9.81, "m/s^2", "gravitational acceleration", "standard gravity", "positive"),
        Parameter("c1", 0.0308, "kg m^2", "inertia constant c1 (theta1)", _SRC, "positive"),
        Parameter("c2", 0.0106, "kg m^2", "inertia constant c2 (theta2)", _SRC, "positive"),
        Parameter("c3", 0.0095, "kg m^2", "inertia coupling constant c3 (theta3)", _SRC, "positive"),
        Parameter("c4", 0.2086, "kg m", "gravity constant c4 (theta4, first link)", _SRC, "positive"),
        Parameter("c5", 0.0630, "kg m", "gravity constant c5 (theta5, second link)", _SRC, "positive"),
    )
    M, V = two_link_model(q1, q2, params)
    system = MechanicalSystem(
        "pendubot", (q1, q2), M, V, sp.Matrix([1, 0]), params, angles=(True, True),
        description="Pendubot, shoulder actuated; q = 0 upright",
        source="two-link arm of Spong (Acrobot model) with G = [1, 0]^T; Block & Spong (1995)",
    )
    # cast: mypy reads **values as possibly binding with_values(source=...) to a float
    return system.with_values(**cast(dict[str, Any], values)) if values else system


def pendubot_from_physical(m1: float, m2: float, l1: float, lc1: float, lc2: float, I1: float, I2: float,
                           g: float = 9.81) -> MechanicalSystem:
    """The Pendubot of a two-link arm given by masses, lengths, centre-of-mass distances and
    link inertias about the centres of mass (see :func:`two_link_constants`)."""
    values, source = physical_values(m1, m2, l1, lc1, lc2, I1, I2, g)
    return pendubot().with_values(source=source, **values)
