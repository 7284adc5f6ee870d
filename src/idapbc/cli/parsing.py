"""Command-line text to values: the checked number, list, ``NAME=VALUE`` and gain parsers.

Every option value the commands read goes through these: :func:`number` and :func:`floats`
refuse non-finite numbers and empty fields, :func:`finite_float` is the argparse ``type`` of
the number options, :func:`assignments` reads repeatable ``NAME=VALUE`` items, :func:`matrix`
a number, vector or row-major square matrix, and :func:`parse_gain` a controller or estimator
gain by its declared type.  Errors are one-line :class:`idapbc.errors.SimulationInputError`
messages naming the field.  Nothing here imports JAX, SymPy or matplotlib.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence

from idapbc.errors import SimulationInputError

# --------------------------------------------------------------------------- parsing helpers

def number(text: str, what: str) -> float:
    """One finite number (``nan``, ``inf`` and digits beyond a float are refused)."""
    try:
        value = float(text)
    except (ValueError, OverflowError):
        raise SimulationInputError(f"{what}: {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise SimulationInputError(f"{what}: must be a finite number, got {text.strip()!r}")
    return value


def floats(text: str, what: str) -> list[float]:
    """Comma-separated finite numbers; an empty field (``3,,0``) is an error, not skipped.

    An empty or blank text is the empty list (a controller without states)."""
    if text.strip() == "":
        return []
    fields = text.split(",")
    for k, v in enumerate(fields):
        if v.strip() == "":
            raise SimulationInputError(f"{what}: field {k + 1} of {len(fields)} is empty in {text!r}; "
                                       "give comma-separated numbers such as 3.14,0,0,0")
    return [number(v, what) for v in fields]


def finite_float(text: str) -> float:
    """argparse ``type`` of the number options: refuses ``nan``, ``inf`` and non-numbers."""
    try:
        return number(text, "value")
    except SimulationInputError:
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}") from None


def assignments(items: Sequence[str] | None, what: str) -> dict[str, float]:
    """``NAME=VALUE`` items as a dict (finite values, non-empty names)."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise SimulationInputError(f"{what}: expected NAME=VALUE, got {item!r}")
        key, val = (s.strip() for s in item.split("=", 1))
        if not key:
            raise SimulationInputError(f"{what}: missing name in {item!r}; expected NAME=VALUE")
        out[key] = number(val, f"{what}: {key}")
    return out


def matrix(text: str, what: str):
    """A number, or a square matrix given row-major, or a vector."""
    vals = floats(text, what)
    if len(vals) == 1:
        return vals[0]
    root = int(round(math.sqrt(len(vals))))
    if root * root == len(vals):
        return [vals[i * root:(i + 1) * root] for i in range(root)]
    return vals


def parse_gain(gain, raw):
    """A gain's command-line text (a list for repeatable NAME=VALUE gains) as its value."""
    what = "gains." + gain.name
    if gain.type == "mapping":
        return assignments(raw, what)
    if gain.type == "matrix":
        return matrix(raw, what)
    if gain.type == "names":
        return [s.strip() for s in raw.split(",") if s.strip()]
    if gain.type == "bool":
        return gain.coerce(raw)
    vals = floats(raw, what)
    if gain.type in ("float", "int"):
        if len(vals) != 1:
            raise SimulationInputError(f"{what}: expected one number, got {raw!r}")
        return gain.coerce(vals[0]) if gain.type == "int" else vals[0]
    return vals
