"""Named model parameters with units, nominal values and literature sources."""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
import sympy as sp

from idapbc.errors import ParameterError

#: Allowed sign constraints of a parameter.
KINDS = ("positive", "nonnegative", "real")


@dataclass(frozen=True)
class Parameter:
    """A named, documented constant of a model or design.

    Attributes
    ----------
    name: identifier used on the command line and in files (``c1``, ``m2``, ``kv``).
    value: nominal value, in ``unit``.
    unit: SI unit string (``kg m^2``), ``"1"`` for dimensionless.
    description: what the parameter is.
    source: where the nominal value comes from (paper section, reference).
    kind: sign constraint, one of ``positive``, ``nonnegative`` or ``real``; physical
        quantities such as masses and radii are ``positive``.
    """

    name: str
    value: float
    unit: str = "1"
    description: str = ""
    source: str = ""
    kind: str = "real"

    def __post_init__(self):
        if not isinstance(self.name, str):
            raise ParameterError(f"parameter name must be a string, got {type(self.name).__name__} {self.name!r}; "
                                 "write Parameter(name, value, ...)")
        if not self.name.isidentifier():
            raise ParameterError(f"parameter name {self.name!r} is not a valid identifier")
        if self.kind not in KINDS:
            raise ParameterError(f"parameter {self.name}: kind must be one of {KINDS}, got {self.kind!r}")
        object.__setattr__(self, "value", check_value(self.name, self.value, self.kind))

    @property
    def symbol(self) -> sp.Symbol:
        """The SymPy symbol; positive parameters get ``positive=True`` assumptions."""
        if self.kind == "positive":
            return sp.Symbol(self.name, positive=True)
        if self.kind == "nonnegative":
            return sp.Symbol(self.name, nonnegative=True)
        return sp.Symbol(self.name, real=True)

    def with_value(self, value: float) -> Parameter:
        return Parameter(self.name, value, self.unit, self.description, self.source, self.kind)


#: Names the library uses for its own symbols and plant values; a model or design parameter may
#: not take them (a parameter ``friction`` or ``u1`` would silently change the closed loop).
RESERVED_NAMES = ("t", "u<k>", "z<k>", "friction", "friction_*", "*_hat", "_*")
_RESERVED = re.compile(r"^(t|u\d+|z\d+|friction|friction_.*|.*_hat|_.*)$")


def check_reserved(name: str, owner: str) -> None:
    """Raise :class:`ParameterError` if ``name`` is one of :data:`RESERVED_NAMES`."""
    if _RESERVED.match(name):
        raise ParameterError(
            f"{owner}: the name {name!r} is reserved (reserved: {', '.join(RESERVED_NAMES)}, "
            "momenta p<k>/p_<q>); rename it")


def check_value(name: str, value, kind: str = "real") -> float:
    """Validate one parameter value: finite, and of the right sign for its kind."""
    if isinstance(value, (str, bytes, bool, np.bool_)):
        raise ParameterError(f"parameter {name}: value {value!r} is not a number; give an int or float")
    try:
        value = float(value)
    except OverflowError:
        raise ParameterError(f"parameter {name}: value is too large for a float (at most about 1.8e308)") from None
    except (TypeError, ValueError):
        raise ParameterError(f"parameter {name}: value {value!r} is not a number") from None
    if not math.isfinite(value):
        raise ParameterError(f"parameter {name}: value {value} is not finite; give a finite number")
    if kind == "positive" and not value > 0:
        raise ParameterError(f"parameter {name}: must be > 0 (it is a physical magnitude), got {value}")
    if kind == "nonnegative" and value < 0:
        raise ParameterError(f"parameter {name}: must be >= 0, got {value}")
    return value


def resolve_values(params: Iterable[Parameter], overrides: Mapping[str, float] | None,
                   *, owner: str) -> dict[str, float]:
    """Nominal values updated by ``overrides``; unknown names are an error."""
    params = list(params)
    known = {p.name: p for p in params}
    values = {p.name: p.value for p in params}
    if overrides is not None and not isinstance(overrides, Mapping):
        raise ParameterError(f"{owner}: parameter values must be a mapping name -> value, got "
                             f"{type(overrides).__name__} {overrides!r}")
    for key, val in (overrides or {}).items():
        if key not in known:
            raise ParameterError(
                f"{owner} has no parameter {key!r}; known parameters: {', '.join(sorted(known)) or 'none'}")
        values[key] = check_value(key, val, known[key].kind)
    return values
