"""Expressions of model files, parsed as data: a whitelist walk over ``ast.parse(text, mode="eval")``
that accepts only numbers, declared names, ``+ - * / ** ^``, signs and calls of a fixed list of functions,
building SymPy objects directly (nothing is passed to ``eval``, ``exec``, ``compile`` or ``sympify``),
and the limits that keep a hostile file from exhausting time or memory.
"""

from __future__ import annotations

import ast
import difflib
import keyword
import math
import re
import warnings
from collections.abc import Mapping
from fractions import Fraction
from typing import Any

import sympy as sp

from idapbc.errors import ModelFileError

# --------------------------------------------------------------------------- limits
#: Largest model file accepted (bytes).
MAX_FILE_BYTES = 256 * 1024
#: Longest single expression accepted (characters).
MAX_EXPRESSION_CHARS = 10_000
#: Deepest nesting of parentheses, function calls, unary signs and powers.
MAX_DEPTH = 50
#: Largest |exponent| (numerator or denominator) of a numeric power such as ``x**3``.
MAX_EXPONENT = 1000
#: Bound on the growth of an expression under powers (roughly: digits of any number it
#: can create, or the degree of a power of powers).  Stops ``(9**999)**999`` from making
#: SymPy compute a million-digit integer.
MAX_SIZE = 20_000
#: Largest decimal exponent of a number literal (``1e300``).
MAX_LITERAL_EXPONENT = 300
#: Most digits of a number, in an expression or as a TOML integer.
MAX_DIGITS = 100
#: Most operators (+ - * / ** ^) in one expression: Python's parser nests a flat sum one
#: level per term and gives up near 3000 levels.
MAX_OPERATORS = 2000
#: Most terms an expression may expand to, estimated before anything is expanded and
#: after derived constants are substituted: a sum adds its terms' counts, a product or
#: quotient multiplies them, an integer power n of k terms gives C(n + k - 1, k - 1).
#: The bound is what a flat sum of 10 000 characters can hold.
MAX_TERMS = 5000
#: Most coordinates a file may declare (the symbolic checks grow fast with n).
MAX_COORDINATES = 12

#: The functions an expression may call, all of one argument.
FUNCTIONS: dict[str, Any] = {
    "sin": sp.sin, "cos": sp.cos, "tan": sp.tan, "exp": sp.exp, "log": sp.log, "sqrt": sp.sqrt,
    "sinh": sp.sinh, "cosh": sp.cosh, "tanh": sp.tanh, "atan": sp.atan, "asin": sp.asin,
    "acos": sp.acos, "abs": sp.Abs,
}
#: Named constants every expression may use.
CONSTANTS: dict[str, sp.Expr] = {"pi": sp.pi}

_NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
_BARE_KEY_RE = re.compile(r"[A-Za-z0-9_-]+\Z")


# --------------------------------------------------------------------------- expressions

class _ExprError(Exception):
    """Parse error inside one expression; ``pos`` is the 0-based character offset."""

    def __init__(self, message: str, pos: int | None = None):
        super().__init__(message)
        self.message = message
        self.pos = pos


_NUMBER_RE = re.compile(r"(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z", re.ASCII)
# The pre-scan before ast.parse: runs starting like a number (checked per literal later),
# names, and any character outside the language.  ASCII only: \d and \s accept other scripts.
_SCAN_RE = re.compile(r"[0-9.][0-9A-Za-z_.]*|(?P<name>[A-Za-z_][A-Za-z0-9_]*)|(?P<bad>[^ \t\r\n+\-*/^(),])",
                      re.ASCII)
_SPACES = str.maketrans("\t\r\n", "   ")  # newlines are spaces: no line-continuation rules
_TOO_DEEP = (f"the expression is nested too deeply (more than {MAX_DEPTH} levels of parentheses, function "
             "calls, signs or powers); simplify it")

_BAD_CHARS = {
    **dict.fromkeys("'\"", "string literals are not allowed in expressions"),
    **dict.fromkeys("[]", "subscripts and lists ('[') are not allowed; write matrices as TOML arrays of expressions"),
    **dict.fromkeys("{}", "braces are not allowed in expressions"),
    **dict.fromkeys("<>!", "comparisons and factorials are not allowed"),
    ":": "':' is not allowed (no lambdas, slices or annotations)",
    ";": "';' is not allowed (an expression is not a statement)",
    "=": "'=' is not allowed (no assignments or comparisons)",
    "#": "'#' is not allowed inside an expression",
    "\\": "backslashes are not allowed in expressions",
    "|": "operator '|' is not allowed; use abs(x) for |x|",
}


def _check_name(value: str, pos: int) -> None:
    if value.startswith("_"):
        raise _ExprError(f"name {value!r} is not allowed: names starting with '_' are never valid "
                         "(expressions are data, not code)", pos)
    if keyword.iskeyword(value):
        raise _ExprError(f"{value!r} is a Python keyword and not allowed; an expression may only use "
                         "numbers, declared names, operators and the listed functions", pos)


def _number(token: str, pos: int) -> tuple[sp.Rational, int]:
    """An exact SymPy rational for a number token, and its size (digit count)."""
    mantissa, _, exponent = token.lower().partition("e")
    if exponent and abs(int(exponent)) > MAX_LITERAL_EXPONENT:
        raise _ExprError(f"number {token} is out of range (|exponent| must be <= {MAX_LITERAL_EXPONENT})", pos)
    if len(mantissa.replace(".", "").lstrip("0")) > MAX_DIGITS:
        raise _ExprError(f"number literal with more than {MAX_DIGITS} digits", pos)
    # Fraction parses a numeric string exactly; it never evaluates anything.
    frac = Fraction(token)
    return sp.Rational(frac.numerator, frac.denominator), _digits(frac.numerator) + _digits(frac.denominator)


def _digits(n: int) -> int:
    return len(str(abs(n))) if abs(n) < 10 ** 50 else int(abs(n).bit_length() * 0.30103) + 1


def _bad_value(expr: sp.Expr) -> str | None:
    """Why ``expr`` is not a finite real expression, or None."""
    if expr.has(sp.zoo, sp.nan, sp.oo, sp.S.NegativeInfinity):
        return "the expression is not finite (division by zero, or log(0), tan(pi/2)...)"
    if expr.has(sp.I):
        return "the expression is not real (square root or logarithm of a negative number)"
    return None


class _Builder:
    """Builds SymPy objects from the syntax tree of ``ast.parse(text, mode="eval")``.

    ``ast.parse`` only builds a tree; nothing is compiled or run.  A pre-scan first refuses
    every character, keyword and ``_`` name outside the language (docs/model-files.md), and
    the walk accepts only numbers, names, ``+ - * / **``, signs and calls of
    :data:`FUNCTIONS`; any other node is refused.  ``^`` is rewritten to ``**`` before
    parsing, so it has the precedence of ``**``.  Each visit returns ``(expr, size, terms)``:
    ``size`` bounds the digits of numbers and degrees of powers the expression can create,
    ``terms`` estimates its number of terms after expansion.
    """

    def __init__(self, text: str, names: Mapping[str, sp.Expr], unavailable: Mapping[str, str],
                 sizes: Mapping[str, tuple[int, int]]):
        self.names, self.unavailable, self.sizes = names, unavailable, sizes
        src = text.replace("^", "**").translate(_SPACES)
        self.src = src.lstrip()  # leading spaces would be an "unexpected indent"
        # Offset in ``text`` of each offset in ``self.src`` (each '^' became two characters).
        self.orig = [i for i, ch in enumerate(text) for _ in range(2 if ch == "^" else 1)] + [len(text)]
        self.orig = self.orig[len(src) - len(self.src):]
        depth, self.parens = 0, []
        for ch in self.src:  # parentheses open before each offset (they leave no node in the tree)
            self.parens.append(depth)
            depth += (ch == "(") - (ch == ")")

    def at(self, node_or_offset) -> int:
        """Offset in the original text of a node or of an offset in ``self.src``."""
        p = node_or_offset if isinstance(node_or_offset, int) else node_or_offset.col_offset
        return self.orig[min(p, len(self.orig) - 1)]

    def parse(self):
        if not self.src.strip():
            raise _ExprError("empty expression; write 0 for zero", 0)
        if len(re.findall(r"\*\*|[-+*/]", self.src)) > MAX_OPERATORS:
            raise _ExprError(f"the expression has more than {MAX_OPERATORS} operators; split it into "
                             "derived constants or simplify it")
        for m in _SCAN_RE.finditer(self.src):
            if m.lastgroup == "bad":
                ch = m.group()
                raise _ExprError(_BAD_CHARS.get(ch) or f"character {ch!r} is not allowed; an expression may "
                                 "only contain numbers, names, + - * / ** ^, parentheses and commas",
                                 self.at(m.start()))
            if m.lastgroup == "name":
                _check_name(m.group(), self.at(m.start()))
        try:
            with warnings.catch_warnings():  # Python warns on some refused text ("1if"); the error says it all
                warnings.simplefilter("ignore")
                tree = ast.parse(self.src, mode="eval")
        except SyntaxError as exc:
            raise self.syntax_error(exc) from None
        except (RecursionError, MemoryError):
            raise _ExprError(_TOO_DEEP) from None
        return self.visit(tree.body, 0)

    def syntax_error(self, exc: SyntaxError) -> _ExprError:
        msg, pos = exc.msg, self.at(max(0, (exc.offset or 1) - 1))
        if "never closed" in msg:
            return _ExprError("unbalanced '(': missing ')'", pos)
        if "unmatched" in msg:
            return _ExprError("unbalanced ')'", pos)
        if "decimal literal" in msg:
            return _ExprError("a number runs into a name: an operator is missing (write 2*q1 for a product)", pos)
        if "Exceeds the limit" in msg:
            return _ExprError(f"number literal with more than {MAX_DIGITS} digits", pos)
        if "leading zeros" in msg:
            return _ExprError("a number may not start with 0 (write 7, not 07)", pos)
        if "nested" in msg:
            return _ExprError(_TOO_DEEP, pos)
        return _ExprError(f"not an expression ({msg}): is an operator, an operand or a parenthesis missing?", pos)

    def enter(self, depth: int, node) -> int:
        if depth + 1 + self.parens[node.col_offset] > MAX_DEPTH:
            raise _ExprError(_TOO_DEEP, self.at(node))
        return depth + 1

    def check(self, size: int, terms: int, node) -> None:
        if size > MAX_SIZE:
            raise _ExprError("the expression would create numbers or powers that are too large "
                             "(nested powers such as (9**999)**999 are refused)", self.at(node))
        if terms > MAX_TERMS:
            est = f"about {terms}" if terms < 10 ** 9 else "over 10^9"
            raise _ExprError(f"the expression would expand to {est} terms (at most {MAX_TERMS}: powers of "
                             "sums and products of sums grow fast); lower the power or the number of "
                             "factors, or simplify it", self.at(node))

    def visit(self, node, depth: int):
        if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Sub, ast.Mult, ast.Div)):
            return self.chain(node, depth)
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Pow):
            base = self.visit(node.left, depth)
            return self.power(base, self.visit(node.right, self.enter(depth, node)), node)
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.UAdd, ast.USub)):
            expr, size, terms = self.visit(node.operand, self.enter(depth, node))
            return (-expr if isinstance(node.op, ast.USub) else expr), size, terms
        if isinstance(node, ast.Call):
            return self.call(node, depth)
        if isinstance(node, (ast.Name, ast.Constant)):
            if depth + self.parens[node.col_offset] > MAX_DEPTH:
                raise _ExprError(_TOO_DEEP, self.at(node))
            return self.name(node) if isinstance(node, ast.Name) else self.number(node)
        reason = {ast.Attribute: "attribute access ('.') is not allowed",
                  ast.Tuple: "unexpected ','; an expression is one value, and functions take exactly one "
                             "argument"}.get(type(node), f"{type(node).__name__} is not allowed in an expression")
        if isinstance(node, ast.BinOp):
            reason = "operator '//' is not allowed; use + - * / ** or ^"
        raise _ExprError(reason, self.at(node))

    def chain(self, node, depth: int):
        """A flat sum or product, walked without recursion (long sums are no deeper than short ones)."""
        additive = isinstance(node.op, (ast.Add, ast.Sub))
        ops = (ast.Add, ast.Sub) if additive else (ast.Mult, ast.Div)
        parts: list[tuple[ast.operator | None, ast.expr]] = []
        while isinstance(node, ast.BinOp) and isinstance(node.op, ops):
            parts.append((node.op, node.right))
            node = node.left
        parts.append((None, node))
        exprs, size, terms, numbers = [], 0, 0 if additive else 1, False
        for op, sub in reversed(parts):
            expr, s, t = self.visit(sub, depth)
            if isinstance(op, ast.Sub):
                expr = -expr
            elif isinstance(op, ast.Div):
                if expr == 0:
                    raise _ExprError("division by zero", self.at(sub))
                expr = sp.Pow(expr, -1)
            exprs.append(expr)
            if additive and not expr.free_symbols:  # numbers add up to one term
                t, numbers = (0 if numbers else 1), True
            size, terms = size + s, terms + t if additive else terms * t  # a quotient counts as a product
            self.check(size, terms, sub)
        # One Add (Mul) of all terms: adding pairwise would re-flatten a long sum quadratically.
        expr = sp.Add(*exprs) if additive else sp.Mul(*exprs)
        return expr, size, terms if expr.free_symbols else 1  # SymPy has already evaluated a number

    def power(self, base, exp, node):
        (b, bsize, bterms), (e, esize, eterms) = base, exp
        if e.is_Number:
            if not e.is_Rational:
                raise _ExprError("the exponent is not a finite number", self.at(node.right))
            if abs(e.p) > MAX_EXPONENT or e.q > MAX_EXPONENT:
                shown = e if len(str(e)) <= 30 else f"with {_digits(e.p)} digits"
                raise _ExprError(f"exponent {shown} is too large (numerator and denominator must be at most "
                                 f"{MAX_EXPONENT})", self.at(node.right))
            if b == 0 and e.is_negative:
                raise _ExprError("division by zero (0 to a negative power)", self.at(node))
            if b.is_Number and b.is_negative and not e.is_Integer:
                raise _ExprError(f"({b})**({e}) is not real: a negative number to a fractional power",
                                 self.at(node))
            size = bsize * max(1, abs(int(e.p)))
            # An integer power of a sum of k terms expands to C(n + k - 1, k - 1) terms.
            terms = math.comb(abs(e.p) + bterms - 1, bterms - 1) if e.is_Integer and bterms > 1 else bterms
            terms = terms if b.free_symbols else 1
        else:
            size, terms = bsize + esize, bterms + eterms
        self.check(size, terms, node)
        return sp.Pow(b, e), size, terms

    def call(self, node, depth: int):
        func, args = node.func, node.args
        if not isinstance(func, ast.Name):
            raise _ExprError("only the listed functions can be called, by name", self.at(node))
        value, pos = func.id, self.at(func)
        if value not in FUNCTIONS:
            if value in self.names or value in CONSTANTS or value in self.unavailable:
                raise _ExprError(f"{value!r} is not a function; write {value}*(...) for a product", pos)
            close = difflib.get_close_matches(value, list(FUNCTIONS), n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise _ExprError(f"unknown function {value!r}{hint}; allowed functions: {', '.join(FUNCTIONS)}", pos)
        if not args and not node.keywords:
            raise _ExprError(f"{value}() needs one argument", pos)
        if node.keywords or len(args) != 1 or isinstance(args[0], ast.Starred):
            raise _ExprError(f"{value}(...): functions take exactly one argument", pos)
        arg, size, _terms = self.visit(args[0], depth)
        if value in ("asin", "acos") and arg.is_Number and abs(arg) > 1:
            raise _ExprError(f"{value}({arg}) is not real: the argument must lie in [-1, 1]", pos)
        return FUNCTIONS[value](arg), size, 1  # every sub-expression was bounded when it was built

    def name(self, node):
        value, pos = node.id, self.at(node)
        if value in FUNCTIONS:
            raise _ExprError(f"the function {value!r} must be called, as {value}(...)", pos)
        if value in self.names:
            return (self.names[value], *self.sizes.get(value, (1, 1)))
        if value in CONSTANTS:
            return CONSTANTS[value], 1, 1
        if value in self.unavailable:
            raise _ExprError(f"{value!r} cannot be used here: {self.unavailable[value]}", pos)
        declared = ", ".join(self.names) or "none"
        close = difflib.get_close_matches(value, list(self.names), n=1)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise _ExprError(f"undeclared name {value!r}{hint}; declared: {declared}; declare parameters "
                         "under [parameters] or [design.parameters]", pos)

    def number(self, node):
        token, pos = self.src[node.col_offset:node.end_col_offset], self.at(node)
        if not _NUMBER_RE.match(token):
            raise _ExprError(f"{token!r} is not a number of the expression language; write decimal numbers "
                             "such as 2, 0.5 or 1e-3", pos)
        expr, digits = _number(token, pos)
        return expr, digits, 1


def _parse(text: str, names: Mapping[str, sp.Expr], unavailable: Mapping[str, str] | None = None,
           sizes: Mapping[str, tuple[int, int]] | None = None) -> tuple[sp.Expr, int, int]:
    if len(text) > MAX_EXPRESSION_CHARS:
        raise _ExprError(f"the expression is {len(text)} characters long; at most "
                         f"{MAX_EXPRESSION_CHARS} are allowed")
    try:
        expr, size, terms = _Builder(text, names, unavailable or {}, sizes or {}).parse()
    except _ExprError:
        raise
    except (ArithmeticError, ValueError, TypeError, RecursionError, MemoryError) as exc:
        # SymPy's automatic evaluation is the only code that runs; anything it refuses is bad input.
        raise _ExprError(f"the expression cannot be built ({type(exc).__name__}: {exc})") from None
    bad = _bad_value(expr)
    if bad:
        raise _ExprError(bad)
    return expr, size, terms


def _describe(error: _ExprError, text: str) -> str:
    if error.pos is None:
        return error.message
    snippet = text if len(text) <= 60 else (text[max(0, error.pos - 25):error.pos + 25])
    return f"{error.message} (at column {error.pos + 1} of {snippet!r})"


def parse_expression(text: str, names: Mapping[str, sp.Expr], *,
                     unavailable: Mapping[str, str] | None = None, where: str = "expression") -> sp.Expr:
    """Parse ``text`` into a SymPy expression; only the symbols in ``names`` may appear.

    ``names`` maps each declared name to the SymPy object it stands for (a symbol, or an
    expression for a derived constant); ``pi`` is always available.  ``unavailable`` maps
    names to the reason they may not be used in this expression.  Raises
    :class:`ModelFileError` (prefixed by ``where``) for anything outside the grammar of
    docs/model-files.md; never evaluates the text as code.
    """
    if not isinstance(text, str):
        raise ModelFileError(f"{where}: expected the text of an expression, got {type(text).__name__}")
    try:
        return _parse(text, names, unavailable)[0]
    except _ExprError as exc:
        raise ModelFileError(f"{where}: {_describe(exc, text)}") from None

