"""The model zoo: the paper's systems, registered by name with their design and run defaults.

Each system is one :func:`idapbc.core.registry.register_system` call; factories are named by
``"module:function"`` so that nothing heavy is imported until a system is built.
"""

from __future__ import annotations

import math

from idapbc.core.registry import Derived, SystemEntry, register_system
from idapbc.core.registry import system as _system
from idapbc.core.registry import systems as _systems

register_system(
    "acrobot", title="Acrobot with friction (§6)", model="idapbc.model.systems.acrobot:acrobot",
    design="idapbc.design.acrobot:acrobot_design", x0=(math.pi, 0.0, 0.0, 0.0), t1=20.0,
    controllers=("ida-pbc", "adaptive-friction"))
register_system(
    "disk-on-disk", title="disk-on-disk with an uncertain potential (§7)",
    model="idapbc.design.disk_on_disk:uncertain_disk_on_disk", design="idapbc.design.disk_on_disk:disk_on_disk_design",
    x0=(0.0, 0.1, 0.0, 0.0), t1=100.0, uncertain=("theta",),
    controllers=("ida-pbc", "adaptive-potential", "adaptive-potential-st"),
    controller_defaults={"adaptive-potential-st": {"psi1_gain": Derived(
        "idapbc.control.controllers.gains:damping_matched_psi1_gain", "K1 matched to the injected damping at q_e")}})

# Zoo systems beyond the paper.  Their designs are derived here, not transcribed from the
# publications: docs/systems/*.md.  The data repeat each design module's ZOO_INFO
# (literals, so that registering imports no SymPy); tests/test_zoo.py checks that they agree.
register_system(
    "inertia-wheel", title="inertia-wheel pendulum (Ortega et al. 2002), constant Md",
    model="idapbc.model.systems.inertia_wheel:inertia_wheel", design="idapbc.design.inertia_wheel:inertia_wheel_design",
    x0=(1.0, 0.0, 0.0, 0.0), t1=20.0, controllers=("ida-pbc", "adaptive-friction", "adaptive-friction-ce",
                                                     "adaptive-potential-ce", "adaptive-potential", "adaptive-potential-st"),
    uncertain=("m3",),
    controller_defaults={"adaptive-friction": {"gamma": 1e-6}, "adaptive-friction-ce": {"gamma": 1e-6}},
    doc="Ortega, Spong, Gómez-Estern, Blankenstein, IEEE TAC 47(8) 2002; constants derived in "
        "idapbc.design.inertia_wheel")
register_system(
    "cart-pole", title="cart-pole with Md(q1) and J2 (Acosta et al. 2005 route, derived)",
    model="idapbc.model.systems.cart_pole:cart_pole", design="idapbc.design.cart_pole:cart_pole_design",
    x0=(0.5, 0.0, 0.0, 0.0), t1=30.0, controllers=("ida-pbc", "adaptive-friction-ce", "adaptive-potential-ce"),
    uncertain=("g",),
    doc="Acosta, Ortega, Astolfi, Mahindrakar, IEEE TAC 50(12) 2005; design derived in idapbc.design.cart_pole")
register_system(
    "ball-and-beam", title="ball-and-beam with Md(q1) and J2 (Ortega et al. 2002 structure, derived)",
    model="idapbc.model.systems.ball_and_beam:ball_and_beam", design="idapbc.design.ball_and_beam:ball_and_beam_design",
    x0=(0.5, 0.0, 0.0, 0.0), t1=30.0, controllers=("ida-pbc", "adaptive-friction-ce", "adaptive-potential-ce"),
    uncertain=("g",),
    doc="Ortega, Spong, Gómez-Estern, Blankenstein, IEEE TAC 47(8) 2002; design derived in "
        "idapbc.design.ball_and_beam")
register_system(
    "vtol", title="planar VTOL aircraft with G(theta), constant Md (derived)",
    model="idapbc.model.systems.vtol:vtol", design="idapbc.design.vtol:vtol_design",
    x0=(1.0, -0.5, 0.3, 0.0, 0.0, 0.0), t1=30.0, controllers=("ida-pbc", "adaptive-friction-ce"),
    doc="Acosta, Ortega, Astolfi, Mahindrakar, IEEE TAC 50(12) 2005, §VI (model); design derived in "
        "idapbc.design.vtol")
register_system(
    "pendubot", title="Pendubot with Md(q2) and J2 (Acosta et al. 2005 route, derived)",
    model="idapbc.model.systems.pendubot:pendubot", design="idapbc.design.pendubot:pendubot_design",
    x0=(0.1, 0.0, 0.0, 0.0), t1=20.0, controllers=("ida-pbc",),
    doc="Acosta, Ortega, Astolfi, Mahindrakar, IEEE TAC 50(12) 2005 route; design derived in "
        "idapbc.design.pendubot")

#: Kept for code written against the former zoo.
ZooEntry = SystemEntry


def get(name: str) -> SystemEntry:
    """Registered system by name (``acrobot``, ``disk-on-disk``, ``inertia-wheel``, ..., or an extension's)."""
    return _system(name)


def names() -> list[str]:
    return list(_systems())


def defaults(name: str, controller: str) -> dict:
    """Default controller options of a system (derived defaults evaluated on its design)."""
    entry = get(name)
    out = entry.defaults_for(controller)
    if any(isinstance(v, Derived) for v in out.values()):
        design = entry.design()
        out = {k: v(design) if isinstance(v, Derived) else v for k, v in out.items()}
    return out
