"""Verification reports: each check carries its symbolic and numerical evidence."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
import sympy as sp

from idapbc.core.lambdify import numpy_function
from idapbc.core.symbolic import as_expr
from idapbc.core.zerotest import simplify_residual
from idapbc.errors import DesignError


@dataclass(frozen=True)
class Check:
    """One verified property.

    ``symbolic`` is the simplified symbolic residual as text ("0 (exact)" when it vanishes),
    ``numeric_worst`` the largest absolute residual over sampled states, ``numeric_scale``
    the size of the terms it is compared to and ``worst_state`` where it occurs.
    """

    name: str
    equation: str
    passed: bool
    symbolic: str | None = None
    symbolic_zero: bool | None = None
    numeric_worst: float | None = None
    numeric_scale: float | None = None
    worst_state: dict | None = None
    detail: str = ""

    def line(self) -> str:
        status = "ok  " if self.passed else "FAIL"
        parts = [f"[{status}] {self.name} ({self.equation})"]
        if self.symbolic is not None:
            sym = self.symbolic if len(self.symbolic) < 160 else self.symbolic[:157] + "..."
            parts.append(f"symbolic: {sym}")
        if self.numeric_worst is not None:
            parts.append(f"numeric worst |r| = {self.numeric_worst:.3g} (scale {self.numeric_scale:.3g})")
        if self.detail:
            parts.append(self.detail)
        return "; ".join(parts)


@dataclass(frozen=True)
class VerificationReport:
    subject: str
    checks: tuple

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    def check(self, name: str) -> Check:
        for c in self.checks:
            if c.name == name:
                return c
        raise KeyError(name)

    def format(self) -> str:
        return "\n".join([f"verification of {self.subject}: {'PASSED' if self.passed else 'FAILED'}"]
                         + ["  " + c.line() for c in self.checks])

    def to_dict(self) -> dict:
        return {"subject": self.subject, "passed": self.passed,
                "checks": [_jsonable(asdict(c)) for c in self.checks]}

    def raise_if_failed(self, error: type[DesignError] = DesignError) -> VerificationReport:
        bad = self.failures()
        if bad:
            raise error(f"{self.subject} failed verification: " + "; ".join(c.line() for c in bad))
        return self


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    return obj


def residual_check(name: str, equation: str, lhs, rhs, *, coords: Sequence[sp.Symbol],
                   args: Sequence[Sequence[sp.Symbol]], samples: np.ndarray, subs: dict,
                   arg_names: Sequence[str], tol: float = 1e-9, symbolic: bool = True) -> Check:
    """Check ``lhs == rhs`` symbolically (exact zero test) and at sampled states.

    ``args``/``samples``: the symbol groups the residual depends on (after substituting
    the numeric ``subs``) and an array of sample points (one row per point, the groups
    concatenated).  Passes when the numerical residual is below ``tol`` times the term
    scale and, unless ``symbolic=False``, the symbolic residual simplifies to zero.
    """
    diff = lhs - rhs
    sym_text, sym_zero = None, None
    if symbolic:
        entries = list(diff) if isinstance(diff, sp.MatrixBase) else [diff]
        tests = [simplify_residual(e, coords) for e in entries]
        sym_zero = all(t.zero for t in tests)
        if sym_zero:
            # The weakest evidence is reported: a numeric certificate says "not proven".
            weakest = ([t for t in tests if t.numeric] or [t for t in tests if not t.exact] or tests[:1])
            sym_text = "0 (exact)" if all(t.exact for t in tests) else weakest[0].describe()
        else:
            sym_text = "; ".join(str(t.residual) for t in tests if not t.zero)
    sizes = [len(a) for a in args]
    splits = np.cumsum(sizes)[:-1]
    groups = np.split(samples, splits, axis=1)

    def evaluate(expr):
        f = numpy_function(args, sp.Matrix(expr).subs(subs) if isinstance(expr, sp.MatrixBase) else
                           as_expr(expr, name).subs(subs))
        return np.asarray(f(*groups), dtype=float).reshape(samples.shape[0], -1)

    L, R = evaluate(lhs), evaluate(rhs)
    if L.shape[1] == 0:  # nothing to match (e.g. fully actuated: G_perp is empty)
        return Check(name, equation, sym_zero is not False, sym_text or "0 (empty)", True, 0.0, 0.0, None,
                     "no equations (empty)")
    res = np.abs(L - R).max(axis=1)
    scale = float(max(np.abs(L).max(), np.abs(R).max(), 1e-300))
    worst = int(np.nanargmax(np.where(np.isfinite(res), res, np.inf)))
    worst_val = float(res[worst])
    state = {n: float(v) for n, v in zip(arg_names, samples[worst])}
    numeric_ok = bool(np.all(np.isfinite(res)) and worst_val <= tol * max(scale, 1.0))
    # A symbolic residual that does not vanish fails even if the samples miss it.
    passed = numeric_ok and (sym_zero is not False)
    return Check(name, equation, passed, sym_text, sym_zero, worst_val, scale, state)


def property_check(name: str, equation: str, passed: bool, detail: str, **kw) -> Check:
    return Check(name, equation, bool(passed), detail=detail, **kw)
