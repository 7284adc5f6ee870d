"""The model zoo: the paper's systems, registered by name with their design and run defaults.

Each system is one :func:`idapbc.registry.register_system` call; factories are named by
``"module:function"`` so that nothing heavy is imported until a system is built.
"""

from __future__ import annotations

import math

from .registry import Derived, SystemEntry, register_system, system as _system, systems as _systems

register_system(
    "acrobot", title="Acrobot with friction (§6)", model="idapbc.systems.acrobot:acrobot",
    design="idapbc.design.acrobot:acrobot_design", x0=(math.pi, 0.0, 0.0, 0.0), t1=20.0,
    controllers=("ida-pbc", "adaptive-friction"))
register_system(
    "disk-on-disk", title="disk-on-disk with an uncertain potential (§7)",
    model="idapbc.design.disk_on_disk:uncertain_disk_on_disk", design="idapbc.design.disk_on_disk:disk_on_disk_design",
    x0=(0.0, 0.1, 0.0, 0.0), t1=100.0, uncertain=("theta",),
    controllers=("ida-pbc", "adaptive-potential", "adaptive-potential-st"),
    controller_defaults={"adaptive-potential-st": {"psi1_gain": Derived(
        "idapbc.controllers.gains:damping_matched_psi1_gain", "K1 matched to the injected damping at q_e")}})

#: Kept for code written against the former zoo.
ZooEntry = SystemEntry


def get(name: str) -> SystemEntry:
    """Registered system by name (``acrobot``, ``disk-on-disk``, or an extension's)."""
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
