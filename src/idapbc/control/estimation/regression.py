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
``order=k`` filters by ``H^k`` instead (a chain of k stages), which removes the direct
feedthrough of the measured p into y for k >= 2 (docs/estimation.md §2.1).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property

import sympy as sp

from idapbc.core.symbolic import Matrix, gradient
from idapbc.core.zerotest import simplify_residual
from idapbc.errors import GainError, ParameterError, ParametrisationError
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.plant import Plant, friction_parameters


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


#: Sources of the momentum in y: the measured p, or p = M q' from the measured q (constant M only).
MOMENTUM_SOURCES = ("p", "q")

#: Largest supported filter order (the states grow as order * n * (2 + l)).
MAX_FILTER_ORDER = 4


def _order(value) -> int:
    try:
        ok = float(value).is_integer() and not isinstance(value, bool)
    except (TypeError, ValueError):
        ok = False
    if not ok or not (1 <= int(float(value)) <= MAX_FILTER_ORDER):
        raise GainError(f"filter_order must be an integer in 1..{MAX_FILTER_ORDER} (1: lambda/(s + lambda), "
                        f"2: lambda^2/(s + lambda)^2, ...), got {value!r}")
    return int(float(value))


@dataclass(frozen=True, eq=False)
class FilteredRegression:
    """The filtered, acceleration-free regression ``y = Phi_f vartheta`` (module docstring).

    ``order`` k: every signal is filtered by ``H_k = (lambda / (s + lambda))^k``, a chain of k
    identical first-order stages ``x_j' = lambda (x_{j-1} - x_j)`` (``x_0`` the raw signal).  Then
    ``H_k[p'] = lambda (x_{k-1} - x_k)`` for the chain of p (exact from consistent starts), so

        y = lambda (p_{k-1} - p_f) - a_f = Phi_f vartheta,    p_f = p_k,  a_f = a_k,  Phi_f = Phi_k

    and for k >= 2 the measured p enters y only through the filter states (no direct feedthrough:
    the p noise reaches y through ``lambda^k s / (s + lambda)^k``, gain ~ lambda^k / omega^(k-1) above
    lambda, instead of ~lambda for k = 1; docs/estimation.md §2.1).

    States (in this order): the k stages of p (n each), of a (n each), of Phi (n x nt each,
    row-major), first stage first; the last stage carries the names ``pf_*``, ``af_*``, ``phif_*``.
    """

    regression: Regression
    lam: float = 5.0
    prefix: str = ""
    order: int = 1
    momentum: str = "p"

    def __post_init__(self):
        object.__setattr__(self, "lam", _positive("lam (filter bandwidth lambda)", self.lam))
        object.__setattr__(self, "order", _order(self.order))
        if self.momentum not in MOMENTUM_SOURCES:
            raise GainError(f"momentum must be 'p' (filter the measured p) or 'q' (p = M q' from the measured q), "
                            f"got {self.momentum!r}")
        if self.momentum == "q":
            s, r = self.system, self.regression
            if self.order < 2:
                raise GainError("q_momentum (momentum='q') needs filter_order >= 2: H_k[p'] = M s^2 H_k[q] is proper only for k >= 2")
            if any(sp.simplify(e).free_symbols & set(s.q) for e in s.M):
                raise ParametrisationError(f"q_momentum (momentum='q') needs a constant inertia matrix (p = M q' = d/dt (M q)); "
                                           f"{s.name}'s M depends on q: use q_momentum=False")
            if r.a.has(*s.p) or r.Phi.has(*s.p):
                raise ParametrisationError("q_momentum (momentum='q') needs a regression free of p (a, Phi in q and u only); "
                                           "this one has p in a or Phi (e.g. friction): use q_momentum=False")

    @property
    def system(self):
        return self.regression.system

    def _stage_tag(self, j: int) -> str:
        return "" if j == self.order else str(j)

    @cached_property
    def p_stages(self) -> tuple:
        """The chain's states: ``(p_1, ..., p_k)``, p's filters (``p_k = p_f``); for ``momentum='q'``
        the filters ``z_j`` of ``z = M q`` instead (see :attr:`momentum_stages`)."""
        tag = "pf" if self.momentum == "p" else "zf"
        return tuple(Matrix([sp.Symbol(f"{self.prefix}{tag}{self._stage_tag(j)}_{p.name}", real=True)
                             for p in self.system.p]) for j in range(1, self.order + 1))

    @cached_property
    def momentum_stages(self) -> tuple:
        """``H_j[p]`` for j = 1..k in terms of the states: ``p_j`` (momentum 'p'), or
        ``lambda (z_{j-1} - z_j)`` with ``z_0 = M q`` (momentum 'q': ``p = d/dt (M q)`` for constant M),
        which obey the same chain ``P_j' = lambda (P_{j-1} - P_j)``, ``P_0 = p`` (docs/estimation.md §2.1)."""
        if self.momentum == "p":
            return self.p_stages
        return tuple(self._q_momentum(Matrix(self.system.q)))

    def _q_momentum(self, q_meas: Matrix) -> list:
        z = [Matrix(self.system.M * q_meas)] + list(self.p_stages)
        return [Matrix(self.lam * (z[j - 1] - z[j])) for j in range(1, self.order + 1)]

    @cached_property
    def a_stages(self) -> tuple:
        return tuple(Matrix([sp.Symbol(f"{self.prefix}af{self._stage_tag(j)}_{i + 1}", real=True)
                             for i in range(self.system.n)]) for j in range(1, self.order + 1))

    @cached_property
    def Phi_stages(self) -> tuple:
        n, nt = self.system.n, self.regression.n_theta
        return tuple(Matrix(n, nt, [sp.Symbol(f"{self.prefix}phif{self._stage_tag(j)}_{i + 1}_{c + 1}", real=True)
                                    for i in range(n) for c in range(nt)]) for j in range(1, self.order + 1))

    @cached_property
    def p_f(self) -> Matrix:
        return self.p_stages[-1]

    @cached_property
    def a_f(self) -> Matrix:
        return self.a_stages[-1]

    @cached_property
    def Phi_f(self) -> Matrix:
        return self.Phi_stages[-1]

    @cached_property
    def states(self) -> tuple:
        out: tuple = ()
        for stages in (self.p_stages, self.a_stages, self.Phi_stages):
            for m in stages:
                out += tuple(m)
        return out

    def _p_before_last(self, p: Matrix) -> Matrix:
        return Matrix(p) if self.order == 1 else self.p_stages[-2]

    @property
    def p_last(self) -> Matrix:
        """``H_k[p]`` (the last momentum stage)."""
        return self.momentum_stages[-1]

    @cached_property
    def y(self) -> Matrix:
        """``lambda (p_{k-1} - p_f) - a_f`` (n x 1), ``p_0`` the measured p (see :meth:`rates`)."""
        return self.y_measured(Matrix(self.system.p))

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
        parts = []
        first = Matrix(p_m) if self.momentum == "p" else Matrix(s.M * q_m)
        for raw, stages in ((first, self.p_stages), (Matrix(a), self.a_stages), (Matrix(Phi), self.Phi_stages)):
            prev = raw
            for st in stages:
                parts.append(Matrix(list(lam * (prev - st))))
                prev = st
        return Matrix.vstack(*parts)

    def y_measured(self, p_meas: Matrix, q_meas: Matrix | None = None) -> Matrix:
        """``y`` with ``p_meas`` as the raw p; for order >= 2 it does not enter (only its filters do).
        For momentum 'q', ``y = lambda (P_{k-1} - P_k) - a_f`` with the q chain (``q_meas``, for
        k = 2 the raw measured q enters through ``P_1``)."""
        if self.momentum == "q":
            P = self._q_momentum(Matrix(self.system.q) if q_meas is None else q_meas)
            return Matrix(self.lam * (P[-2] - P[-1]) - self.a_f)
        return Matrix(self.lam * (self._p_before_last(p_meas) - self.p_f) - self.a_f)

    def stage_residuals(self, theta=None) -> list:
        """``eps_j = lambda (p_{j-1} - p_j) - a_j - Phi_j vartheta`` for j = 1..k (``p_0`` the true p);
        ``eps_k = y - Phi_f vartheta``.  Along the noise-free plant ``eps_1' = -lambda eps_1`` and
        ``eps_j' = -lambda eps_j + lambda eps_{j-1}`` (docs/estimation.md §2.1)."""
        th = Matrix(list(self.regression.theta) if theta is None else list(theta))
        out, prev = [], Matrix(self.system.p)
        for ps, as_, Ps in zip(self.momentum_stages, self.a_stages, self.Phi_stages):
            out.append(Matrix(self.lam * (prev - ps) - as_ - Ps * th))
            prev = ps
        return out

    def residual_dynamics(self, u: Sequence[sp.Expr] | None = None) -> Matrix:
        """``eps_j' + lambda eps_j - lambda eps_{j-1}`` (``eps_0 = 0``; order 1: ``eps' + lambda eps``)
        along the plant with friction/potential parameters symbolic and no noise: must vanish
        identically (acceleration-free claim)."""
        s, r = self.system, self.regression
        u = Matrix(list(r.u_symbols) if u is None else list(u))
        plant = Plant.of(s)
        field = plant.field.xreplace(r.absent_friction()).xreplace(dict(zip(plant.u_symbols, u)))
        rates = self.rates(u)
        xs = list(s.x) + list(self.states)
        xdot = list(field) + list(rates)
        out, prev = [], Matrix.zeros(s.n, 1)
        for eps in self.stage_residuals():
            deps = Matrix([sum(sp.diff(e, v) * d for v, d in zip(xs, xdot)) for e in eps])
            out.append(Matrix(deps + self.lam * eps - self.lam * prev))
            prev = eps
        return Matrix.vstack(*out)

    def consistent_state(self, q0, p0) -> list:
        """Filter state at t0 for which every stage residual vanishes from the start: every p stage
        at ``p(0)``, a and Phi stages 0 (any other start adds a decaying ``(s + lambda)^-k`` transient)."""
        n, nt, k = self.system.n, self.regression.n_theta, self.order
        if self.momentum == "q":  # z_j(0) = M q(0) - j p(0) / lambda gives P_j(0) = p(0)
            import numpy as np

            M = np.array(self.system.M.subs(self._values()), dtype=float)
            z0 = M @ np.asarray(q0, float)
            chain = [v for j in range(1, k + 1) for v in (z0 - j * np.asarray(p0, float) / self.lam)]
            return [float(v) for v in chain] + [0.0] * (k * n) + [0.0] * (k * n * nt)
        return [float(v) for v in p0] * k + [0.0] * (k * n) + [0.0] * (k * n * nt)

    def _values(self) -> dict:
        from idapbc.model.systems.plant import Plant

        pl = Plant.of(self.system)
        return {self.system.symbol(nm): pl.value(nm) for nm in self.system.parameter_names
                if self.system.symbol(nm) in self.system.M.free_symbols}

    def manifold_a(self, theta=None) -> list:
        """Symbolic a-stage values ``a_j = lambda (P_{j-1} - P_j) - Phi_j vartheta`` (``P_0 = p``) that put
        the filter states on the manifold {eps_j = 0} (each depends on momentum and Phi stages only)."""
        th = Matrix(list(self.regression.theta) if theta is None else list(theta))
        out, prev = [], Matrix(self.system.p)
        for P, Ps in zip(self.momentum_stages, self.Phi_stages):
            out.append(Matrix(self.lam * (prev - P) - Ps * th))
            prev = P
        return out

