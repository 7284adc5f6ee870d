"""The Acrobot (§6.1, eqs. 55-56): a two-link arm actuated at the elbow only.

Coordinates: q1 is the shoulder angle from the upright vertical, q2 the elbow angle
relative to the first link; q = (0, 0) is the upright equilibrium, (pi, 0) hanging down.
The input is the elbow torque, G = [0, 1]^T.

Inertia matrix.  The printed eq. (55) has ``c2 + 2 c3 cos q2`` off the diagonal; with it the
potential-energy matching equation of §6.1 (constant Md, straight characteristics) needs
m1 = m2 (1/2 +- sqrt(4 c1 + c2) / (2 sqrt c2)), i.e. m1 = 1.3292 (mu = 3.038) or the
indefinite m1 = -0.3292: neither is the printed m1 = 0.3386, mu = -0.6019.  The standard
Acrobot inertia matrix (Spong; Ortega et al. 2002, ref. [31]) has ``c2 + c3 cos q2``, and
with it the printed m1 and mu follow from the matching equation.  See docs/paper-notes.md.
"""

from __future__ import annotations

from functools import cache
from typing import Any, cast

import sympy as sp

from idapbc.errors import ParameterError
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter, check_value

_SRC = "paper §6.2 (values from its ref. [22])"

#: Physical parameters of a two-link planar arm, in the order of :func:`acrobot_from_physical`.
PHYSICAL = (
    ("m1", "kg", "mass of link 1"), ("m2", "kg", "mass of link 2"), ("l1", "m", "length of link 1"),
    ("lc1", "m", "joint 1 to centre of mass of link 1"), ("lc2", "m", "joint 2 to centre of mass of link 2"),
    ("I1", "kg m^2", "inertia of link 1 about its centre of mass"),
    ("I2", "kg m^2", "inertia of link 2 about its centre of mass"),
)


def two_link_constants(m1, m2, l1, lc1, lc2, I1, I2) -> dict:
    """c1..c5 of a two-link planar arm (Spong's parametrisation; numbers or SymPy expressions).

    ``c1 = m1 lc1^2 + m2 l1^2 + I1``, ``c2 = m2 lc2^2 + I2``, ``c3 = m2 l1 lc2``,
    ``c4 = m1 lc1 + m2 l1``, ``c5 = m2 lc2``, so that ``M11 = c1 + c2 + 2 c3 cos q2``,
    ``M12 = c2 + c3 cos q2``, ``M22 = c2`` and ``V = g (c4 cos q1 + c5 cos(q1 + q2))``
    with q1 measured from the upright.  Checked against a Lagrangian derivation with
    ``sympy.physics.mechanics`` in tests/test_zoo.py.
    """
    return {"c1": m1 * lc1 ** 2 + m2 * l1 ** 2 + I1, "c2": m2 * lc2 ** 2 + I2, "c3": m2 * l1 * lc2,
            "c4": m1 * lc1 + m2 * l1, "c5": m2 * lc2}


def physical_values(m1, m2, l1, lc1, lc2, I1, I2, g=9.81) -> tuple[dict, str]:
    """Validated c1..c5 and g from physical parameters, with a source string recording them."""
    raw = dict(zip([n for n, _, _ in PHYSICAL], (m1, m2, l1, lc1, lc2, I1, I2)))
    vals = {}
    for name, _, _ in PHYSICAL:
        kind = "nonnegative" if name.startswith("I") else "positive"
        vals[name] = check_value(name, raw[name], kind)
    g = check_value("g", g, "positive")
    if vals["lc1"] > vals["l1"]:
        raise ParameterError(f"lc1 = {vals['lc1']} exceeds l1 = {vals['l1']}: the centre of mass of link 1 "
                             "must lie on the link (0 < lc1 <= l1)")
    consts = two_link_constants(*(vals[n] for n, _, _ in PHYSICAL))
    consts["g"] = g
    text = ", ".join(f"{n} = {vals[n]:g}" for n, _, _ in PHYSICAL)
    return consts, f"computed from physical parameters ({text}, g = {g:g}) by two_link_constants"


def two_link_model(q1: sp.Symbol, q2: sp.Symbol, params: tuple, k: int = 1) -> tuple[sp.Matrix, sp.Expr]:
    """M(q) and V(q) of the two-link arm in the constants c1..c5 and g (``k = 2``: the printed eq. 55)."""
    sym = {p.name: p.symbol for p in params}
    g, c1, c2, c3, c4, c5 = (sym[n] for n in ("g", "c1", "c2", "c3", "c4", "c5"))
    M = sp.Matrix([[c1 + c2 + 2 * c3 * sp.cos(q2), c2 + k * c3 * sp.cos(q2)],
                   [c2 + k * c3 * sp.cos(q2), c2]])
    V = g * (c4 * sp.cos(q1) + c5 * sp.cos(q1 + q2))
    return M, V


def acrobot_from_physical(m1: float, m2: float, l1: float, lc1: float, lc2: float, I1: float, I2: float,
                          g: float = 9.81) -> MechanicalSystem:
    """The Acrobot of a two-link arm given by masses, lengths, centre-of-mass distances and
    link inertias (about the centres of mass); see :func:`two_link_constants`."""
    values, source = physical_values(m1, m2, l1, lc1, lc2, I1, I2, g)
    return acrobot().with_values(source=source, **values)


@cache
def acrobot(*, inertia: str = "standard", **values: float) -> MechanicalSystem:
    """The Acrobot model, with the paper's values unless ``values`` (g, c1..c5) override them.

    ``inertia="standard"`` (default) uses ``M12 = c2 + c3 cos q2``; ``inertia="printed"`` uses
    the paper's eq. (55) literally (``M12 = c2 + 2 c3 cos q2``), for comparison only: no
    design of §6.1 matches it.  ``acrobot(c1=1.346, c2=0.345)`` is
    ``acrobot().with_values(c1=1.346, c2=0.345)``.
    """
    if inertia not in ("standard", "printed"):
        raise ValueError(f"inertia must be 'standard' or 'printed', got {inertia!r}")
    q1, q2 = sp.symbols("q1 q2", real=True)
    params = (
        Parameter("g", 9.8, "m/s^2", "gravitational acceleration", _SRC, "positive"),
        Parameter("c1", 2.3333, "kg m^2", "inertia constant c1", _SRC, "positive"),
        Parameter("c2", 5.3333, "kg m^2", "inertia constant c2", _SRC, "positive"),
        Parameter("c3", 2.0, "kg m^2", "inertia coupling constant c3", _SRC, "positive"),
        Parameter("c4", 3.0, "kg m", "gravity constant c4 (first link)", _SRC, "positive"),
        Parameter("c5", 2.0, "kg m", "gravity constant c5 (second link)", _SRC, "positive"),
    )
    M, V = two_link_model(q1, q2, params, 1 if inertia == "standard" else 2)
    G = sp.Matrix([0, 1])
    system = MechanicalSystem(
        "acrobot" if inertia == "standard" else "acrobot-printed-inertia", (q1, q2), M, V, G, params,
        angles=(True, True),
        description="Acrobot, elbow actuated; q = 0 upright (eqs. 55-56)",
        source="Ryalat, Laila, ElMoaqet (2021) §6.1; model of Spong / Ortega et al. (2002)",
    )
    # cast: mypy reads **values as possibly binding with_values(source=...) to a float
    return system.with_values(**cast(dict[str, Any], values)) if values else system
