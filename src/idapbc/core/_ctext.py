"""What may reach generated C: checked identifiers, numbers and escaped comments, nothing else.

Every code generator (the C engine's closed loop, the exported controller, the compiled law
extension) prints through these functions, so text from a model file, a scenario or the
environment can never become code:

* :func:`comment` turns any text into comment lines that cannot close the comment or splice
  lines (no ``*``, ``\\`` or ``?``, the trigraph prefix; non-ASCII as ``<U+XXXX>``);
* :func:`identifier` accepts only ``[A-Za-z_][A-Za-z0-9_]*`` names that are not C keywords;
* :func:`expression` prints a SymPy expression with integers beyond 2**53 and huge rationals
  turned into doubles first (no integer-literal overflow), then checks every token of the text
  against what an arithmetic expression may contain.
"""

from __future__ import annotations

import math
import re

from idapbc.errors import CodegenError

#: C keywords and the names <math.h> or the generated code itself define (never a parameter name).
C_RESERVED = frozenset("""
auto break case char const continue default do double else enum extern float for goto if inline int long
register restrict return short signed sizeof static struct switch typedef union unsigned void volatile while
_Bool _Complex _Imaginary main
""".split())

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,62}\Z")

# sympy.ccode prints sqrt(2), pi... as M_SQRT2, M_PI..., which strict C99 <math.h> does not define.
MATH_CONSTANTS = (
    ("M_E", 2.718281828459045), ("M_LOG2E", 1.4426950408889634), ("M_LOG10E", 0.4342944819032518),
    ("M_LN2", 0.6931471805599453), ("M_LN10", 2.302585092994046), ("M_PI", 3.141592653589793),
    ("M_PI_2", 1.5707963267948966), ("M_PI_4", 0.7853981633974483), ("M_1_PI", 0.3183098861837907),
    ("M_2_PI", 0.6366197723675814), ("M_2_SQRTPI", 1.1283791670955126), ("M_SQRT2", 1.4142135623730951),
    ("M_SQRT1_2", 0.7071067811865476))


def math_constant_lines() -> list[str]:
    """``#ifndef M_X / #define M_X value / #endif`` for every constant sympy.ccode may print."""
    return [f"#ifndef {name}\n#define {name} {value!r}\n#endif" for name, value in MATH_CONSTANTS]


#: Functions an expression may call (what sympy.ccode prints for the supported elementary functions).
MATH_FUNCTIONS = frozenset("""
sin cos tan exp log fabs atan atan2 sinh cosh tanh asin acos asinh acosh atanh sqrt cbrt pow fmax fmin floor ceil
copysign hypot exp2 log2 log10 log1p expm1 fmod tgamma lgamma erf erfc trunc exp10 round
""".split())

_SAFE_COMMENT = set("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789 _.,:;=+-()[]{}<>^'\"#!%&|~@$/")


def comment_line(text: str) -> str:
    """``text`` as one safe comment line: characters that could end a C comment, splice lines or
    form a trigraph are written as ``<U+XXXX>``, and so is everything outside printable ASCII."""
    # without "*" no comment can close; without "\\" (or "??/") no line can splice
    return "".join(ch if ch in _SAFE_COMMENT else f"<U+{ord(ch):04X}>" for ch in str(text))


def comment(text: str, prefix: str = " * ") -> str:
    """Block-comment body lines for ``text`` (each line escaped by :func:`comment_line`)."""
    return "\n".join(prefix + comment_line(line) for line in str(text).splitlines() or [""])


def identifier(name: str, what: str = "identifier") -> str:
    """``name`` if it is a plain C identifier that is not reserved; a :class:`CodegenError` otherwise."""
    if not isinstance(name, str) or not _IDENT.match(name) or name in C_RESERVED or name in MATH_FUNCTIONS \
            or name.startswith("M_"):
        raise CodegenError(f"{what} {name!r} is not a usable C identifier: use letters, digits and '_' only, "
                           "starting with a letter")
    return name


def _exact_double(value):
    import sympy as sp

    try:
        f = float(value)
    except OverflowError:
        f = math.inf
    if not math.isfinite(f):
        raise CodegenError(f"the number {str(value)[:40]} does not fit a double; rescale the model")
    return sp.Float(f, 17)


def numeric_atoms(expr):
    """``expr`` with every integer beyond 2**53 and every rational with such a numerator or
    denominator replaced by the nearest double (exponents of powers kept exact when small)."""
    import sympy as sp

    big = 2 ** 53
    repl = {}
    for a in expr.atoms(sp.Rational):
        if isinstance(a, sp.Integer):
            if abs(int(a)) > big:
                repl[a] = _exact_double(a)
        elif abs(int(a.p)) > big or abs(int(a.q)) > big:
            repl[a] = _exact_double(a)
    for a in expr.atoms(sp.Float):
        _exact_double(a)  # a Float beyond double range is refused
    return expr.xreplace(repl) if repl else expr


_TOKEN = re.compile(r"\s*(?:(?P<num>(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?)|(?P<name>[A-Za-z_][A-Za-z0-9_]*)"
                    r"|(?P<op>[-+*/(),\[\]<>=!?:&|]))")


def check_expression(text: str, names: frozenset | set) -> str:
    """``text`` if every token is a number, an operator, a math function or constant, or one of
    ``names`` (the generator's own variables); a :class:`CodegenError` otherwise."""
    pos = 0
    allowed = set(names) | MATH_FUNCTIONS | {c for c, _ in MATH_CONSTANTS} | {"INFINITY", "NAN", "HUGE_VAL"}
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None or m.end() == pos:
            if text[pos:].strip() == "":
                break
            raise CodegenError(f"generated C contains an unexpected character {text[pos]!r}; refusing to compile it")
        name = m.group("name")
        if name is not None and name not in allowed:
            raise CodegenError(f"generated C refers to {name!r}, which is not a generated variable; refusing to "
                               "compile it")
        pos = m.end()
    return text


def expression(expr, names: frozenset | set) -> str:
    """C99 text of ``expr`` (:func:`numeric_atoms` first), checked by :func:`check_expression`."""
    import sympy as sp

    text = sp.ccode(numeric_atoms(sp.sympify(expr)), standard="c99")
    return check_expression(text, names)


def finite_double(value) -> float:
    """``value`` as a finite double (a :class:`CodegenError` beyond double range)."""
    return float(_exact_double(value))


def number(value) -> str:
    """A double literal for ``value`` (finite), round-tripping exactly."""
    text = repr(finite_double(value))
    return text if any(ch in text for ch in ".e") else text + ".0"
