"""User model files: a mechanical system and its IDA-PBC design described in TOML.

``idapbc verify FILE.toml`` and ``idapbc simulate FILE.toml`` read such a file through
:func:`load_model`.  The schema and a worked example are in ``docs/model-files.md``; the
Acrobot of the zoo is shipped as ``idapbc/data/acrobot.toml``.

Expressions in a file are *data, not code*.  ``ast.parse(text, mode="eval")`` builds their
syntax tree (it runs nothing), and a whitelist walk over that tree accepts only numbers,
declared names, the operators ``+ - * / ** ^``, signs and calls of a fixed list of
functions, building SymPy objects directly.  Nothing is ever passed to ``eval``, ``exec``,
``compile``, ``sympify`` or any other code path that interprets text.  Every error is a
:class:`~idapbc.errors.ModelFileError` whose one-line message names the file and the key.
"""

from __future__ import annotations

import ast
import difflib
import json
import keyword
import math
import os
import re
import stat
import tomllib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Literal, overload

import sympy as sp

from idapbc.errors import IDAPBCError, ModelFileError
from idapbc.model.systems.mechanical import MechanicalSystem, _momentum_names
from idapbc.model.systems.parameters import KINDS, Parameter

__all__ = ["ModelBundle", "load_model", "loads_model", "parse_expression", "FUNCTIONS", "CONSTANTS",
           "MAX_FILE_BYTES", "MAX_EXPRESSION_CHARS", "MAX_DEPTH", "MAX_TERMS", "RESERVED_NAMES"]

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

# --------------------------------------------------------------------------- schema

_TOP_KEYS = ("version", "system", "parameters", "design", "simulation", "uncertain")
_SYSTEM_KEYS = ("name", "coordinates", "angles", "coordinate_units", "inertia", "potential", "input",
                "description", "source", "potential_parameters")
_PARAMETER_KEYS = ("value", "unit", "kind", "description", "source")
_POTENTIAL_PARAMETER_KEYS = ("term", "unit", "description")
_DESIGN_KEYS = ("name", "Md", "Vd", "Kv", "J2", "q_e", "box", "parameters", "derived", "potential", "printed",
                "numeric")
_SOLVE_KEYS = ("solve", "homogeneous", "variable")
_SIMULATION_KEYS = ("x0", "t1")
_UNCERTAIN_KEYS = ("potential",)
_RESERVED = set(FUNCTIONS) | set(CONSTANTS)
#: Names the library gives its own symbols (inputs u1.., closed-loop states z1..,
#: friction parameters, estimates *_hat, matching multipliers lambda_1.., time t); a
#: declared name equal to one would silently change the closed loop.
RESERVED_NAMES = ("t", "u1, u2, ...", "z1, z2, ...", "lambda_1, lambda_2, ...", "friction", "friction_*", "*_hat")
_RESERVED_RE = re.compile(r"t|u[0-9]+|z[0-9]+|lambda_[0-9]+|friction(_.*)?|.*_hat", re.ASCII)


@dataclass(frozen=True)
class ModelBundle:
    """What a model file describes.

    Attributes
    ----------
    name: the system's name (``[system] name``).
    system: the :class:`MechanicalSystem`.
    design: the :class:`IDAPBCDesign`, or None when the file has no ``[design]``.
    x0: initial state (q then p, 2n floats) from ``[simulation]``, or None.
    t1: final time from ``[simulation]``, or None.
    uncertain: names of the potential parameters the adaptive-potential controllers estimate.
    path: the file it was read from (``source`` for :func:`loads_model`).
    """

    name: str
    system: MechanicalSystem
    design: Any
    x0: tuple | None
    t1: float | None
    uncertain: tuple
    path: str


def load_model(path) -> ModelBundle:
    """Read the TOML model file at ``path``; raise :class:`ModelFileError` if it is malformed."""
    if not isinstance(path, (str, os.PathLike)):
        raise ModelFileError(f"load_model: expected the path of a model file (str or os.PathLike), got "
                             f"{type(path).__name__}; for TOML text use loads_model")
    src = os.fspath(path)
    if isinstance(src, bytes):
        src = os.fsdecode(src)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; fstat then refuses it.
        fd = os.open(src, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            os.close(fd)
            kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file"
            raise ModelFileError(f"{src}: is {kind}; give the path of a .toml model file")
        with os.fdopen(fd, "rb") as fh:
            if info.st_size > MAX_FILE_BYTES:
                raise ModelFileError(f"{src}: the file is {info.st_size} bytes; model files may be at most "
                                     f"{MAX_FILE_BYTES} bytes ({MAX_FILE_BYTES // 1024} KiB)")
            raw = fh.read(MAX_FILE_BYTES + 1)  # never read more than the limit, even if it grew
    except OSError as exc:
        raise ModelFileError(f"{src}: cannot read the model file ({exc.strerror or exc})") from None
    except ModelFileError:
        raise
    except ValueError as exc:  # a path with a NUL byte
        raise ModelFileError(f"{src!r}: not a valid path ({exc})") from None
    return _loads_bytes(raw, src)


def loads_model(text: str, *, source: str = "<string>") -> ModelBundle:
    """Read a model from TOML ``text``; ``source`` names it in error messages."""
    if not isinstance(text, str):
        raise ModelFileError(f"{source}: expected the TOML text as a str, got {type(text).__name__}")
    return _loads_bytes(text.encode("utf-8", "surrogatepass"), source)


def _loads_bytes(raw: bytes, source: str) -> ModelBundle:
    if len(raw) > MAX_FILE_BYTES:
        raise ModelFileError(f"{source}: the file is larger than {MAX_FILE_BYTES} bytes "
                             f"({MAX_FILE_BYTES // 1024} KiB), the limit for model files")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelFileError(f"{source}: the file is not valid UTF-8 (byte {exc.start}); save it as UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ModelFileError(f"{source}: cannot read the TOML: arrays or inline tables are nested "
                             "too deeply for the reader; flatten them") from None
    except Exception as exc:  # noqa: BLE001 - tomllib lets int()'s digit limit through as ValueError
        where = _long_integer_key(text)
        if where is not None:
            raise _Loader(source, where[0]).error(where[1], f"the integer has more than 4300 digits; at most "
                                                  f"{MAX_DIGITS} are allowed", detail=where[2]) from None
        raise ModelFileError(f"{source}: cannot read the TOML ({type(exc).__name__}: {str(exc)[:120]})") from None
    return _Loader(source, data).load()


def _long_integer_key(text: str):
    """``(data, key path, detail)`` of an integer too long for ``int()``, which stops tomllib.

    Long digit runs are replaced by a marker integer and the text is parsed again; the key
    holding the marker is the one to name.  None if that does not find it.
    """
    marker = 10 ** 30 + 7
    try:
        data = tomllib.loads(re.sub(r"[0-9_]{4000,}", str(marker), text))
    except Exception:  # noqa: BLE001 - fall back to the plain message
        return None
    stack: list = [((), "", data)]
    while stack:
        path, detail, value = stack.pop()
        if type(value) is int and value == marker:
            return data, path, detail
        if isinstance(value, dict):
            stack.extend((path + (k,), "", v) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((path, f"{detail}, entry {i + 1}", v) for i, v in enumerate(value))
    return None


class _Loader:
    """Builds a :class:`ModelBundle` from parsed TOML, attributing every error to its key."""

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

    def declared_name(self, name: str, path: tuple, taken: Mapping[str, str], what: str) -> str:
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise self.error(path, f"{what} name {name!r} is not valid: use a letter followed by letters, "
                             "digits or '_'")
        if keyword.iskeyword(name):
            raise self.error(path, f"{what} name {name!r} is a Python keyword; choose another name")
        if name in _RESERVED:
            raise self.error(path, f"{what} name {name!r} is reserved (a function or constant of the "
                             "expression language); choose another name")
        if _RESERVED_RE.fullmatch(name):
            raise self.error(path, f"{what} name {name!r} is reserved for the library's own symbols; choose "
                             f"another name (reserved: {', '.join(RESERVED_NAMES)})")
        if name in taken:
            raise self.error(path, f"{what} name {name!r} is already used by {taken[name]}")
        return name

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
        from idapbc.core.symbolic import NumericBudget, numeric_value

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

    # -- parameters
    def parameters(self, table: dict | None, path: tuple, taken: dict[str, str]) -> list[Parameter]:
        out = []
        for name, spec in (table or {}).items():
            ppath = path + (name,)
            self.declared_name(name, ppath, taken, "parameter")
            if not isinstance(spec, dict):
                raise self.error(ppath, f"must be a table with at least 'value', e.g. "
                                 f"[{'.'.join(ppath)}] value = 1.0; got {_toml_type(spec)}")
            self.check_keys(spec, ppath, _PARAMETER_KEYS, required=("value",))
            value = spec["value"]
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.error(ppath + ("value",), f"must be a number, got {_toml_type(value)}")
            if isinstance(value, int):
                value = self.number(value, ppath + ("value",))
            kind = self.string(spec, ppath, "kind", "real")
            if kind not in KINDS:
                raise self.error(ppath + ("kind",), f"must be one of {', '.join(KINDS)}, got {kind!r}")
            try:
                prm = Parameter(name, value, self.string(spec, ppath, "unit", "1"),
                                self.string(spec, ppath, "description", ""),
                                self.string(spec, ppath, "source", ""), kind)
            except IDAPBCError as exc:
                raise self.error(ppath + ("value",), str(exc)) from None
            taken[name] = f"the parameter [{'.'.join(ppath)}]"
            out.append(prm)
        return out

    # -- sections
    def load(self) -> ModelBundle:
        data = self.data
        self.check_keys(data, (), _TOP_KEYS, required=("system",))
        if "version" in data and (isinstance(data["version"], bool) or data["version"] != 1):
            raise self.error(("version",), f"unsupported version {data['version']!r}; this idapbc reads version 1")
        system, taken = self.system()
        design = self.design(system, taken) if "design" in data else None
        x0, t1 = self.simulation(system)
        uncertain = self.uncertain(system)
        return ModelBundle(system.name, system, design, x0, t1, uncertain, self.source)

    def system(self) -> tuple[MechanicalSystem, dict[str, str]]:
        path = ("system",)
        sysd = self.table(self.data, (), "system", required=True)
        self.check_keys(sysd, path, _SYSTEM_KEYS, required=("name", "coordinates", "inertia", "potential",
                                                            "input"))
        name = self.string(sysd, path, "name")
        assert name is not None  # a required key (check_keys above)
        if not name.strip():
            raise self.error(path + ("name",), "must not be empty")
        coords = sysd["coordinates"]
        if not isinstance(coords, list) or not coords:
            raise self.error(path + ("coordinates",), 'must be a non-empty array of names, e.g. ["q1", "q2"]')
        if len(coords) > MAX_COORDINATES:
            raise self.error(path + ("coordinates",), f"{len(coords)} coordinates; at most {MAX_COORDINATES} "
                             "are supported")
        taken: dict[str, str] = {}
        for c in coords:
            self.declared_name(c, path + ("coordinates",), taken, "coordinate")
            taken[c] = "a coordinate"
        n = len(coords)
        momenta = _momentum_names([sp.Symbol(c) for c in coords])
        for pname in momenta:
            if pname in taken:
                raise self.error(path + ("coordinates",), f"the momentum of a coordinate is named {pname!r}, "
                                 "which is also a coordinate; rename the coordinates")
            taken[pname] = "a momentum (momenta are named after the coordinates)"
        angles = sysd.get("angles", [False] * n)
        if not isinstance(angles, list) or len(angles) != n or not all(isinstance(a, bool) for a in angles):
            raise self.error(path + ("angles",), f"must be an array of {n} booleans (true for an angle), "
                             f"one per coordinate")
        units = sysd.get("coordinate_units", [])
        if not isinstance(units, list) or (units and len(units) != n) or not all(isinstance(u, str) for u in units):
            raise self.error(path + ("coordinate_units",), f"must be an array of {n} unit strings")

        params = self.parameters(self.table(self.data, (), "parameters"), ("parameters",), taken)
        self.base_parameter_names = tuple(p.name for p in params)
        q = tuple(sp.Symbol(c, real=True) for c in coords)
        names = {c: s for c, s in zip(coords, q)}
        names.update({p.name: p.symbol for p in params})
        no_momenta = {m: "momenta may appear only in design.J2" for m in momenta}
        M = self.matrix(sysd["inertia"], path + ("inertia",), (n, n), names, unavailable=no_momenta)
        V = self.expr(sysd["potential"], path + ("potential",), names, unavailable=no_momenta)
        G_raw = sysd["input"]
        m = _columns(G_raw)
        if m is None or not 1 <= m <= n:
            raise self.error(path + ("input",), f"must be an {n}xm matrix with 1 <= m <= {n}, written as "
                             f"{n} rows, e.g. {_example(n, 1)}")
        # G may depend on q (the VTOL): MechanicalSystem checks its rank at sampled q; the paper's
        # adaptive controllers, which need a constant G (Assumption 1), refuse such a system.
        G = self.matrix(G_raw, path + ("input",), (n, m), names, unavailable=no_momenta, column_ok=True)
        try:
            system = MechanicalSystem(name, q, M, V, G, tuple(params), tuple(angles),
                                      self.string(sysd, path, "description", ""),
                                      self.string(sysd, path, "source", ""), (), tuple(units))
        except IDAPBCError as exc:
            msg = str(exc)
            key = {"M": "inertia", "G": "input", "V": "potential"}.get(msg[:1], None)
            raise self.error(path + ((key,) if key else ()), msg) from None
        try:
            system.check_inertia()
        except IDAPBCError as exc:
            raise self.error(path + ("inertia",), str(exc)) from None
        terms = self.table(sysd, path, "potential_parameters")
        if terms:
            system = self.potential_parameters(system, terms, path + ("potential_parameters",), taken)
        return system, taken

    def potential_parameters(self, system: MechanicalSystem, terms: dict, path: tuple,
                             taken: dict[str, str]) -> MechanicalSystem:
        names = {p.name: p.symbol for p in system.parameters}
        unavailable = {s.name: "a potential parameter stands for a constant term" for s in system.q}
        exprs, units, descriptions = {}, {}, {}
        for name, spec in terms.items():
            tpath = path + (name,)
            self.declared_name(name, tpath, taken, "potential parameter")
            if isinstance(spec, dict):
                self.check_keys(spec, tpath, _POTENTIAL_PARAMETER_KEYS, required=("term",))
                units[name] = self.string(spec, tpath, "unit", "1")
                descriptions[name] = self.string(spec, tpath, "description", f"potential term {spec['term']}")
                exprs[name] = self.expr(spec["term"], tpath + ("term",), names, unavailable=unavailable)
            else:
                exprs[name] = self.expr(spec, tpath, names, unavailable=unavailable)
            taken[name] = f"the potential parameter {'.'.join(tpath)}"
        try:
            return system.with_potential_parameters(exprs, units=units, descriptions=descriptions)
        except IDAPBCError as exc:
            raise self.error(path, str(exc)) from None

    def design(self, system: MechanicalSystem, taken: dict[str, str]):
        from idapbc.design.ida_pbc import IDAPBCDesign
        from idapbc.design.matching import solve_potential_matching

        path = ("design",)
        des = self.table(self.data, (), "design", required=True)  # load() calls this only when present
        self.check_keys(des, path, _DESIGN_KEYS, required=("Md", "Kv"))
        taken = dict(taken)
        params = self.parameters(self.table(des, path, "parameters"), path + ("parameters",), taken)
        n, m = system.n, system.m
        coords = [s.name for s in system.q]
        names: dict[str, sp.Expr] = {s.name: s for s in system.q}
        names.update({p.name: p.symbol for p in system.parameters})
        names.update({p.name: p.symbol for p in params})
        sizes: dict[str, tuple[int, int]] = {}
        no_momenta = {s.name: "momenta may appear only in design.J2" for s in system.p}
        # Parameters that [system.potential_parameters] removed from the model (g of m2*g*(r1+r2)).
        no_momenta.update({
            k: "it no longer appears in the model: [system.potential_parameters] replaced the terms it entered"
            for k in self.base_parameter_names if k not in system.parameter_names})
        constant_only = {c: "this quantity must be constant" for c in coords}

        subs = {p.symbol: p.value for p in system.parameters}
        subs.update({p.symbol: p.value for p in params})
        derived = []
        for dname, value in (self.table(des, path, "derived") or {}).items():
            dpath = path + ("derived", dname)
            self.declared_name(dname, dpath, taken, "derived constant")
            const_names = {k: v for k, v in names.items() if k not in coords}
            expr, sizes[dname] = self.expr(value, dpath, const_names, sizes=sizes, measure=True, unavailable={
                **no_momenta, **{c: "derived constants must be constant" for c in coords}})
            # Its value at the nominal parameters must be a float (9**999 is exact, but not one).
            self.constant(None, dpath, None, subs, expr=expr)
            names[dname] = expr
            taken[dname] = f"the derived constant design.derived.{dname}"
            derived.append((dname, expr))

        Md = self.matrix(des["Md"], path + ("Md",), (n, n), names, unavailable=no_momenta, sizes=sizes)
        const_names = {k: v for k, v in names.items() if k not in coords}
        Kv = self.matrix(des["Kv"], path + ("Kv",), (m, m), const_names, sizes=sizes, scalar_ok=True,
                         unavailable={**no_momenta, **{c: "Kv must be constant" for c in coords}})
        J2 = None
        if "J2" in des:
            J2 = self.matrix(des["J2"], path + ("J2",), (n, n), {**names, **{s.name: s for s in system.p}},
                             sizes=sizes)
        q_e = None
        if "q_e" in des:
            raw = des["q_e"]
            if not isinstance(raw, list) or len(raw) != n:
                raise self.error(path + ("q_e",), f"must be an array of {n} numbers (the target configuration)")
            q_e = tuple(self.constant(v, path + ("q_e",), const_names, subs, detail=f", entry {i + 1}",
                                      unavailable={**no_momenta, **constant_only}) for i, v in enumerate(raw))

        box = self.box(des.get("box"), path + ("box",), n) if "box" in des else ()

        has_vd, has_solve = "Vd" in des, "potential" in des
        if has_vd == has_solve:
            raise self.error(path, "give exactly one of design.Vd (the desired potential) or a "
                             "[design.potential] table with solve = true (solve the matching equation)")
        if has_vd:
            Vd = self.expr(des["Vd"], path + ("Vd",), names, unavailable=no_momenta, sizes=sizes)
        else:
            Vd = self.solved_potential(system, Md, des, names, sizes, no_momenta, solve_potential_matching)

        printed = []
        for pname, value in (self.table(des, path, "printed") or {}).items():
            value = self.number(value, path + ("printed", pname), "a finite number (the printed value)")
            printed.append((pname, float(value)))
        name = self.string(des, path, "name", f"IDA-PBC design for {system.name} ({self.source})")
        numeric = self.table(des, path, "numeric")
        try:
            if numeric is not None:  # fitted Md/Vd (design.acosta_numeric): matching checked on a grid only
                from idapbc.design.acosta_numeric import NumericDesign

                self.check_keys(numeric, path + ("numeric",), ("tolerance", "note"), required=("tolerance",))
                if not box:
                    raise self.error(path + ("numeric",), "a numeric design needs design.box (where its fits hold)")
                tol = float(self.number(numeric["tolerance"], path + ("numeric", "tolerance")))
                return NumericDesign(system, Md, Vd, Kv, J2, q_e or (), tuple(params), tuple(derived),
                                     tuple(printed), name=name, box=box, tolerance=tol)
            if box:  # a local design (Md(q) of design.acosta): checked and sampled on its box
                from idapbc.design.acosta import BoxedDesign

                return BoxedDesign(system, Md, Vd, Kv, J2, q_e or (), tuple(params), tuple(derived),
                                   tuple(printed), name=name, box=box)
            return IDAPBCDesign(system, Md, Vd, Kv, J2, q_e or (), tuple(params), tuple(derived), tuple(printed),
                                name=name)
        except IDAPBCError as exc:
            raise self.error(path, str(exc)) from None

    def box(self, raw, path: tuple, n: int) -> tuple:
        """``design.box``: n pairs [lo, hi] of numbers, the coordinate range the design claims."""
        if not isinstance(raw, list) or len(raw) != n or not all(isinstance(b, list) and len(b) == 2 for b in raw):
            raise self.error(path, f"must be an array of {n} [lo, hi] pairs of numbers (the coordinate range on "
                             "which the design holds), e.g. [[-1.2, 1.2], [-2, 2]]")
        out = []
        for i, (lo, hi) in enumerate(raw):
            lo, hi = (float(self.number(v, path, detail=f", pair {i + 1}")) for v in (lo, hi))
            if not lo < hi:
                raise self.error(path, f"pair {i + 1} is [{lo:g}, {hi:g}]; need lo < hi")
            out.append((lo, hi))
        return tuple(out)

    def solved_potential(self, system, Md, des, names, sizes, no_momenta, solve):
        path = ("design", "potential")
        pot = self.table(des, ("design",), "potential", required=True)  # called only when present
        self.check_keys(pot, path, _SOLVE_KEYS, required=("solve",))
        if pot["solve"] is not True:
            raise self.error(path + ("solve",), "must be true; to give Vd yourself, remove [design.potential] "
                             "and set design.Vd")
        var = self.string(pot, path, "variable", "z")
        if not _NAME_RE.match(var) or var in names or var in _RESERVED or keyword.iskeyword(var):
            raise self.error(path + ("variable",), f"{var!r} cannot name the homogeneous argument: it must be a "
                             "fresh name, not a coordinate, parameter, function or keyword")
        try:
            sol = solve(system, Md)
        except IDAPBCError as exc:
            raise self.error(path, f"cannot solve the potential-energy matching equation: {exc}; give "
                             "design.Vd instead") from None
        if len(sol.homogeneous) != 1:
            raise self.error(path, f"the homogeneous solution has {len(sol.homogeneous)} arguments; "
                             "[design.potential] handles one (underactuation degree one); give design.Vd")
        zsym = sp.Dummy(var, real=True)
        phi_names = {k: v for k, v in names.items() if k not in {s.name for s in system.q}}
        phi_names[var] = zsym
        unavailable = {**no_momenta, **{s.name: f"the free part of Vd depends on the coordinates only through "
                                                f"{var} = {sol.homogeneous[0]}" for s in system.q}}
        phi = self.expr(pot.get("homogeneous", 0), path + ("homogeneous",), phi_names, sizes=sizes,
                        unavailable=unavailable)
        return sol.particular + phi.xreplace({zsym: sol.homogeneous[0]})

    def simulation(self, system: MechanicalSystem):
        path = ("simulation",)
        sim = self.table(self.data, (), "simulation")
        if sim is None:
            return None, None
        self.check_keys(sim, path, _SIMULATION_KEYS)
        names = {p.name: p.symbol for p in system.parameters}
        subs = system.nominal_subs()
        unavailable = {s.name: "x0 must be numbers" for s in system.x}
        x0 = None
        if "x0" in sim:
            raw = sim["x0"]
            if not isinstance(raw, list) or len(raw) != 2 * system.n:
                raise self.error(path + ("x0",), f"must be an array of {2 * system.n} numbers: "
                                 f"{', '.join(s.name for s in system.x)}")
            x0 = tuple(self.constant(v, path + ("x0",), names, subs, unavailable=unavailable,
                                     detail=f", entry {i + 1}") for i, v in enumerate(raw))
        t1 = None
        if "t1" in sim:
            t1 = self.number(sim["t1"], path + ("t1",), "a finite number > 0 (the final time)")
            if t1 <= 0 or not math.isfinite(float(t1)):
                raise self.error(path + ("t1",), f"must be a finite number > 0 (the final time), got {t1!r}")
            t1 = float(t1)
        return x0, t1

    def uncertain(self, system: MechanicalSystem) -> tuple:
        path = ("uncertain",)
        unc = self.table(self.data, (), "uncertain")
        if unc is None:
            return ()
        self.check_keys(unc, path, _UNCERTAIN_KEYS)
        names = unc.get("potential", [])
        if not isinstance(names, list) or not all(isinstance(v, str) for v in names):
            raise self.error(path + ("potential",), 'must be an array of parameter names, e.g. ["theta"]')
        in_V = {s.name for s in system.V.free_symbols}
        for name in names:
            if name not in system.parameter_names:
                raise self.error(path + ("potential",), f"{name!r} is not a parameter of the system; known: "
                                 f"{', '.join(system.parameter_names)}")
            if name not in in_V:
                raise self.error(path + ("potential",), f"{name!r} does not appear in the potential V = "
                                 f"{system.V}")
        if len(set(names)) != len(names):
            raise self.error(path + ("potential",), "lists a parameter twice")
        return tuple(names)


def _columns(value) -> int | None:
    """Number of columns of a matrix written as rows (a flat list is one column)."""
    if not isinstance(value, list) or not value:
        return None
    if all(not isinstance(v, list) for v in value):
        return 1
    if all(isinstance(v, list) for v in value):
        return len(value[0])
    return None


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
