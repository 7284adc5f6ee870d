"""Typed reading of parsed model-file TOML, each error attributed to its key.

:class:`_FieldReader` is the generic half of the model-file loader: it reads tables, strings,
numbers (finite, bounded digits), expressions (through :mod:`idapbc.model.expressions`, which
parses text as data), matrices and constants, and raises a one-line
:class:`~idapbc.errors.ModelFileError` naming the file and the key; :class:`idapbc.model.modelfile._Loader`
builds the system, parameters and simulation sections on it.
"""

from __future__ import annotations

import difflib
import json
import math
from collections.abc import Mapping
from fractions import Fraction
from typing import Any, Literal, overload

import sympy as sp

from idapbc.errors import ModelFileError
from idapbc.model.expressions import _BARE_KEY_RE, MAX_DIGITS, _describe, _digits, _ExprError, _parse


class _FieldReader:
    """Reads the typed fields of parsed TOML (tables, strings, numbers, expressions, matrices,
    constants), attributing every error to its key: the base of :class:`~idapbc.model.modelfile._Loader`."""

    def __init__(self, source: str, data: dict):
        self.source = source
        self.data = data

    # -- errors
    def error(self, path: tuple, message: str, *, detail: str = "") -> ModelFileError:
        """``source: [table].key, detail: message``: a table path in brackets, as in the file."""
        value: Any = self.data
        keys = [k if _BARE_KEY_RE.match(k) else json.dumps(k) for k in path]
        for k in path:
            value = value.get(k) if isinstance(value, dict) else None
        if not keys:
            label = "top level"
        elif isinstance(value, dict) or len(keys) == 1 and value is None:
            label = f"[{'.'.join(keys)}]"
        else:
            label = f"[{'.'.join(keys[:-1])}].{keys[-1]}" if len(keys) > 1 else keys[0]
        return ModelFileError(f"{self.source}: {label}{detail}: {message}")

    def check_keys(self, table: dict, path: tuple, allowed: tuple, required: tuple = ()):
        for key in table:
            if key not in allowed:
                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f"did you mean {close[0]!r}? " if close else ""
                where = f"[{'.'.join(path)}]" if path else "the top level"
                raise self.error(path + (key,), f"unknown key {key!r} in {where}; {hint}allowed keys: "
                                 f"{', '.join(allowed)}")
        for key in required:
            if key not in table:
                raise self.error(path, f"missing required key {key!r}")

    @overload
    def table(self, parent: dict, path: tuple, key: str, *, required: Literal[True]) -> dict: ...
    @overload
    def table(self, parent: dict, path: tuple, key: str, *, required: bool = False) -> dict | None: ...

    def table(self, parent: dict, path: tuple, key: str, *, required: bool = False) -> dict | None:
        if key not in parent:
            if required:
                raise self.error(path, f"missing required table [{'.'.join(path + (key,))}]")
            return None
        value = parent[key]
        if not isinstance(value, dict):
            raise self.error(path + (key,), f"must be a table, got {_toml_type(value)}")
        return value

    @overload
    def string(self, table: dict, path: tuple, key: str, default: str) -> str: ...
    @overload
    def string(self, table: dict, path: tuple, key: str, default: None = None) -> str | None: ...

    def string(self, table: dict, path: tuple, key: str, default: str | None = None) -> str | None:
        if key not in table:
            return default
        value = table[key]
        if not isinstance(value, str):
            raise self.error(path + (key,), f"must be a string, got {_toml_type(value)}")
        return value

    def number(self, value, path: tuple, what: str = "a number", detail: str = "") -> int | float:
        """A TOML number: not a boolean, finite, and with at most MAX_DIGITS digits."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(path, f"must be {what}, got {_toml_type(value)}", detail=detail)
        if isinstance(value, int) and abs(value) >= 10 ** MAX_DIGITS:
            raise self.error(path, f"the integer has {_digits(value)} digits; at most {MAX_DIGITS} are allowed",
                             detail=detail)
        if isinstance(value, float) and not math.isfinite(value):
            raise self.error(path, f"the number {value} is not finite; give a finite number", detail=detail)
        return value

    # -- expressions
    def expr(self, value, path: tuple, names: Mapping[str, sp.Expr], *, unavailable=None, sizes=None,
             detail: str = "", measure: bool = False):
        """The expression ``value``; with ``measure``, also its (size, terms) estimate."""
        if isinstance(value, str):
            try:
                expr, size, terms = _parse(value, names, unavailable, sizes)
            except _ExprError as exc:
                raise self.error(path, _describe(exc, value), detail=detail) from None
            return (expr, (size, terms)) if measure else expr
        value = self.number(value, path, "an expression (string or number)", detail)
        if isinstance(value, int):
            expr = sp.Integer(value)
        else:
            frac = Fraction(repr(value))  # the decimal as written, exactly
            expr = sp.Rational(frac.numerator, frac.denominator)
        return (expr, (_digits(expr.p) + _digits(expr.q), 1)) if measure else expr

    def matrix(self, value, path: tuple, shape: tuple, names, *, unavailable=None, sizes=None,
               column_ok: bool = False, scalar_ok: bool = False) -> sp.ImmutableMatrix:
        rows, cols = shape
        want = f"{rows}x{cols}"
        if not isinstance(value, list):
            if scalar_ok and rows == cols == 1:
                value = [[value]]
            else:
                raise self.error(path, f"must be a {want} matrix written as an array of rows, e.g. "
                                 f"{_example(rows, cols)}; got {_toml_type(value)}")
        if column_ok and value and all(not isinstance(v, list) for v in value):
            value = [[v] for v in value]  # a flat list is a column vector
        if len(value) != rows or not all(isinstance(r, list) for r in value):
            got = f"{len(value)} rows" if all(isinstance(r, list) for r in value) else "a flat list"
            raise self.error(path, f"must be a {want} matrix written as an array of {rows} rows, e.g. "
                             f"{_example(rows, cols)}; got {got}")
        for r, row in enumerate(value):
            if len(row) != cols:
                raise self.error(path, f"must be {want}; row {r + 1} has {len(row)} entries, expected {cols}")
        return sp.ImmutableMatrix([[self.expr(entry, path, names, unavailable=unavailable, sizes=sizes,
                                              detail=f", row {r + 1} column {c + 1}")
                                    for c, entry in enumerate(row)] for r, row in enumerate(value)])

    def constant(self, value, path: tuple, names, subs: dict, *, unavailable=None, detail: str = "",
                 expr=None) -> float:
        """The float value of a constant expression at the nominal values ``subs``."""
        if expr is None:
            expr = self.expr(value, path, names, unavailable=unavailable, detail=detail)
        from idapbc.core.bounded_eval import numeric_value
        from idapbc.errors import NumericBudget

        number = None
        why = ""
        try:
            # Bounded: sp.N of sin(exp(exp(exp(exp(exp(1)))))) never returns (docs/input-safety.md).
            z = numeric_value(expr.xreplace(subs), "constant")
            if abs(z.imag) <= 1e-12 * max(1.0, abs(z.real)):
                number = z.real
            else:
                why = f" (it is complex: {z.real:.6g} {z.imag:+.6g}i)"
        except NumericBudget as exc:
            why = f" ({exc})"
        except (TypeError, ValueError, ArithmeticError):
            pass
        try:
            text = str(expr)
        except ValueError:  # an integer of more than 4300 digits cannot even be printed
            text = "an expression with a huge integer"
        shown = text if len(text) <= 60 else "the expression"
        if number is None or not math.isfinite(number):
            raise self.error(path, f"{shown} does not evaluate to a finite real number (a float of at most "
                             f"about 1e308){why}; give a plain number or a less deeply nested expression",
                             detail=detail)
        return number


def _example(rows: int, cols: int) -> str:
    row = "[" + ", ".join(["0"] * cols) + "]"
    return "[" + ", ".join([row] * rows) + "]"


def _toml_type(value) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return f"the number {value}"
    if isinstance(value, str):
        return f"the string {value!r}" if len(value) < 40 else "a string"
    if isinstance(value, list):
        return "an array"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__
