"""Small SymPy helpers: conversion of user input to expressions and matrices, gradients, sizes and printing.

:func:`as_expr` / :func:`as_matrix` turn numbers and SymPy objects into expressions without
ever parsing text; :func:`gradient`, :func:`jacobian` and :func:`hessian` are the calculus of the
designs.  The exact zero test lives in :mod:`idapbc.core.zerotest`, bounded numeric evaluation in
:mod:`idapbc.core.bounded_eval` and compilation to NumPy/JAX in :mod:`idapbc.core.lambdify`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import sympy as sp
from sympy import ImmutableMatrix as Matrix

from idapbc.errors import DimensionError, ExpressionTypeError

# --------------------------------------------------------------------------- conversion

_STRING_HINT = ("pass SymPy expressions (strings are never evaluated); for text input use a model "
                "file (idapbc.model.modelfile)")


def _leaf(obj: Any, what: str) -> sp.Expr:
    """One scalar entry as a SymPy expression, without ever parsing text.

    Accepted: SymPy expressions, Python/NumPy integers and real floats, fractions, and objects
    that convert themselves (``_sympy_``).  ``sympify(strict=True)`` is used so that no string
    reaches SymPy's parser (which evaluates Python code).
    """
    if isinstance(obj, (str, bytes, bytearray)):
        text = obj if isinstance(obj, str) else repr(obj)
        short = text if len(text) <= 60 else text[:57] + "..."
        raise ExpressionTypeError(f"{what}: got the string {short!r}; {_STRING_HINT}")
    if isinstance(obj, (bool, np.bool_)):
        raise ExpressionTypeError(f"{what}: got the boolean {obj!r}; pass a number or a SymPy expression")
    if isinstance(obj, (complex, np.complexfloating)):
        raise ExpressionTypeError(f"{what}: got the complex number {obj!r}; entries must be real")
    if isinstance(obj, sp.MatrixBase):
        raise ExpressionTypeError(f"{what}: a matrix where a scalar entry is expected")
    if isinstance(obj, (float, np.floating)) and not np.isfinite(obj):
        raise ExpressionTypeError(f"{what}: got the non-finite number {obj!r}; entries must be finite")
    if not isinstance(obj, sp.Basic):
        try:
            obj = sp.sympify(obj, strict=True)
        except (sp.SympifyError, TypeError, ValueError):
            raise ExpressionTypeError(
                f"{what}: expected a SymPy expression or a number, got {type(obj).__name__}") from None
    if not isinstance(obj, sp.Expr):
        raise ExpressionTypeError(f"{what}: expected a SymPy expression, got {type(obj).__name__} {obj}")
    if obj.has(sp.nan, sp.zoo, sp.oo, -sp.oo):
        raise ExpressionTypeError(f"{what}: contains nan or infinity ({obj}); entries must be finite")
    return obj


def check_float_range(obj: Any, what: str) -> None:
    """Refuse a number in ``obj`` (expression or matrix) whose float conversion overflows.

    SymPy holds ``10**400`` exactly, but every numeric path (NumPy, JAX, the solvers) turns it
    into ``inf``; refused here, with the field named, instead of failing far from the input."""
    for atom in sp.sympify(obj).atoms(sp.Number):
        try:
            ok = np.isfinite(float(atom))
        except (OverflowError, TypeError, ValueError):
            ok = False
        if not ok:
            digits = len(str(abs(sp.Integer(atom.p)))) if atom.is_Rational else 0
            shown = f"a {digits}-digit number" if digits > 30 else str(atom)
            raise ExpressionTypeError(f"{what}: contains {shown}, which is not finite as a float (at most "
                                      "about 1.8e308); rescale the model or give a smaller number")


def as_expr(obj: Any, what: str) -> sp.Expr:
    """Convert ``obj`` to a SymPy expression; strings are refused (they would be code)."""
    return _leaf(obj, what)


def _nested(obj: Any, what: str, depth: int = 0) -> Any:
    """Nested lists/tuples/arrays with every leaf converted by :func:`_leaf`."""
    if depth > 2:
        raise ExpressionTypeError(f"{what}: nested more than two levels deep; give a matrix as a list of rows")
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "US":
            raise ExpressionTypeError(f"{what}: got an array of strings; {_STRING_HINT}")
        obj = obj.tolist()
    if isinstance(obj, (list, tuple)):
        return [_nested(o, what, depth + 1) for o in obj]
    return _leaf(obj, what)


def as_matrix(obj: Any, what: str, shape: tuple[int | None, int | None] | None = None) -> Matrix:
    """Convert ``obj`` (Matrix, nested list, number) to an immutable matrix of ``shape``.

    ``None`` in ``shape`` accepts any size along that axis.  Column vectors may be given
    as flat lists.  Every entry must be a SymPy expression or a number: strings, anywhere
    in the nesting, are refused and never parsed.
    """
    if isinstance(obj, sp.MatrixBase):
        mat = Matrix(obj)
        for entry in mat:
            _leaf(entry, what)
    elif isinstance(obj, (list, tuple, np.ndarray)):
        arr = _nested(obj, what)
        if len(arr) > 0 and not isinstance(arr[0], list):
            if any(isinstance(a, list) for a in arr):
                raise DimensionError(f"{what}: mixes scalars and rows; give a list of rows of equal length")
            arr = [[a] for a in arr]
        elif any(not isinstance(a, list) for a in arr):
            raise DimensionError(f"{what}: mixes scalars and rows; give a list of rows of equal length")
        if arr and len({len(r) for r in arr}) != 1:
            raise DimensionError(f"{what}: rows of unequal length {[len(r) for r in arr]}")
        mat = Matrix(arr) if arr else Matrix.zeros(0, 0)
    else:
        mat = Matrix([[_leaf(obj, what)]])
    if shape is not None:
        rows, cols = shape
        if (rows is not None and mat.rows != rows) or (cols is not None and mat.cols != cols):
            want = f"{rows if rows is not None else 'any'}x{cols if cols is not None else 'any'}"
            raise DimensionError(f"{what} must be {want}, got {mat.rows}x{mat.cols}")
    return mat


def gradient(expr: sp.Expr, syms: Sequence[sp.Symbol]) -> Matrix:
    """Column vector of partial derivatives of ``expr`` with respect to ``syms``."""
    expr = as_expr(expr, "gradient")
    return Matrix([sp.diff(expr, s) for s in syms])


def jacobian(vec: sp.MatrixBase, syms: Sequence[sp.Symbol]) -> Matrix:
    """Jacobian ``d vec / d syms`` (rows: entries of ``vec``)."""
    return Matrix(as_matrix(vec, "jacobian").jacobian(list(syms)))


def hessian(expr: sp.Expr, syms: Sequence[sp.Symbol]) -> Matrix:
    return Matrix(sp.hessian(as_expr(expr, "hessian"), list(syms)))


def expanded_ops(expr: sp.Expr) -> int:
    """``sympy.count_ops`` plus, for every integer power, its exponent: ``cos(q1 - 0.7)**1000``
    counts 1 operation for count_ops but is 1000 products for trigsimp/factor/expand, which is
    what a size budget on those must see."""
    extra = 0
    for pw in expr.atoms(sp.Pow):
        if pw.exp.is_Integer:
            extra += min(abs(int(pw.exp)), 10**9)
    return int(sp.count_ops(expr)) + extra


def printable(expr: Any, printer: Callable[[Any], str] = str, *, max_ops: int | None = None) -> str:
    """``printer(expr)``, or a one-line placeholder when ``expr`` has more than ``max_ops``
    operations (default :data:`idapbc.core.defaults.PRINT_MAX_OPS`): the law of a dense 4x4 inertia
    has 120 000 operations, and printing it as text and LaTeX took 26 s for 1.9 MB nobody reads."""
    from idapbc.core import defaults

    max_ops = defaults.PRINT_MAX_OPS if max_ops is None else max_ops
    ops = sum(sp.count_ops(e) for e in expr) if isinstance(expr, sp.MatrixBase) else sp.count_ops(expr)
    if ops > max_ops:
        return f"<{ops} operations, not printed (more than PRINT_MAX_OPS = {max_ops})>"
    return printer(expr)


def latex(expr: Any) -> str:
    return sp.latex(expr)
