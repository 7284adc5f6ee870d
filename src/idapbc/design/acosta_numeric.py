"""Numeric fallback of the acosta2005 synthesis (:mod:`idapbc.design.acosta`): the pieces that are
not symbolic.

When ``sympy.dsolve`` finds no closed form for the kinetic-energy ODE of the construction (or runs
past :data:`DSOLVE_TIMEOUT_S`, or ``--ode numeric`` asks for it), the ODE ``h' = c(q_r) h``,
``h(q_e) = 1`` (linear and homogeneous in n_r = n_r(q_e) h) is integrated with
``scipy.integrate.solve_ivp`` (DOP853, dense output) on the declared box, together with the
particular potential ``W' = dV/dq_r / (n_r / kappa)``.  The design itself carries
``G = log h`` and ``W`` as Chebyshev series of their integrands integrated term by term
(:func:`fit_integral`; U = int u dq_r too where SymPy has no antiderivative): their derivatives are
the fitted integrands exactly, and solve_ivp's solution is the cross-check (its gap is reported).
They are ordinary expressions a model file can hold.

**What that costs.**  The fits solve the equations only up to their error, so the matching
equations hold up to a small residual, not exactly: a :class:`NumericDesign` checks them on a grid
of states over its box against its declared relative :attr:`NumericDesign.tolerance` and labels
the result "numeric, not a proof".  The fits (and J2) are made at the nominal parameter values: the
design matches the model at those values only (``verify(overrides=...)`` at other values fails).
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
import sympy as sp

from idapbc.core.symbolic import Matrix
from idapbc.design.boxed import BoxedDesign
from idapbc.design.verification import VerificationReport, residual_check

#: Wall-clock budget of ``sympy.dsolve`` on the KE ODE before the numeric path is taken (main thread only).
DSOLVE_TIMEOUT_S = 30.0
#: Target relative max error of each polynomial fit on its box.
FIT_TOL = 1e-11
#: Highest polynomial degree tried.
MAX_DEGREE = 60
#: Declared relative tolerance of the matching residuals of a numeric design (checked on a grid).
TOLERANCE = 1e-6
#: Grid of the numeric residual check: points per coordinate (states: grid x random momenta).
GRID_POINTS = 25

LABEL = "numeric, not a proof"


class _Timeout(BaseException):  # BaseException: SymPy's ``except Exception`` blocks must not swallow it
    pass


@contextmanager
def time_budget(seconds: float):
    """Raise :class:`TimeoutError` after ``seconds`` (SIGALRM; a no-op outside the main thread,
    where signals cannot be used: there the call runs to its end)."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return

    def fire(signum, frame):
        raise _Timeout

    old = signal.signal(signal.SIGALRM, fire)
    # Repeats every 0.2 s until cancelled: a raise inside a callback Python ignores (a GC callback of
    # JAX, a __del__) would otherwise leave the call unbounded.
    signal.setitimer(signal.ITIMER_REAL, seconds, 0.2)
    try:
        yield
    except _Timeout:
        raise TimeoutError(f"ran past {seconds:g} s") from None
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


#: Relative widening of a fit's interval beyond the box: the Chebyshev variable stays inside
#: (-1, 1) on the closed box, where acos and its derivative are finite.
WIDEN = 1e-6


@dataclass(frozen=True)
class Fit:
    """A Chebyshev series ``sum c_k T_k(x)``, ``T_k(x) = cos(k acos x)``, ``x = (q - mid) / half``,
    replacing a numerically integrated function on [lo, hi] (``half`` is WIDEN wider than the
    box): ``expr`` (SymPy, Float coefficients), its degree, and the measured max error of its
    derivative relative to max |integrand| on a 2001-point grid (:func:`fit_integral`).
    Chebyshev rather than powers of q: converted to powers, a degree-30 interpolant loses most
    of its digits to cancellation."""

    name: str
    expr: sp.Expr
    degree: int
    lo: float
    hi: float
    max_rel_error: float

    def as_dict(self) -> dict:
        return {"name": self.name, "degree": self.degree, "interval": [self.lo, self.hi],
                "max_rel_fit_error": self.max_rel_error,
                "method": "Chebyshev interpolation of the integrand, integrated term by term, written as sum c_k cos(k acos x)"}


def _f(v: float) -> sp.Float:
    return sp.Float(repr(float(v)), 17)


def fit_integral(name: str, integrand: Callable[[np.ndarray], np.ndarray], lo: float, hi: float,
                 var: sp.Symbol, q0: float) -> Fit:
    """``F(q) = int_{q0}^{q} integrand``: the integrand interpolated by a Chebyshev series (the
    lowest even degree up to :data:`MAX_DEGREE` whose error reaches :data:`FIT_TOL`, else the most
    accurate) and integrated term by term, so that F' is the fitted integrand exactly: the
    matching residuals are the integrand's fit error (``max_rel_error``), not a differentiated
    fit's.  ``expr`` is F written as ``sum c_k cos(k acos x)``."""
    from numpy.polynomial import Chebyshev

    mid, half = (lo + hi) / 2, (hi - lo) / 2 * (1 + WIDEN)
    grid = np.linspace(lo, hi, 2001)
    ref = np.asarray(integrand(grid), dtype=float)
    size = max(float(np.abs(ref).max()), 1e-300)
    best = None
    for deg in range(4, MAX_DEGREE + 1, 2):
        cheb = Chebyshev.interpolate(integrand, deg, domain=[mid - half, mid + half])
        err = float(np.abs(cheb(grid) - ref).max()) / size
        if best is None or err < best[0]:
            best = (err, deg, cheb)
        if err <= FIT_TOL:
            break
    assert best is not None  # the loop runs at least once (4 <= MAX_DEGREE)
    err, deg, cheb = best
    F = cheb.integ(lbnd=q0)
    x = (var - _f(mid)) / _f(half)
    expr = sp.Add(*[_f(float(c)) * (1 if k == 0 else x if k == 1 else sp.cos(k * sp.acos(x)))
                    for k, c in enumerate(F.coef) if c != 0])
    # the written expression's derivative against the integrand (rounding of the coefficients included)
    with np.errstate(all="ignore"):
        d = np.broadcast_to(np.asarray(sp.lambdify(var, sp.diff(expr, var), "numpy")(grid), dtype=float), grid.shape)
    err = max(err, float(np.abs(d - ref).max()) / size)
    return Fit(name, expr, int(deg + 1), float(lo), float(hi), err)


@dataclass(frozen=True)
class NumericDesign(BoxedDesign):
    """A :class:`BoxedDesign` whose Md and Vd contain Chebyshev fits of numeric solutions
    (module docstring).  :meth:`verify` checks the matching equations on a grid of states over
    the box, relative residual <= ``tolerance``, and says "numeric, not a proof"."""

    tolerance: float = TOLERANCE
    fits: tuple = ()

    def __post_init__(self):
        super().__post_init__()
        from idapbc.errors import DesignError

        if not self.box:
            raise DesignError("a numeric design needs its box (where its fits hold)")
        tol = float(self.tolerance)
        if not (np.isfinite(tol) and 0 < tol < 1):
            raise DesignError(f"numeric design tolerance must be in (0, 1), got {self.tolerance!r}")
        object.__setattr__(self, "tolerance", tol)

    @cached_property
    def Md_inv(self) -> Matrix:
        """adj(Md) / det(Md), not simplified (Matrix.inv() of polynomial entries is slow)."""
        Md = self.Md
        if Md.shape != (2, 2):
            return Matrix(Md.adjugate() / Md.det())
        det = Md[0, 0] * Md[1, 1] - Md[0, 1] * Md[1, 0]
        return Matrix([[Md[1, 1] / det, -Md[0, 1] / det], [-Md[1, 0] / det, Md[0, 0] / det]])

    def grid_states(self, seed: int = 0, p_scale: float = 2.0) -> np.ndarray:
        """GRID_POINTS per coordinate over the box (ends excluded), each with random momenta."""
        lo, hi = self.coordinate_box()
        axes = [np.linspace(a, b, GRID_POINTS + 2)[1:-1] for a, b in zip(lo, hi)]
        Q = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))
        P = np.random.default_rng(seed + 7).uniform(-p_scale, p_scale, Q.shape)
        return np.hstack([Q, P])

    def verify(self, *, samples: int = 200, seed: int = 0, symbolic: bool = True, overrides=None):
        """:meth:`IDAPBCDesign.verify` with the matching equations checked numerically only: on
        :meth:`grid_states` plus the random samples, relative to ``tolerance`` (``symbolic`` is
        ignored for them: the residual is the fits' error, not zero)."""
        base = super().verify(samples=samples, seed=seed, symbolic=False, overrides=overrides)
        s = self.system
        X = np.vstack([self.grid_states(seed), self.sample_states(samples, seed)])
        sub = self.subs(overrides)
        names = [v.name for v in s.x]
        p = Matrix(s.p)
        from idapbc.core.symbolic import gradient

        ke = gradient((p.T * s.Minv * p)[0, 0], s.q)
        ked = gradient((p.T * self.Md_inv * p)[0, 0], s.q)
        pairs = {"kinetic-energy matching": (s.G_perp * ke,
                                             s.G_perp * (self.Md * s.Minv * ked - 2 * self.J2 * self.Md_inv * p)),  # type: ignore[operator]
                 "potential-energy matching": (s.G_perp * s.grad_V, s.G_perp * self.Md * s.Minv * self.grad_Vd)}
        checks = []
        for c in base.checks:
            if c.name in pairs:
                lhs, rhs = pairs[c.name]
                g = residual_check(c.name, c.equation, lhs, rhs, coords=s.q, args=[s.q, s.p], samples=X, subs=sub,
                                   arg_names=names, tol=self.tolerance, symbolic=False)
                rel = (g.numeric_worst or 0.0) / max(g.numeric_scale or 0.0, 1.0)
                c = replace(g, symbolic=f"not zero: {LABEL} (Md, Vd contain Chebyshev fits)", symbolic_zero=None,
                            detail=f"{LABEL}: max |residual| {g.numeric_worst:.3g} = {rel:.3g} x max(scale, 1) "
                                   f"over {len(X)} states ({GRID_POINTS}^{s.n} grid on the box + {samples} "
                                   f"random), tolerance {self.tolerance:g}")
            checks.append(c)
        return VerificationReport(self.name + f" [{LABEL}]", tuple(checks))
