"""Small SymPy helpers: gradients, exact zero tests, and compilation to NumPy/JAX.

The exact zero test (:func:`simplify_residual`) is the workhorse of every verification in
the package.  It turns trigonometric expressions of the coordinates into rational functions
of sine/cosine symbols, reduces the numerator modulo ``sin^2 + cos^2 = 1`` and only falls
back to :func:`sympy.simplify` when that fails, which keeps verification fast.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import sympy as sp
from sympy import ImmutableMatrix as Matrix

from idapbc.core._ctext import numeric_atoms
from idapbc.core._npcall import _real, numpy_call  # noqa: F401  (_real re-exported)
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


# --------------------------------------------------------------------------- exact zero test

@dataclass(frozen=True)
class ZeroTest:
    """Outcome of :func:`simplify_residual`.

    ``exact`` is True when the residual simplifies to exactly zero; ``rounding`` is True
    when it is zero up to floating-point coefficients below ``1e-12`` relative size
    (models typed with decimal numbers); ``residual`` is the simplified residual.
    ``numeric`` is set when the symbolic work exceeded its budget and the residual was found
    zero only at ``numeric`` random points (not proven); ``budget`` says which budget.
    """

    exact: bool
    rounding: bool
    residual: sp.Expr
    numeric: int = 0
    budget: str = ""

    @property
    def zero(self) -> bool:
        return self.exact or self.rounding or self.numeric > 0

    @property
    def proven(self) -> bool:
        return self.exact or self.rounding

    def describe(self) -> str:
        if self.exact:
            return "0 (exact)"
        if self.rounding:
            return "0 up to floating-point rounding of the coefficients"
        if self.numeric:
            from idapbc.core import defaults

            return (f"0 at {self.numeric} random points within {defaults.ZERO_CERT_TOL:g}, not proven "
                    f"({self.budget})")
        return str(self.residual)


class _OverBudget(Exception):
    """Internal: the symbolic zero test ran out of its budget."""


def _check_deadline(deadline: float | None) -> None:
    if deadline is not None and time.monotonic() > deadline:
        raise _OverBudget("time")


def numeric_zero_certificate(expr: sp.Expr, coords: Sequence[sp.Symbol] = (), *, points: int | None = None,
                             tol: float | None = None, seed: int = 0) -> tuple[bool, float]:
    """Evaluate ``expr`` at random points with 30 significant digits.

    Returns (zero within ``tol`` relative to the size of its terms at every point, worst
    relative value).  Coordinates are drawn in [-pi, pi], positive symbols in [0.5, 2], others
    in [-2, 2].  Evidence, not proof.
    """
    import mpmath

    from idapbc.core import defaults

    points = defaults.ZERO_CERT_POINTS if points is None else points
    tol = defaults.ZERO_CERT_TOL if tol is None else tol
    syms = sorted(expr.free_symbols, key=sp.default_sort_key)
    coord_set = set(coords)
    terms = list(sp.Add.make_args(expr))
    dummies = [sp.Dummy() for _ in syms]
    rep = dict(zip(syms, dummies))
    fn = sp.lambdify(dummies, [t.xreplace(rep) for t in terms], modules="mpmath", cse=False)
    rng = np.random.default_rng(seed)
    worst = 0.0
    with mpmath.workdps(30):
        for _ in range(points):
            vals = []
            for s in syms:
                lo, hi = (-np.pi, np.pi) if s in coord_set else (0.5, 2.0) if s.is_positive else (-2.0, 2.0)
                vals.append(mpmath.mpf(float(rng.uniform(lo, hi))))
            try:
                parts = [mpmath.mpc(v) for v in fn(*vals)]
            except (ZeroDivisionError, ValueError, TypeError, OverflowError):
                return False, float("inf")
            total = abs(mpmath.fsum(parts))
            scale = max(1.0, float(max(abs(p) for p in parts)))
            rel = float(total) / scale
            if not np.isfinite(rel):
                return False, float("inf")
            worst = max(worst, rel)
            if rel > tol:
                return False, worst
    return True, worst


# --------------------------------------------------------------------------- bounded numeric evaluation

class NumericBudget(Exception):
    """Internal: :func:`numeric_value` refuses an expression; ``str()`` says why (one line)."""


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


def _positive_sqrt_aux(expr: sp.Expr) -> tuple[dict, dict]:
    """Map positive symbols s that appear under a square root to aux**2 (and back)."""
    forward, backward = {}, {}
    for power in expr.atoms(sp.Pow):
        base, exp = power.as_base_exp()
        if isinstance(base, sp.Symbol) and base.is_positive and exp.is_Rational and exp.q == 2:
            if base not in forward:
                aux = sp.Dummy(f"_sqrt_{base.name}", positive=True)
                forward[base] = aux ** 2
                backward[aux] = sp.sqrt(base)
    return forward, backward


def _to_poly(expr: sp.Expr, gens: Sequence[sp.Symbol], deadline: float | None = None,
             max_terms: int | None = None) -> sp.Poly:
    """Polynomial of an (unexpanded) polynomial expression, built with Poly arithmetic.

    ``Poly(expr)`` would first ``expand`` the expression tree, which explodes on products
    of long sums; multiplying Polys is far cheaper.  The deadline and the term count are
    checked after every operation (:class:`_OverBudget`).
    """
    def check(p):
        _check_deadline(deadline)
        if max_terms is not None and p.length() > max_terms:
            raise _OverBudget("size")
        return p

    if expr.is_Add:
        out = None
        for arg in expr.args:
            term = _to_poly(arg, gens, deadline, max_terms)
            out = term if out is None else check(out + term)
        return out
    if expr.is_Mul:
        out = None
        for arg in expr.args:
            factor = _to_poly(arg, gens, deadline, max_terms)
            out = factor if out is None else check(out * factor)
        return out
    if expr.is_Pow and expr.exp.is_Integer and expr.exp >= 0:
        base = _to_poly(expr.base, gens, deadline, max_terms)
        out = base
        for _ in range(int(expr.exp) - 1):
            out = check(out * base)
        return out if int(expr.exp) > 0 else sp.Poly(1, *gens)
    return sp.Poly(expr, *gens)


def _trig_reduce(expr: sp.Expr, coords: Sequence[sp.Symbol], deadline: float | None = None,
                 max_terms: int | None = None) -> tuple[sp.Expr, sp.Expr, dict]:
    """Return (numerator, denominator, back-substitution) of ``expr`` as polynomials in
    sin/cos symbols, the numerator reduced modulo sin^2 + cos^2 - 1.

    With a ``deadline`` (time.monotonic) or ``max_terms``, raises :class:`_OverBudget` between
    steps once either is exceeded."""
    coord_set = set(coords)
    e = expr.rewrite(sp.sin, sp.cos) if expr.has(sp.tan) else expr
    e = sp.expand_trig(e)
    trig_sub: dict[str, tuple[sp.Expr, sp.Dummy, sp.Dummy]] = {}
    pyth = []
    for fn in e.atoms(sp.sin, sp.cos):
        arg = fn.args[0]
        if not (arg.free_symbols & coord_set):
            continue
        key = sp.srepr(arg)
        if key not in trig_sub:
            # Dummies: distinct from any user symbol, even one named _S0 (design.matching reads the names).
            s, c = sp.Dummy(f"_S{len(trig_sub)}"), sp.Dummy(f"_C{len(trig_sub)}")
            trig_sub[key] = (arg, s, c)
            pyth.append(s ** 2 + c ** 2 - 1)
    repl = {}
    for arg, s, c in trig_sub.values():
        repl[sp.sin(arg)] = s
        repl[sp.cos(arg)] = c
    e = e.xreplace(repl)
    # Other transcendental functions of q (log in the cart-pole's Vd) become extra generators:
    # a polynomial that vanishes with them independent vanishes identically.
    others = {fn: sp.Dummy(f"_F{i}") for i, fn in enumerate(
        sorted((f for f in e.atoms(sp.Function) if f.free_symbols), key=sp.srepr))}
    e = e.xreplace(others)
    forward, backward = _positive_sqrt_aux(e)
    for arg, s_, c_ in trig_sub.values():
        backward[s_], backward[c_] = sp.sin(arg), sp.cos(arg)
    for fn, sym in others.items():
        backward[sym] = fn.xreplace({v: k for k, v in repl.items()})
    if forward:
        e = e.subs(forward)
    _check_deadline(deadline)
    num, den = sp.fraction(sp.together(e))
    _check_deadline(deadline)
    gens = sorted(num.free_symbols.union(*(q.free_symbols for q in pyth)), key=sp.default_sort_key)
    if not gens:
        return sp.simplify(num), den, backward
    try:
        poly = _to_poly(num, gens, deadline, max_terms)
    except sp.PolynomialError:
        # Square roots of expressions in q (the ball-and-beam's Md): generators R with the
        # relation R^2 = base added to the ideal, like s^2 + c^2 = 1.
        qsyms = coord_set | {v for _, s_, c_ in trig_sub.values() for v in (s_, c_)}
        roots: dict = {}
        for pw in num.atoms(sp.Pow):
            if pw.exp.is_Rational and pw.exp.q == 2 and pw.base.free_symbols & qsyms:
                roots.setdefault(pw.base, sp.Dummy(f"_R{len(roots)}"))
        if roots:
            num = num.replace(lambda x: x.is_Pow and x.base in roots and x.exp.is_Rational and x.exp.q == 2,
                              lambda x: roots[x.base] ** int(x.exp * 2))
            pyth = pyth + [sym ** 2 - base for base, sym in roots.items()]
            for base, sym in roots.items():
                backward[sym] = sp.sqrt(base.xreplace(backward))
            gens = sorted(num.free_symbols.union(*(q.free_symbols for q in pyth)), key=sp.default_sort_key)
        try:
            poly = _to_poly(num, gens, deadline, max_terms)
        except sp.PolynomialError:
            if (deadline is not None or max_terms is not None) and sp.count_ops(num) > 200:
                raise _OverBudget("size") from None  # expand would be unbounded
            try:
                poly = sp.Poly(sp.expand(num), *gens)
            except sp.PolynomialError:  # not polynomial in sin/cos (abs, sign...): no reduction
                return sp.expand(num), den, backward
    num = poly.as_expr()
    _check_deadline(deadline)
    if pyth and num != 0:
        try:
            if len(pyth) > len(trig_sub):
                # Root relations R^2 = base (base in cos q) and s^2 + c^2 = 1 are not a Groebner basis
                # together (the Pendubot's sqrt(1 + cos q2)): divide by one of the same ideal.
                pyth = list(sp.groebner(pyth, *gens))
            _, num = sp.reduced(num, pyth, *gens)
        except (sp.PolynomialError, sp.GeneratorsNeeded):  # pragma: no cover - exotic input
            pass
        num = sp.expand(num)
    return num, den, backward


def simplify_residual(expr: Any, coords: Sequence[sp.Symbol] = (), *, max_ops: int | None = None,
                      timeout_s: float | None = None) -> ZeroTest:
    """Decide whether ``expr`` is identically zero (for all coordinates and parameters).

    Returns a :class:`ZeroTest`; never raises on non-zero input.  Symbolic work is bounded by
    ``max_ops`` (operations of the input) and ``timeout_s`` (checked between steps), defaults
    :data:`idapbc.core.defaults.SYMBOLIC_MAX_OPS` and :data:`~idapbc.core.defaults.SYMBOLIC_TIMEOUT_S`;
    beyond them the answer is the numeric certificate of :func:`numeric_zero_certificate`,
    flagged as not proven (``ZeroTest.numeric``).
    """
    from idapbc.core import defaults

    max_ops = defaults.SYMBOLIC_MAX_OPS if max_ops is None else max_ops
    timeout_s = defaults.SYMBOLIC_TIMEOUT_S if timeout_s is None else timeout_s
    expr = as_expr(expr, "zero test")
    if expr == 0:
        return ZeroTest(True, False, sp.S.Zero)
    e = expr
    ops = sp.count_ops(expr)
    try:
        if ops > max_ops:
            raise _OverBudget(f"{ops} operations > SYMBOLIC_MAX_OPS = {max_ops}")
        num, den, back = _trig_reduce(e, coords, time.monotonic() + timeout_s, 20 * max_ops)
    except _OverBudget as exc:
        reason = str(exc)
        reason = {"time": f"symbolic reduction ran past SYMBOLIC_TIMEOUT_S = {timeout_s:g} s",
                  "size": f"symbolic reduction grew past {20 * max_ops} terms"}.get(reason, reason)
        ok, _worst = numeric_zero_certificate(expr, coords)
        from idapbc.core import defaults as _d

        return ZeroTest(False, False, sp.S.Zero if ok else expr, _d.ZERO_CERT_POINTS if ok else 0, reason)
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


def latex(expr: Any) -> str:
    return sp.latex(expr)
