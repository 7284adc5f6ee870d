"""Small SymPy helpers: gradients, exact zero tests, and compilation to NumPy/JAX.

The exact zero test (:func:`simplify_residual`) is the workhorse of every verification in
the package.  It turns trigonometric expressions of the coordinates into rational functions
of sine/cosine symbols, reduces the numerator modulo ``sin^2 + cos^2 = 1`` and only falls
back to :func:`sympy.simplify` when that fails, which keeps verification fast.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
import sympy as sp

from .errors import DimensionError, ExpressionTypeError

Matrix = sp.ImmutableMatrix


# --------------------------------------------------------------------------- conversion

def as_expr(obj: Any, what: str) -> sp.Expr:
    """Convert ``obj`` to a SymPy expression; strings are refused (they would be code)."""
    if isinstance(obj, str):
        raise ExpressionTypeError(
            f"{what}: got the string {obj!r}; pass a SymPy expression (strings are never "
            "evaluated; use idapbc.modelfile for text input)")
    if isinstance(obj, sp.Basic):
        return obj
    if isinstance(obj, (int, float, np.integer, np.floating)):
        return sp.sympify(obj)
    raise ExpressionTypeError(f"{what}: expected a SymPy expression or a number, got {type(obj).__name__}")


def as_matrix(obj: Any, what: str, shape: tuple[int | None, int | None] | None = None) -> Matrix:
    """Convert ``obj`` (Matrix, nested list, number) to an immutable matrix of ``shape``.

    ``None`` in ``shape`` accepts any size along that axis.  Column vectors may be given
    as flat lists.
    """
    if isinstance(obj, str):
        raise ExpressionTypeError(f"{what}: got a string; pass a SymPy Matrix or a nested list")
    try:
        if isinstance(obj, sp.MatrixBase):
            mat = Matrix(obj)
        elif isinstance(obj, (int, float, sp.Basic)) and not isinstance(obj, sp.MatrixBase):
            mat = Matrix([[obj]])
        else:
            arr = obj.tolist() if isinstance(obj, np.ndarray) else obj
            if len(arr) > 0 and not isinstance(arr[0], (list, tuple)):
                arr = [[a] for a in arr]
            mat = Matrix(arr)
    except (TypeError, ValueError, sp.SympifyError) as exc:  # pragma: no cover - message path
        raise ExpressionTypeError(f"{what}: cannot be read as a matrix ({exc})") from None
    for entry in mat:
        if isinstance(entry, str):
            raise ExpressionTypeError(f"{what}: contains a string entry")
    if shape is not None:
        rows, cols = shape
        if (rows is not None and mat.rows != rows) or (cols is not None and mat.cols != cols):
            want = f"{rows if rows is not None else 'any'}x{cols if cols is not None else 'any'}"
            raise DimensionError(f"{what} must be {want}, got {mat.rows}x{mat.cols}")
    return mat


def gradient(expr: sp.Expr, syms: Sequence[sp.Symbol]) -> Matrix:
    """Column vector of partial derivatives of ``expr`` with respect to ``syms``."""
    return Matrix([sp.diff(expr, s) for s in syms])


def jacobian(vec: sp.MatrixBase, syms: Sequence[sp.Symbol]) -> Matrix:
    """Jacobian ``d vec / d syms`` (rows: entries of ``vec``)."""
    return Matrix(sp.Matrix(vec).jacobian(list(syms)))


def hessian(expr: sp.Expr, syms: Sequence[sp.Symbol]) -> Matrix:
    return Matrix(sp.hessian(expr, list(syms)))


# --------------------------------------------------------------------------- exact zero test

@dataclass(frozen=True)
class ZeroTest:
    """Outcome of :func:`simplify_residual`.

    ``exact`` is True when the residual simplifies to exactly zero; ``rounding`` is True
    when it is zero up to floating-point coefficients below ``1e-12`` relative size
    (models typed with decimal numbers); ``residual`` is the simplified residual.
    """

    exact: bool
    rounding: bool
    residual: sp.Expr

    @property
    def zero(self) -> bool:
        return self.exact or self.rounding

    def describe(self) -> str:
        if self.exact:
            return "0 (exact)"
        if self.rounding:
            return "0 up to floating-point rounding of the coefficients"
        return str(self.residual)


def _positive_sqrt_aux(expr: sp.Expr) -> tuple[dict, dict]:
    """Map positive symbols s that appear under a square root to aux**2 (and back)."""
    forward, backward = {}, {}
    for power in expr.atoms(sp.Pow):
        base, exp = power.as_base_exp()
        if isinstance(base, sp.Symbol) and base.is_positive and exp.is_Rational and exp.q == 2:
            if base not in forward:
                aux = sp.Symbol(f"_sqrt_{base.name}", positive=True)
                forward[base] = aux ** 2
                backward[aux] = sp.sqrt(base)
    return forward, backward


def _to_poly(expr: sp.Expr, gens: Sequence[sp.Symbol]) -> sp.Poly:
    """Polynomial of an (unexpanded) polynomial expression, built with Poly arithmetic.

    ``Poly(expr)`` would first ``expand`` the expression tree, which explodes on products
    of long sums; multiplying Polys is far cheaper.
    """
    if expr.is_Add:
        out = None
        for arg in expr.args:
            term = _to_poly(arg, gens)
            out = term if out is None else out + term
        return out
    if expr.is_Mul:
        out = None
        for arg in expr.args:
            factor = _to_poly(arg, gens)
            out = factor if out is None else out * factor
        return out
    if expr.is_Pow and expr.exp.is_Integer and expr.exp >= 0:
        return _to_poly(expr.base, gens) ** int(expr.exp)
    return sp.Poly(expr, *gens)


def _trig_reduce(expr: sp.Expr, coords: Sequence[sp.Symbol]) -> tuple[sp.Expr, sp.Expr, dict]:
    """Return (numerator, denominator, back-substitution) of ``expr`` as polynomials in
    sin/cos symbols, the numerator reduced modulo sin^2 + cos^2 - 1."""
    coords = set(coords)
    e = expr.rewrite(sp.sin, sp.cos) if expr.has(sp.tan) else expr
    e = sp.expand_trig(e)
    trig_sub, pyth = {}, []
    for fn in e.atoms(sp.sin, sp.cos):
        arg = fn.args[0]
        if not (arg.free_symbols & coords):
            continue
        key = sp.srepr(arg)
        if key not in trig_sub:
            s, c = sp.Symbol(f"_S{len(trig_sub)}"), sp.Symbol(f"_C{len(trig_sub)}")
            trig_sub[key] = (arg, s, c)
            pyth.append(s ** 2 + c ** 2 - 1)
    repl = {}
    for arg, s, c in trig_sub.values():
        repl[sp.sin(arg)] = s
        repl[sp.cos(arg)] = c
    e = e.xreplace(repl)
    forward, backward = _positive_sqrt_aux(e)
    for arg, s_, c_ in trig_sub.values():
        backward[s_], backward[c_] = sp.sin(arg), sp.cos(arg)
    if forward:
        e = e.subs(forward)
    num, den = sp.fraction(sp.together(e))
    gens = sorted(num.free_symbols.union(*(q.free_symbols for q in pyth)), key=lambda s: s.name)
    if not gens:
        return sp.simplify(num), den, backward
    try:
        poly = _to_poly(num, gens)
    except sp.PolynomialError:
        poly = sp.Poly(sp.expand(num), *gens)
    num = poly.as_expr()
    if pyth and num != 0:
        try:
            _, num = sp.reduced(num, pyth, *gens)
        except (sp.PolynomialError, sp.GeneratorsNeeded):  # pragma: no cover - exotic input
            pass
        num = sp.expand(num)
    return num, den, backward


def simplify_residual(expr: Any, coords: Sequence[sp.Symbol] = ()) -> ZeroTest:
    """Decide whether ``expr`` is identically zero (for all coordinates and parameters).

    Returns a :class:`ZeroTest`; never raises on non-zero input.
    """
    expr = sp.sympify(expr)
    if expr == 0:
        return ZeroTest(True, False, sp.S.Zero)
    e = expr
    num, den, back = _trig_reduce(e, coords)
    if num == 0:
        return ZeroTest(True, False, sp.S.Zero)
    # Zero up to float rounding: every coefficient tiny compared to the numbers typed in.
    magnitudes = []
    for t in sp.Add.make_args(num):
        coeff, _ = t.as_coeff_Mul()
        try:
            magnitudes.append(abs(float(coeff)))
        except TypeError:  # pragma: no cover - symbolic coefficient
            magnitudes.append(1.0)
    floats = e.atoms(sp.Float)
    if floats and magnitudes:
        scale = max(max(abs(float(f)) for f in floats), 1.0)
        if max(magnitudes) <= 1e-12 * scale:
            return ZeroTest(False, True, (num / den).xreplace(back))
    residual = (num / den).xreplace(back)
    # Full simplify only for small residuals: on large ones it is slow and rarely helps.
    if sp.count_ops(expr) <= 40:
        simplified = sp.simplify(expr)
        if simplified == 0:
            return ZeroTest(True, False, sp.S.Zero)
        if sp.count_ops(simplified) < sp.count_ops(residual):
            residual = simplified
    return ZeroTest(False, False, residual)


def matrix_residual(mat: sp.MatrixBase, coords: Sequence[sp.Symbol] = ()) -> list[ZeroTest]:
    """Apply :func:`simplify_residual` to every entry of ``mat``."""
    return [simplify_residual(entry, coords) for entry in Matrix(mat)]


# --------------------------------------------------------------------------- compilation

def _lambdify(args: Sequence[Sequence[sp.Symbol]], expr: Any, module: str):
    """Lambdify ``expr`` (scalar or matrix) over the flattened symbol groups ``args``.

    Returns (function of the flat arguments returning the list of entries, shape,
    whether there are entries, group sizes).  Symbols are replaced by dummies first so
    that names which are not identifiers (or clash with module names) cannot matter.
    """
    is_matrix = isinstance(expr, sp.MatrixBase)
    shape = tuple(expr.shape) if is_matrix else ()
    entries = list(Matrix(expr)) if is_matrix else [sp.sympify(expr)]
    dummies = [[sp.Dummy() for _ in group] for group in args]
    flat_subs = {s: d for group, dgroup in zip(args, dummies) for s, d in zip(group, dgroup)}
    entries = [e.xreplace(flat_subs) for e in entries]
    fn = sp.lambdify([d for dgroup in dummies for d in dgroup], entries, modules=module, cse=True)
    return fn, shape, bool(entries), [len(group) for group in args]


def numpy_function(args: Sequence[Sequence[sp.Symbol]], expr: Any) -> Callable[..., np.ndarray]:
    """Compile ``expr`` (scalar or matrix) to a vectorised NumPy function.

    ``args`` is a list of symbol groups; the function takes one array per group whose
    last axis indexes the group.  Leading axes broadcast; the result has shape
    ``batch + expr.shape`` (``batch`` for scalars).
    """
    fn, shape, nonempty, sizes = _lambdify(args, expr, "numpy")

    def call(*arrays):
        if len(arrays) != len(sizes):
            raise TypeError(f"expected {len(sizes)} argument arrays, got {len(arrays)}")
        cols, batch = [], []
        for arr, size in zip(arrays, sizes):
            arr = np.asarray(arr, dtype=float)
            if arr.ndim == 0 or arr.shape[-1] != size:
                raise DimensionError(f"argument of shape {arr.shape} where a last axis of {size} is expected")
            batch.append(arr.shape[:-1])
            cols.extend(np.moveaxis(arr, -1, 0))
        with np.errstate(all="ignore"):
            out = fn(*cols)
        bshape = np.broadcast_shapes(*batch) if batch else ()
        if not nonempty:  # empty matrix (e.g. G_perp of a fully actuated system)
            return np.zeros(bshape + shape)
        out = [np.broadcast_to(np.asarray(o, dtype=float), bshape) for o in out]
        stacked = np.stack(out, axis=-1)
        return stacked.reshape(stacked.shape[:-1] + shape) if shape else stacked[..., 0]

    return call


def jax_function(args: Sequence[Sequence[sp.Symbol]], expr: Any) -> Callable[..., Any]:
    """Compile ``expr`` (scalar or matrix) to a JAX function of one vector per symbol group.

    The function is traceable (jit/vmap/grad); it works on a single point, batch with
    ``jax.vmap``.  Common sub-expressions are eliminated by SymPy before printing.
    """
    import jax.numpy as jnp

    from ._jax import require_x64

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


def latex(expr: Any) -> str:
    return sp.latex(expr)
