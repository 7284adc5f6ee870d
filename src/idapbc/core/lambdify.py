"""Compilation of SymPy expressions to NumPy and JAX functions (:func:`numpy_function`, :func:`jax_function`).

Both lambdify a scalar or matrix expression over groups of symbols (:func:`_lambdify`, which
replaces the symbols by dummies and large integers by doubles first): the NumPy function is
vectorised over leading axes, the JAX one is traceable (jit/vmap/grad) on a single point.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import sympy as sp
from sympy import ImmutableMatrix as Matrix

from idapbc.core._ctext import numeric_atoms
from idapbc.core._npcall import numpy_call
from idapbc.core.symbolic import as_expr

# --------------------------------------------------------------------------- compilation

def _lambdify(args: Sequence[Sequence[sp.Symbol]], expr: Any, module: str):
    """Lambdify ``expr`` (scalar or matrix) over the flattened symbol groups ``args``.

    Returns (function of the flat arguments returning the list of entries, shape,
    whether there are entries, group sizes).  Symbols are replaced by dummies first so
    that names which are not identifiers (or clash with module names) cannot matter.
    """
    is_matrix = isinstance(expr, sp.MatrixBase)
    shape = tuple(expr.shape) if is_matrix else ()
    entries = list(Matrix(expr)) if is_matrix else [as_expr(expr, "expression to compile")]
    dummies = [[sp.Dummy() for _ in group] for group in args]
    flat_subs = {s: d for group, dgroup in zip(args, dummies) for s, d in zip(group, dgroup)}
    # integers beyond 2**53 become doubles first: an int64 constant would overflow (or silently wrap)
    entries = [numeric_atoms(e.xreplace(flat_subs)) for e in entries]
    fn = sp.lambdify([d for dgroup in dummies for d in dgroup], entries, modules=module, cse=True)
    return fn, shape, bool(entries), [len(group) for group in args]


def numpy_function(args: Sequence[Sequence[sp.Symbol]], expr: Any) -> Callable[..., np.ndarray]:
    """Compile ``expr`` (scalar or matrix) to a vectorised NumPy function.

    ``args`` is a list of symbol groups; the function takes one array per group whose
    last axis indexes the group.  Leading axes broadcast; the result has shape
    ``batch + expr.shape`` (``batch`` for scalars).
    """
    return numpy_call(*_lambdify(args, expr, "numpy"))


def jax_function(args: Sequence[Sequence[sp.Symbol]], expr: Any) -> Callable[..., Any]:
    """Compile ``expr`` (scalar or matrix) to a JAX function of one vector per symbol group.

    The function is traceable (jit/vmap/grad); it works on a single point, batch with
    ``jax.vmap``.  Common sub-expressions are eliminated by SymPy before printing.
    """
    import jax.numpy as jnp

    from idapbc.core._jax import require_x64

    require_x64("a JAX function of a SymPy expression")

    fn, shape, nonempty, sizes = _lambdify(args, expr, "jax")

    def call(*arrays):
        cols = []
        for arr, size in zip(arrays, sizes):
            cols.extend(arr[i] for i in range(size))
        if not nonempty:
            return jnp.zeros(shape)
        out = fn(*cols)
        out = jnp.stack([jnp.asarray(o, dtype=jnp.float64) for o in out])
        return out.reshape(shape) if shape else out[0]

    return call
