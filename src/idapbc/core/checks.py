"""Option checks shared by :mod:`idapbc.runs.scenario` and :mod:`idapbc.sim.solution`.

Light on purpose (no NumPy arrays, JAX or SymPy): the C engine's warm path validates its
options through :mod:`idapbc.sim.solution` without importing either.  Errors are one-line
:class:`idapbc.errors.SimulationInputError` naming the option.
"""

from __future__ import annotations

import math
import numbers

from idapbc.errors import SimulationInputError


def finite_positive(name: str, value, *, sep: str = ": ") -> float:
    """``value`` as a float when it is a finite real number > 0 (not a bool), else the one-line
    error ``NAME: must be a finite number > 0, got VALUE`` (``sep`` joins name and text)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) or not float(value) > 0:
        raise SimulationInputError(f"{name}{sep}must be a finite number > 0, got {value!r}")
    return float(value)


def integer_at_least(name: str, value, low: int, *, sep: str = ": ", high: int | None = None) -> int:
    """``value`` as an int when it is an integer (Python or NumPy, not a bool) >= ``low`` (and
    <= ``high``), else ``NAME: must be an integer >= LOW, got VALUE``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or int(value) < low:
        raise SimulationInputError(f"{name}{sep}must be an integer >= {low}, got {value!r}")
    if high is not None and int(value) > high:
        raise SimulationInputError(f"{name}{sep}must be at most {high}, got {value!r}")
    return int(value)
