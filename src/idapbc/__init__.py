"""idapbc: verified IDA-PBC and adaptive IDA-PBC for underactuated mechanical systems.

Implements Ryalat, Laila & ElMoaqet, "Adaptive IDA-PBC for underactuated mechanical
systems", IJCAS 2021: PCH models (eqs. 1-2), classical IDA-PBC (eqs. 3-10), adaptive
friction estimation (Prop. 1) and adaptive potential-energy estimation (Props. 2, 3).

Importing the package changes no global state; call :func:`configure` (64-bit floats, CPU
devices) before the first computation.  The numerical classes and functions are imported on
first use, so ``import idapbc`` is cheap.
"""

from __future__ import annotations

import importlib
from typing import Any

from idapbc.core._jax import configure, require_x64
from idapbc.core._version import __version__
from idapbc.errors import (
    CertificationError,
    DesignError,
    DimensionError,
    ExpressionTypeError,
    GainError,
    IDAPBCError,
    MatchingError,
    ModelError,
    ModelFileError,
    ParameterError,
    ParametrisationError,
    SimulationInputError,
    SweepError,
)

#: Public names imported on first access: name -> module.
_LAZY = {
    "MechanicalSystem": "idapbc.model.systems.mechanical", "Parameter": "idapbc.model.systems.parameters",
    "Plant": "idapbc.model.systems.plant", "IDAPBCDesign": "idapbc.design.ida_pbc",
    "ClosedLoopPCH": "idapbc.control.controllers.base", "Controller": "idapbc.control.controllers.base",
    "IDAPBC": "idapbc.control.controllers.classical",
    "AdaptiveFriction": "idapbc.control.controllers.adaptive_friction",
    "AdaptiveFrictionCE": "idapbc.control.controllers.adaptive_friction_ce",
    "AdaptivePotential": "idapbc.control.controllers.adaptive_potential",
    "AdaptivePotentialCE": "idapbc.control.controllers.adaptive_potential_ce",
    "AdaptivePotentialST": "idapbc.control.controllers.adaptive_potential_st",
    "simulate": "idapbc.sim.runner", "Solution": "idapbc.sim.solution", "Status": "idapbc.sim.results",
    "SolverOptions": "idapbc.sim.solution", "simulate_batch": "idapbc.sim.batch",
    "BatchSolution": "idapbc.sim.solution", "Scenario": "idapbc.runs.scenario", "run_sweep": "idapbc.runs.sweep", "SweepSpec": "idapbc.runs.sweep_spec",
    "register_controller": "idapbc.core.registry", "register_system": "idapbc.core.registry",
    "register_estimator": "idapbc.core.registry", "register_engine": "idapbc.core.registry",
    "Engine": "idapbc.sim.engines", "Trajectory": "idapbc.sim.engines",
    "acrobot_design": "idapbc.design.acrobot", "disk_on_disk_design": "idapbc.design.disk_on_disk",
    "synthesise": "idapbc.design.synthesis",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'idapbc' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)


__all__ = [
    "__version__", "configure", "require_x64", *_LAZY,
    "IDAPBCError", "ModelError", "DimensionError", "ExpressionTypeError", "ParameterError", "DesignError",
    "MatchingError", "ParametrisationError", "CertificationError", "GainError", "SimulationInputError",
    "ModelFileError", "SweepError",
]
