"""Bounded numeric evaluation of constant SymPy expressions (:func:`numeric_value`).

``sympy.N`` can run for ever on an ``exp`` tower; :func:`numeric_value` first evaluates every
distinct sub-expression at double precision (:func:`_bounded_magnitudes`), refusing with
:class:`~idapbc.errors.NumericBudget` any that is not finite or beyond 2**4096 or past its
budgets, and only then refines the value with ``evalf``, whose working precision then stays bounded.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import sympy as sp

from idapbc.core.symbolic import as_expr
from idapbc.errors import ExpressionTypeError, NumericBudget

# --------------------------------------------------------------------------- bounded numeric evaluation

_NODE_FUNCS: dict = {}
#: Largest magnitude (log2) an intermediate value may have: beyond 2**4096 (about 1e1233) evalf's
#: working precision, which grows with the size of arguments of sin, cos, exp..., is no longer
#: bounded.  Far beyond any float, so cosh(1000) inside a log is still fine.
_MAX_MAG_BITS = 4096


def _node_value(node: sp.Basic, args: list):
    """One node of the tree at 53-bit mpmath precision, from the values of its arguments."""
    import mpmath

    if node.is_Add:
        return mpmath.fsum(args)
    if node.is_Mul:
        return mpmath.fprod(args)
    if node.is_Pow:
        base, exp = args
        if exp == 0:
            return mpmath.mpf(1)
        return mpmath.power(base, exp)
    key = (node.func, len(args))
    fn = _NODE_FUNCS.get(key)
    if fn is None:
        dummies = [sp.Dummy() for _ in args]
        fn = sp.lambdify(dummies, node.func(*dummies), modules="mpmath")
        _NODE_FUNCS[key] = fn
    return fn(*args)


def _bounded_magnitudes(expr: sp.Expr, deadline: float, max_nodes: int):
    """Evaluate every distinct sub-expression of ``expr`` at 53-bit precision, bottom up.

    Raises :class:`NumericBudget` when one of them is not finite or larger than 2**4096 (an
    ``exp`` tower), when there are more than ``max_nodes`` of them, or past ``deadline``.  With
    every intermediate bounded, each node costs little, so this cannot hang; it is the guard that
    makes ``evalf`` safe.  Nodes that are not expressions (the conditions of a Piecewise) are
    left to evalf, once their expression arguments have passed."""
    import mpmath

    memo: dict = {}
    stack = [(expr, False)]
    with mpmath.workprec(53):
        while stack:
            node, ready = stack.pop()
            if node in memo:
                continue
            if not isinstance(node, sp.Expr):
                value = None
                if not ready and node.args:
                    stack.append((node, True))
                    stack.extend((a, False) for a in node.args if a not in memo)
                    continue
            elif not node.args or node.is_Number or node.is_NumberSymbol:
                try:
                    value = node._to_mpmath(53)
                except (TypeError, ValueError, AttributeError, NotImplementedError):
                    raise NumericBudget(f"{str(node)[:40]} is not a number") from None
            elif not ready:
                stack.append((node, True))
                stack.extend((a, False) for a in node.args if a not in memo)
                continue
            else:
                args = [memo[a] for a in node.args]
                try:
                    value = _node_value(node, args) if all(a is not None for a in args) else node._to_mpmath(53)
                except (TypeError, ValueError, ZeroDivisionError, AttributeError, NameError, NotImplementedError):
                    try:  # a function mpmath lacks: evalf, now that its arguments are bounded
                        value = node._to_mpmath(53)
                    except (TypeError, ValueError, ZeroDivisionError, AttributeError, NotImplementedError):
                        raise NumericBudget(f"{type(node).__name__} cannot be evaluated numerically") from None
            if value is not None:
                if not isinstance(value, (mpmath.mpf, mpmath.mpc)):
                    try:
                        value = mpmath.mpmathify(value)
                    except (TypeError, ValueError):
                        raise NumericBudget(f"{type(node).__name__} is not a number") from None
                if not mpmath.isfinite(value) or (value != 0 and mpmath.mag(value) > _MAX_MAG_BITS):
                    text = str(node)
                    shown = text if len(text) <= 50 else f"{type(node).__name__}(...)"
                    raise NumericBudget(f"an intermediate value is not finite or beyond 2**{_MAX_MAG_BITS}: {shown}")
            memo[node] = value
            if len(memo) > max_nodes:
                raise NumericBudget(f"more than {max_nodes} distinct sub-expressions (SYMBOLIC_MAX_OPS)")
            if time.monotonic() > deadline:
                raise NumericBudget("numeric evaluation ran past SYMBOLIC_TIMEOUT_S")
    return memo[expr]


def numeric_value(expr: Any, what: str = "expression", *, timeout_s: float | None = None,
                  max_ops: int | None = None) -> complex:
    """The complex value of a constant SymPy expression, without ever hanging.

    ``sympy.N`` of ``sin(exp(exp(exp(exp(exp(1))))))`` runs for ever (it raises its working
    precision to reduce the argument modulo 2 pi).  So every distinct sub-expression is first
    evaluated in double precision (:func:`_bounded_magnitudes`, O(1) per node); only when all of
    them are finite doubles is the value refined with ``evalf`` (15 digits), whose working
    precision then stays bounded.  Budgets: ``timeout_s`` and ``max_ops`` (distinct
    sub-expressions), defaults :data:`idapbc.core.defaults.SYMBOLIC_TIMEOUT_S` and
    :data:`~idapbc.core.defaults.SYMBOLIC_MAX_OPS`.  Raises :class:`NumericBudget` (one-line reason)
    when the value or an intermediate is not a finite double or a budget is exceeded.
    """
    from idapbc.core import defaults

    timeout_s = defaults.SYMBOLIC_TIMEOUT_S if timeout_s is None else timeout_s
    max_ops = defaults.SYMBOLIC_MAX_OPS if max_ops is None else max_ops
    try:
        expr = as_expr(expr, what)
    except ExpressionTypeError as exc:  # nan, zoo, oo
        raise NumericBudget(str(exc)) from None
    if expr.free_symbols:
        raise NumericBudget(f"it still depends on {', '.join(sorted(map(str, expr.free_symbols))[:5])}")
    rough = _bounded_magnitudes(expr, time.monotonic() + timeout_s, max_ops)
    try:
        value = complex(sp.N(expr, 15))
    except (TypeError, ValueError, OverflowError, ArithmeticError):
        try:
            value = complex(rough)
        except OverflowError:
            value = complex(float("inf"))
    if not (np.isfinite(value.real) and np.isfinite(value.imag)):
        raise NumericBudget("its value is not finite as a float (at most about 1.8e308)")
    return value
