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
import sys
import types
from typing import Any

from ._jax import configure, require_x64
from .errors import (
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


def _installed_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("idapbc")
    except PackageNotFoundError:  # a source tree on sys.path without an install
        return "0+unknown"


__version__ = _installed_version()
del _installed_version

#: Public names imported on first access: name -> module.
_LAZY = {
    "MechanicalSystem": ".systems.mechanical", "Parameter": ".systems.parameters", "Plant": ".systems.plant",
    "IDAPBCDesign": ".design.ida_pbc", "ClosedLoopPCH": ".controllers.base", "Controller": ".controllers.base",
    "IDAPBC": ".controllers.classical", "Solution": ".simulate", "Status": ".simulate",
    "simulate_batch": ".batch", "BatchSolution": ".batch", "Scenario": ".scenario",
    "register_controller": ".registry", "register_system": ".registry",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'idapbc' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


class _Package(types.ModuleType):
    """``idapbc.simulate`` is the function (as it always was), although a submodule of the same
    name exists: importing that submodule must not rebind the package attribute."""

    @property
    def simulate(self):
        from .simulate import simulate

        return simulate

    @simulate.setter
    def simulate(self, value):  # the import system sets the submodule here; it stays in sys.modules
        pass


sys.modules[__name__].__class__ = _Package


__all__ = [
    "configure", "require_x64", "MechanicalSystem", "Parameter", "Plant", "IDAPBCDesign", "Controller",
    "ClosedLoopPCH", "IDAPBC", "simulate", "Solution", "Status", "simulate_batch", "BatchSolution", "Scenario",
    "register_controller", "register_system", "IDAPBCError", "ModelError", "DimensionError",
    "ExpressionTypeError", "ParameterError", "DesignError", "MatchingError", "ParametrisationError",
    "CertificationError", "GainError", "SimulationInputError", "ModelFileError", "SweepError",
]
