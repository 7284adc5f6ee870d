"""The cart-pole: a point-mass pendulum on a cart, the cart force the only input.

q1 is the pendulum angle from the upright (q1 = 0 balanced on top), q2 the cart position;
G = [0, 1]^T.  The Lagrangian of a point mass m at distance l from the pivot on a cart of
mass mc gives (checked in tests/test_zoo.py)

    M(q1) = [[m l^2, m l cos q1], [m l cos q1, mc + m]],   V = m g l cos q1.

M depends on the unactuated q1, which is why an IDA-PBC needs Md(q1) (Acosta, Ortega, Astolfi
& Mahindrakar, IEEE TAC 50(12), 2005).  Nominal values are illustrative, not the publication's.
"""

from __future__ import annotations

from functools import cache
from typing import Any, cast

import sympy as sp

from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

_SRC = "illustrative values (docs/systems/cart-pole.md)"


@cache
def cart_pole(**values: float) -> MechanicalSystem:
    """The cart-pole model; ``values`` (mc, m, l, g) override the nominal values."""
    q1, q2 = sp.symbols("q1 q2", real=True)
    params = (
        Parameter("mc", 1.0, "kg", "mass of the cart", _SRC, "positive"),
        Parameter("m", 0.1, "kg", "mass of the pendulum bob (point mass)", _SRC, "positive"),
        Parameter("l", 0.5, "m", "pendulum length (pivot to bob)", _SRC, "positive"),
        Parameter("g", 9.81, "m/s^2", "gravitational acceleration", "standard gravity", "positive"),
    )
    mc, m, ell, g = (p.symbol for p in params)
    M = sp.Matrix([[m * ell ** 2, m * ell * sp.cos(q1)], [m * ell * sp.cos(q1), mc + m]])
    V = m * g * ell * sp.cos(q1)
    system = MechanicalSystem(
        "cart-pole", (q1, q2), M, V, sp.Matrix([0, 1]), params, angles=(True, False),
        description="cart-pole, cart force actuated; q1 = 0 pendulum upright",
        source="point-mass pendulum on a cart; IDA-PBC of Acosta, Ortega, Astolfi, Mahindrakar (2005)",
        coordinate_units=("rad", "m"),
    )
    # cast: mypy reads **values as possibly binding with_values(source=...) to a float
    return system.with_values(**cast(dict[str, Any], values)) if values else system
