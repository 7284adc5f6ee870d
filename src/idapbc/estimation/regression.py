"""Linear regression ``y = phi^T vartheta`` of the plant's momentum equation, free of accelerations.

Plant (eq. 12-13, sign conventions of ``MechanicalSystem.vector_field``):

    p' = -grad_q K(q, p) - grad V(q) - G diag(r) G^T M^-1 p + G u,   grad V = grad V0 + F(q) theta

with F from the potential (eq. 33, as ``linear_parametrisation`` finds it).  Writing
``G diag(r) G^T M^-1 p = G diag(G^T M^-1 p) r = Psi2(q, p) r`` (docs/adaptive-friction.md),

    p' = a(q, p, u) + Phi(q, p) vartheta,   a = -grad_q K - grad V0 + G u,   Phi = [-Psi2 | -F]

with ``vartheta = (r, theta)`` (n equations, l unknowns).  p' is not measured.  Filtering every
term by the stable LTI filter ``H(s) = lambda / (s + lambda)`` and using ``H[p'] = lambda (p - H[p])``
(exact when the filter of p starts at p(0)) gives the acceleration-free regression

    y := lambda (p - p_f) - a_f = Phi_f vartheta,     p_f = H[p],  a_f = H[a],  Phi_f = H[Phi]

where ``Phi_f`` is n x nt, i.e. the regressor of the text is ``phi = Phi_f^T`` (nt x n).  Along any
trajectory the residual ``eps = y - Phi_f vartheta`` obeys ``eps' = -lambda eps`` (derived in
docs/estimation.md and checked symbolically by :meth:`FilteredRegression.residual_dynamics`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import sympy as sp

from ..errors import GainError, ParameterError, ParametrisationError
from ..symbolic import Matrix, gradient, simplify_residual
from ..systems.mechanical import MechanicalSystem
from ..systems.plant import Plant, friction_parameters


@dataclass(frozen=True, eq=False)
class Regression:
    """``p' = a(q, p, u) + Phi(q, p) vartheta`` for the unknowns ``vartheta`` (symbols)."""

    system: MechanicalSystem
    theta: tuple  # symbols of the unknowns, friction first
    kinds: tuple  # "friction" or "potential" per unknown
    a: Matrix  # n x 1, in q, p and the input symbols u
    Phi: Matrix  # n x nt, in q, p
    u_symbols: tuple

    @property
    def names(self) -> tuple:
        return tuple(t.name for t in self.theta)

    @property
    def n_theta(self) -> int:
        return len(self.theta)

    def plant_residual(self) -> Matrix:
        """``p'_plant - (a + Phi vartheta)`` with the plant's own field (must vanish identically)."""
        s = self.system
        plant = Plant.of(s)
        pdot = Matrix(plant.field[s.n:, :])
        pdot = pdot.xreplace(self.absent_friction()).xreplace(dict(zip(plant.u_symbols, self.u_symbols)))
        return Matrix(pdot - self.a - self.Phi * Matrix(self.theta))

    def absent_friction(self) -> dict:
        """Friction the regression assumes zero: joint friction, and matched friction unless estimated."""
        matched, joint = friction_parameters(self.system)
        return {pr.symbol: 0 for pr in matched + joint if pr.symbol not in self.theta}

    def verify(self) -> bool:
        """Symbolic check that the regression is the plant's momentum equation (raises if not)."""
        for entry in self.plant_residual():
            test = simplify_residual(entry, self.system.q)
            if not test.zero:  # pragma: no cover - would be a derivation error
                raise ParametrisationError(f"the regression does not match the plant: residual {test.residual}")
        return True


def build_regression(system: MechanicalSystem, *, friction: bool = False,
                     potential: Sequence[str] = ()) -> Regression:
    """The regression of ``system``'s momentum equation in the matched friction r (if
    ``friction``) and the potential parameters ``potential`` (which must enter V linearly and
    not appear in M).  Raises :class:`ParametrisationError` / :class:`ParameterError` otherwise."""
    s = system
    if not friction and not potential:
        raise ParametrisationError("name at least one unknown: friction=True and/or potential=[names]")
    theta, kinds, cols = [], [], []
    u = tuple(sp.Symbol(f"u{i + 1}", real=True) for i in range(s.m))
    qdot = s.grad_p_H
    if friction:
        matched, _ = friction_parameters(s)
        v = s.G.T * qdot
        for j, prm in enumerate(matched):
            theta.append(prm.symbol)
            kinds.append("friction")
            cols.append(-s.G[:, j] * v[j])
    pot = []
    for name in potential:
        if name not in s.parameter_names:
            raise ParameterError(f"{s.name} has no parameter {name!r}; known: {', '.join(s.parameter_names)}")
        t = s.symbol(name)
        if s.M.has(t):
            raise ParametrisationError(f"{name} appears in the inertia matrix; only potential parameters can be "
                                       "estimated here (MechanicalSystem.with_potential_parameters)")
        pot.append(t)
    grad_V = gradient(s.V, s.q)
    for t in pot:
        for other in pot:
            for entry in grad_V:
                if not simplify_residual(sp.diff(entry, t, other), s.q).zero:
                    raise ParametrisationError(f"grad V is not linear in {t} (eq. 33): d^2/d{t}d{other} of "
                                               f"{entry} is not zero")
        theta.append(t)
        kinds.append("potential")
        cols.append(-sp.diff(grad_V, t))
    grad_V0 = Matrix(grad_V.subs({t: 0 for t in pot}))
    a = Matrix(-s.grad_kinetic_q - grad_V0 + s.G * Matrix(u))
    Phi = Matrix.hstack(*cols)
    return Regression(s, tuple(theta), tuple(kinds), a, Matrix(Phi), u)


def _positive(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise GainError(f"{name} must be a number > 0, got {value!r}") from None
    if not (v > 0 and v < float("inf")):
        raise GainError(f"{name} must be a finite number > 0, got {value!r}")
    return v


@dataclass(frozen=True, eq=False)
class FilteredRegression:
    """The filtered, acceleration-free regression ``y = Phi_f vartheta`` (module docstring).

    States (in this order): ``p_f`` (n), ``a_f`` (n), ``Phi_f`` (n x nt, row-major).
    """

    regression: Regression
    lam: float = 5.0
    prefix: str = ""

    def __post_init__(self):
        object.__setattr__(self, "lam", _positive("lam (filter bandwidth lambda)", self.lam))

    @property
    def system(self):
        return self.regression.system

    @cached_property
    def p_f(self) -> Matrix:
        return Matrix([sp.Symbol(f"{self.prefix}pf_{p.name}", real=True) for p in self.system.p])

    @cached_property
    def a_f(self) -> Matrix:
        return Matrix([sp.Symbol(f"{self.prefix}af_{i + 1}", real=True) for i in range(self.system.n)])

    @cached_property
    def Phi_f(self) -> Matrix:
        n, nt = self.system.n, self.regression.n_theta
        return Matrix(n, nt, [sp.Symbol(f"{self.prefix}phif_{i + 1}_{j + 1}", real=True)
                             for i in range(n) for j in range(nt)])

    @cached_property
    def states(self) -> tuple:
        return tuple(self.p_f) + tuple(self.a_f) + tuple(self.Phi_f)

    @cached_property
    def y(self) -> Matrix:
        """``lambda (p - p_f) - a_f`` (n x 1), with the measured p (see :meth:`rates`)."""
        return Matrix(self.lam * (Matrix(self.system.p) - self.p_f) - self.a_f)

    @property
    def phi(self) -> Matrix:
        """The regressor ``phi = Phi_f^T`` (l x n): ``y = phi^T vartheta``."""
        return Matrix(self.Phi_f.T)

    def rates(self, u: Matrix, q_meas: Matrix | None = None, p_meas: Matrix | None = None) -> Matrix:
        """Filter rates driven by the applied input ``u`` and the measured q, p (default the
        true ones; with measurement noise, ``q + n_q``, ``p + n_p``)."""
        s, r = self.system, self.regression
        q_m = Matrix(s.q) if q_meas is None else q_meas
        p_m = Matrix(s.p) if p_meas is None else p_meas
        meas = dict(zip(s.q, q_m)) | dict(zip(s.p, p_m))
        a = r.a.xreplace(dict(zip(r.u_symbols, u))).xreplace(meas)
        Phi = r.Phi.xreplace(meas)
        lam = self.lam
        dp = lam * (p_m - self.p_f)
        da = lam * (a - self.a_f)
        dPhi = lam * (Phi - self.Phi_f)
        return Matrix.vstack(Matrix(dp), Matrix(da), Matrix(list(dPhi)))

    def y_measured(self, p_meas: Matrix) -> Matrix:
        return Matrix(self.lam * (p_meas - self.p_f) - self.a_f)

    def residual_dynamics(self, u: Sequence[sp.Expr] | None = None) -> Matrix:
        """``eps' + lambda eps`` along the plant with friction/potential parameters symbolic and no
        noise, ``eps = y - Phi_f vartheta``: must vanish identically (acceleration-free claim)."""
        s, r = self.system, self.regression
        u = Matrix(list(r.u_symbols) if u is None else list(u))
        plant = Plant.of(s)
        field = plant.field.xreplace(r.absent_friction()).xreplace(dict(zip(plant.u_symbols, u)))
        rates = self.rates(u)
        xs = list(s.x) + list(self.states)
        xdot = list(field) + list(rates)
        eps = Matrix(self.y - self.Phi_f * Matrix(r.theta))
        deps = Matrix([sum(sp.diff(e, v) * d for v, d in zip(xs, xdot)) for e in eps])
        return Matrix(deps + self.lam * eps)

    def consistent_state(self, q0, p0) -> list:
        """Filter state at t0 for which the residual vanishes from the start: ``p_f = p(0)``,
        ``a_f = 0``, ``Phi_f = 0`` (any other start adds ``eps(0) e^{-lambda t}``)."""
        n, nt = self.system.n, self.regression.n_theta
        return [float(v) for v in p0] + [0.0] * n + [0.0] * (n * nt)
