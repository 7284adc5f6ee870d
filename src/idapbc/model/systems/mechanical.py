"""Port-controlled Hamiltonian model of a mechanical system (eqs. 1, 2 and 12).

A :class:`MechanicalSystem` is pure SymPy: coordinates q, inertia matrix M(q),
potential V(q), a constant input matrix G and named parameters.  Everything else
(H, its gradients including the kinetic term of Remark 1, G-perp, G-dagger, the
open-loop vector field with friction) is derived from these and never typed by hand.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
import sympy as sp

from idapbc.core.symbolic import Matrix, as_expr, as_matrix, check_float_range, expanded_ops, gradient
from idapbc.core.zerotest import simplify_residual
from idapbc.errors import DimensionError, ExpressionTypeError, ModelError, ParameterError
from idapbc.model.systems.parameters import Parameter, check_reserved, resolve_values


def _momentum_names(q: Sequence[sp.Symbol]) -> list[str]:
    names = [s.name for s in q]
    if all(n.startswith("q") and n[1:].isdigit() for n in names):
        return ["p" + n[1:] for n in names]
    return ["p_" + n for n in names]


@dataclass(frozen=True)
class MechanicalSystem:
    """Mechanical PCH system ``H(q, p) = 1/2 p^T M(q)^-1 p + V(q)`` with input matrix G (eq. 1-2).

    Parameters
    ----------
    name: short identifier (``acrobot``).
    q: generalised coordinates (SymPy symbols, ``real=True`` recommended).
    M: inertia matrix, n x n, symmetric, positive definite, may depend on q and parameters.
    V: potential energy, a scalar expression of q and parameters.
    G: n x m input matrix of full column rank.  It may depend on q (the VTOL aircraft): classical
        IDA-PBC (Ortega et al. 2002) allows G(q); the adaptive controllers of the paper need a
        constant G (its Assumption 1) and refuse a system whose :attr:`constant_input` is False.
    parameters: the named constants appearing in M, V (and G).
    angles: for each coordinate, whether it is an angle (used modulo 2 pi by metrics).
    description, source: documentation of the model and where it comes from.
    derived: pairs ``(name, expression)`` recording parameters that stand for an
        expression of others (see :meth:`with_potential_parameters`).
    """

    name: str
    q: tuple
    M: Matrix
    V: sp.Expr
    G: Matrix
    parameters: tuple = ()
    angles: tuple = ()
    description: str = ""
    source: str = ""
    derived: tuple = ()
    coordinate_units: tuple = ()

    def __post_init__(self):
        if not isinstance(self.name, str):
            raise ExpressionTypeError(f"the system name must be a string, got {type(self.name).__name__}")
        try:
            q = tuple(self.q)
        except TypeError:
            raise ExpressionTypeError(f"q must be a sequence of SymPy symbols, got {type(self.q).__name__}") from None
        if not q:
            raise DimensionError("a mechanical system needs at least one coordinate")
        for s in q:
            if not isinstance(s, sp.Symbol):
                raise ExpressionTypeError(f"coordinates must be SymPy symbols, got {s!r}")
        for s in q:
            check_reserved(s.name, f"system {self.name!r} (coordinate)")
        if len(set(q)) != len(q):
            raise ModelError(f"coordinates must be distinct, got {q}")
        n = len(q)
        object.__setattr__(self, "q", q)
        M = as_matrix(self.M, "M (inertia matrix)")
        if M.shape != (n, n):
            raise DimensionError(f"M must be {n}x{n} for {n} coordinates, got {M.rows}x{M.cols}")
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "V", as_expr(self.V, "V (potential energy)"))
        G = as_matrix(self.G, "G (input matrix)")
        if G.rows != n or G.cols < 1 or G.cols > n:
            raise DimensionError(f"G must be {n}xm with 1 <= m <= {n}, got {G.rows}x{G.cols}")
        object.__setattr__(self, "G", G)
        for what, value in (("M (inertia matrix)", M), ("V (potential energy)", self.V), ("G (input matrix)", G)):
            check_float_range(value, what)
        params = tuple(self.parameters)
        for prm in params:
            if not isinstance(prm, Parameter):
                raise ExpressionTypeError(f"parameters must be Parameter objects, got {prm!r}")
        names = [p.name for p in params]
        if len(set(names)) != len(names):
            raise ParameterError(f"duplicate parameter names in {names}")
        for nm in names:
            check_reserved(nm, f"system {self.name!r}")
        clash = set(names) & {s.name for s in q} | (set(names) & set(_momentum_names(q)))
        if clash:
            raise ParameterError(f"parameter names clash with coordinate/momentum names: {sorted(clash)}")
        object.__setattr__(self, "parameters", params)
        angles = tuple(bool(a) for a in self.angles) if self.angles else (False,) * n
        if len(angles) != n:
            raise DimensionError(f"angles must have one flag per coordinate ({n}), got {len(angles)}")
        object.__setattr__(self, "angles", angles)
        object.__setattr__(self, "derived", _derived_pairs(self.derived, "derived"))
        units = tuple(self.coordinate_units) if self.coordinate_units else tuple(
            "rad" if a else "m" for a in angles)
        object.__setattr__(self, "coordinate_units", units)
        self._check_symbols()
        self._check_structure()

    # ------------------------------------------------------------------ validation
    def _check_symbols(self):
        allowed = set(self.q) | {p.symbol for p in self.parameters}
        by_name = {s.name: s for s in allowed}
        for what, expr in (("M", self.M), ("V", self.V), ("G", self.G)):
            for s in expr.free_symbols:
                if s not in allowed:
                    if s.name in by_name:
                        raise ModelError(
                            f"{what} uses symbol {s.name!r} with assumptions {s.assumptions0} that differ "
                            f"from the declared parameter/coordinate; build it from Parameter.symbol")
                    raise ModelError(
                        f"{what} uses the undeclared symbol {s.name!r}; declare it as a Parameter "
                        f"(known: {', '.join(sorted(by_name))})")

    def _check_structure(self):
        asym = self.M - self.M.T
        for entry in asym:
            if not simplify_residual(entry, self.q).zero:
                raise ModelError(f"M is not symmetric: M - M^T has the entry {sp.simplify(entry)}")
        if not self.constant_input:
            self._check_rank_on_samples(self.G, self.m, "G", "its columns")
            return
        Gnum = np.array(self.G.subs(self.nominal_subs()), dtype=float)
        if np.linalg.matrix_rank(Gnum) != self.m:
            raise ModelError(f"G must have full column rank {self.m}; at nominal values its rank is "
                             f"{np.linalg.matrix_rank(Gnum)}")

    def _check_rank_on_samples(self, mat: Matrix, rank: int, what: str, hint: str, samples: int = 16) -> None:
        """Full rank of a q-dependent matrix at nominal values, at q = 0 and at sampled q in the
        coordinate box (a pointwise check: a rank drop between samples is not excluded)."""
        lo, hi = self.coordinate_box()
        pts = np.vstack([np.zeros(self.n), np.random.default_rng(0).uniform(lo, hi, size=(samples, self.n))])
        f = sp.lambdify(list(self.q), mat.subs(self.nominal_subs()), "numpy")
        for qv in pts:
            try:
                with np.errstate(all="ignore"):
                    A = np.array(f(*qv), dtype=float).reshape(mat.shape)
            except (TypeError, ValueError, ZeroDivisionError, OverflowError):
                A = np.array([np.nan])
            if not np.all(np.isfinite(A)):
                raise ModelError(f"{what}(q) of {self.name} is not a finite real matrix at q = "
                                 f"{np.round(qv, 4).tolist()} (nominal values); check its entries")
            r = np.linalg.matrix_rank(A)
            if r != rank:
                raise ModelError(f"{what}(q) of {self.name} must have rank {rank} ({hint} independent) at every q; "
                                 f"at q = {np.round(qv, 4).tolist()} and nominal values its rank is {r}")

    def coordinate_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The coordinate range checks run over: angles in [-pi, pi], other coordinates in [-2, 2]."""
        hi = np.array([np.pi if a else 2.0 for a in self.angles])
        return -hi, hi

    def inertia_definiteness(self, values: Mapping[str, float] | None = None, *, seed: int = 0):
        """:class:`~idapbc.model.systems.definiteness.Definiteness` of M(q) over :meth:`coordinate_box`
        (cached per system, parameter values and seed)."""
        vals = self.values(values)
        return _inertia_definiteness(self, tuple(sorted(vals.items())), seed)

    def check_inertia(self, *, samples: int = 64, seed: int = 0,
                      values: Mapping[str, float] | None = None) -> None:
        """Raise :class:`ModelError` unless M(q) is symmetric positive definite over the coordinate
        range: proven through bounded leading minors where cheap, else a dense search with local
        minimisation of the smallest eigenvalue (``samples`` is kept for compatibility)."""
        res = self.inertia_definiteness(values, seed=seed)
        if not res.ok:
            state = {k: round(v, 4) for k, v in res.point.items()}
            raise ModelError(
                f"M(q) of {self.name} is not positive definite (singular or indefinite) at q = {state} "
                f"(smallest eigenvalue {res.min_eig:.3g}{_relative(res)}); check the inertia entries and parameter values")

    # ------------------------------------------------------------------ basic structure
    @property
    def n(self) -> int:
        return len(self.q)

    @property
    def m(self) -> int:
        return self.G.cols

    @property
    def constant_input(self) -> bool:
        """Whether G is constant (the paper's Assumption 1); False for G(q), e.g. the VTOL."""
        return not (self.G.free_symbols & set(self.q))

    @cached_property
    def p(self) -> tuple:
        return tuple(sp.Symbol(name, real=True) for name in _momentum_names(self.q))

    @property
    def x(self) -> tuple:
        """State symbols (q, p)."""
        return self.q + self.p

    @property
    def parameter_symbols(self) -> tuple:
        return tuple(prm.symbol for prm in self.parameters)

    @property
    def parameter_names(self) -> tuple:
        return tuple(prm.name for prm in self.parameters)

    def parameter(self, name: str) -> Parameter:
        for prm in self.parameters:
            if prm.name == name:
                return prm
        raise ParameterError(f"{self.name} has no parameter {name!r}; known: {', '.join(self.parameter_names)}")

    def symbol(self, name: str) -> sp.Symbol:
        return self.parameter(name).symbol

    def values(self, overrides: Mapping[str, float] | None = None) -> dict[str, float]:
        """Parameter values by name: nominal, updated by ``overrides`` (validated)."""
        return resolve_values(self.parameters, overrides, owner=f"system {self.name!r}")

    def nominal_subs(self, overrides: Mapping[str, float] | None = None) -> dict:
        vals = self.values(overrides)
        return {prm.symbol: vals[prm.name] for prm in self.parameters}

    def parameter_vector(self, overrides: Mapping[str, float] | None = None) -> np.ndarray:
        vals = self.values(overrides)
        return np.array([vals[name] for name in self.parameter_names], dtype=float)

    # ------------------------------------------------------------------ derived quantities
    @cached_property
    def Minv(self) -> Matrix:
        """M(q)^-1 as adjugate over the determinant, simplified when that is cheap
        (:data:`idapbc.core.defaults.SYMBOLIC_SIMPLIFY_OPS`)."""
        from idapbc.core import defaults
        from idapbc.errors import BudgetError

        coupled = sum(1 for i in range(self.n) for j in range(self.n) if i != j and self.M[i, j] != 0)
        if (self.n > defaults.SYMBOLIC_MAX_DENSE_N and coupled > 2 * self.n
                and self.M.free_symbols & set(self.q)):
            raise BudgetError(
                f"M^-1 of {self.name}: inverting a dense {self.n}x{self.n} inertia matrix that depends on q "
                f"is beyond the symbolic budget (SYMBOLIC_MAX_DENSE_N = {defaults.SYMBOLIC_MAX_DENSE_N}, "
                f"{coupled} coupling entries); use fewer coordinates or a sparser M, or raise "
                "idapbc.core.defaults.SYMBOLIC_MAX_DENSE_N")
        det = self.M.det(method="berkowitz") if self.n > 3 else self.M.det()
        if self.M.free_symbols & set(self.q):
            # Size budget: everything downstream (gradients of p^T M^-1 p, compilation, printing the
            # law) grows with det M and the adjugate; a dense 6x6 trigonometric M gives a det of
            # 49 000 operations and an adjugate of 168 000, and verify then ran for minutes.
            self._inverse_budget("its determinant has", sp.count_ops(det))
        if expanded_ops(det) <= defaults.SYMBOLIC_SIMPLIFY_OPS:  # trigsimp of cos(..)**1000 never returns
            det = sp.factor(sp.trigsimp(det))
        if det == 0 or (self._det_vanishes_numerically(det) and simplify_residual(det, self.q).zero):
            raise ModelError(f"M of {self.name} is singular: its determinant is identically zero")
        adj = self.M.adjugate()
        if self.M.free_symbols & set(self.q):
            self._inverse_budget("its determinant and adjugate have",
                                 sp.count_ops(det) + sum(sp.count_ops(e) for e in adj))
        return Matrix(adj / det)

    def _inverse_budget(self, what: str, ops: int) -> None:
        from idapbc.core import defaults
        from idapbc.errors import BudgetError

        if ops > defaults.SYMBOLIC_MAX_OPS:
            raise BudgetError(
                f"M^-1 of {self.name}: {what} {ops} operations, more than SYMBOLIC_MAX_OPS = "
                f"{defaults.SYMBOLIC_MAX_OPS} (symbolic inversion of a dense q-dependent {self.n}x{self.n} M); "
                "use a sparser M or fewer coordinates, or raise idapbc.core.defaults.SYMBOLIC_MAX_OPS")

    def _det_vanishes_numerically(self, det: sp.Expr) -> bool:
        """Cheap pre-test: det at three random q and nominal values; the exact test runs only if all vanish."""
        rng = np.random.default_rng(0)
        f = sp.lambdify(list(self.q), det.subs(self.nominal_subs()), "math")
        for _ in range(3):
            try:
                if abs(f(*rng.uniform(-np.pi, np.pi, self.n))) > 1e-9:
                    return False
            except (ValueError, ZeroDivisionError, OverflowError, TypeError):
                pass
        return True

    @cached_property
    def kinetic(self) -> sp.Expr:
        p = Matrix(self.p)
        return (p.T * self.Minv * p)[0, 0] / 2

    @cached_property
    def H(self) -> sp.Expr:
        """Total energy (eq. 2)."""
        return self.kinetic + self.V

    @cached_property
    def grad_V(self) -> Matrix:
        return gradient(self.V, self.q)

    @cached_property
    def grad_kinetic_q(self) -> Matrix:
        """Kinetic term of Remark 1: ``1/2 sum_i e_i p^T d(M^-1)/dq_i p = -1/2 v^T dM/dq_i v``, v = M^-1 p."""
        v = self.Minv * Matrix(self.p)
        return Matrix([-(v.T * sp.diff(self.M, qi) * v)[0, 0] / 2 for qi in self.q])

    @cached_property
    def grad_q_H(self) -> Matrix:
        """``nabla_q H`` including the kinetic term (Remark 1)."""
        return self.grad_V + self.grad_kinetic_q

    @cached_property
    def grad_p_H(self) -> Matrix:
        return self.Minv * Matrix(self.p)

    @cached_property
    def G_perp(self) -> Matrix:
        """Full-rank left annihilator of G (``G_perp G = 0``), one row per unactuated direction."""
        if not self.constant_input:
            return self._G_perp_of_q()
        rows = [v.T for v in self.G.T.nullspace()]
        if not rows:
            return Matrix.zeros(0, self.n)
        Gp = Matrix.vstack(*rows)
        # Normalise each row so its first non-zero entry is 1 (nicer printing).
        normed = []
        for i in range(Gp.rows):
            row = Gp.row(i)
            lead = next(e for e in row if e != 0)
            normed.append(row / lead)
        return Matrix.vstack(*normed)

    def _G_perp_of_q(self) -> Matrix:
        """G_perp(q) for a q-dependent G: the symbolic nullspace of G^T with each row's
        denominators cleared (so no row is singular where a pivot of G vanishes), divided by
        its leading entry only where that entry is free of q; rank n - m checked at sampled q."""
        rows = []
        for v in self.G.T.nullspace(simplify=True):
            row = [sp.together(sp.trigsimp(e)) for e in v]
            den = sp.lcm([sp.fraction(e)[1] for e in row])
            row = [sp.simplify(e * den) for e in row]
            lead = next(e for e in row if e != 0)
            if not (lead.free_symbols & set(self.q)):
                row = [sp.simplify(e / lead) for e in row]
            rows.append(Matrix([row]))
        if not rows:
            return Matrix.zeros(0, self.n)
        Gp = Matrix.vstack(*rows)
        self._check_rank_on_samples(Gp, self.n - self.m, "G_perp", "its rows")
        if any(not simplify_residual(e, self.q).zero for e in Gp * self.G):  # pragma: no cover - guard
            raise ModelError(f"internal error: G_perp(q) of {self.name} does not annihilate G")
        return Gp

    @cached_property
    def G_dagger(self) -> Matrix:
        """Left pseudo-inverse ``(G^T G)^-1 G^T`` (eq. 9); G^T G simplified first when G = G(q)."""
        GtG = self.G.T * self.G
        if not self.constant_input:
            GtG = GtG.applyfunc(lambda e: sp.factor(sp.trigsimp(e)))
        return Matrix(GtG.inv() * self.G.T)

    @property
    def underactuation_degree(self) -> int:
        return self.n - self.m

    def vector_field(self, u: Sequence[sp.Expr], R_f: sp.MatrixBase | None = None) -> Matrix:
        """Open-loop field (eq. 12): ``qdot = M^-1 p``, ``pdot = -grad_q H - R_f M^-1 p + G u``."""
        u = as_matrix(list(u), "u", (self.m, 1))
        R = Matrix.zeros(self.n, self.n) if R_f is None else as_matrix(R_f, "R_f", (self.n, self.n))
        qdot = self.grad_p_H
        pdot = -self.grad_q_H - R * self.grad_p_H + self.G * u
        return Matrix.vstack(qdot, pdot)

    # ------------------------------------------------------------------ transformations
    def with_potential_parameters(self, terms: Mapping[str, sp.Expr], *, units: Mapping[str, str] | None = None,
                                  descriptions: Mapping[str, str] | None = None) -> MechanicalSystem:
        """Introduce named parameters for terms of V (the paper's ``theta = m2 g (r1 + r2)``).

        Each ``name -> expression`` replaces the expression, which must enter V as a factor
        (V affine in it), by a new parameter *in V only*;
        M keeps its own parameters, so an uncertain potential term is decoupled from the
        inertia the controller knows.  The nominal value of the new parameter is the
        expression at nominal values.  Raises :class:`ParameterError` if a term does not
        occur in V.
        """
        if not isinstance(terms, Mapping):
            raise ExpressionTypeError(f"terms must be a mapping name -> SymPy expression, got {type(terms).__name__}")
        V = self.V
        new_params = list(self.parameters)
        nominal = self.nominal_subs()
        derived = list(self.derived)
        for name, expr in terms.items():
            expr = as_expr(expr, f"potential term {name}")
            prm = Parameter(name, float(expr.subs(nominal)), (units or {}).get(name, "1"),
                            (descriptions or {}).get(name, f"uncertain potential term {expr}"),
                            f"derived: {expr}", "real")
            replaced = _replace_term(V, expr, prm.symbol)
            if not replaced.has(prm.symbol) or sp.simplify(sp.diff(replaced, prm.symbol, 2)) != 0:
                raise ParameterError(f"the term {expr} does not occur (as a factor) in V = {self.V}")
            V = replaced
            new_params.append(prm)
            derived.append((name, expr))
        used = set(self.M.free_symbols) | set(V.free_symbols) | set(self.G.free_symbols)
        kept = [prm for prm in new_params if prm.symbol in used]
        return MechanicalSystem(self.name, self.q, self.M, V, self.G, tuple(kept), self.angles,
                                self.description, self.source, tuple(derived), self.coordinate_units)

    def with_values(self, *, source: str | None = None, **values: float) -> MechanicalSystem:
        """Copy with new nominal parameter values; units, descriptions and kinds are kept.

        ``source`` documents where the new values come from (default: "user value"); the
        replaced value and its source are kept in the new source text.  Names are validated
        (:class:`ParameterError` for unknown names or non-physical values) and the inertia
        matrix is checked positive definite at the new values (:class:`ModelError`).
        Parameters recorded in ``derived`` keep their own values.
        """
        resolved = self.values(values)
        new = []
        for prm in self.parameters:
            if prm.name in values and resolved[prm.name] != prm.value:
                origin = f"{source or 'user value'} (replaces {prm.value:g} from {prm.source or 'unspecified'})"
                prm = Parameter(prm.name, resolved[prm.name], prm.unit, prm.description, origin, prm.kind)
            new.append(prm)
        system = MechanicalSystem(self.name, self.q, self.M, self.V, self.G, tuple(new), self.angles,
                                  self.description, self.source, self.derived, self.coordinate_units)
        if values:
            system.check_inertia(samples=32)
        return system

    def describe(self) -> str:
        lines = [f"{self.name}: n={self.n}, m={self.m}", f"  M = {self.M.tolist()}", f"  V = {self.V}",
                 f"  G = {self.G.tolist()}"]
        for prm in self.parameters:
            lines.append(f"  {prm.name} = {prm.value} [{prm.unit}]  {prm.description} ({prm.source})")
        return "\n".join(lines)


def _relative(res) -> str:
    """Why a positive smallest eigenvalue is not positive definite: it is below PD_RTOL times the size."""
    from idapbc.core._pd import PD_RTOL

    if res.min_eig > 0 and math.isfinite(res.scale):
        return f", not above {PD_RTOL:g} times the matrix's size {max(res.scale, 1.0):.3g}"
    return ""


@lru_cache(maxsize=256)
def _inertia_definiteness(system: MechanicalSystem, values: tuple, seed: int):
    from idapbc.model.systems.definiteness import check_definite

    lo, hi = system.coordinate_box()
    return check_definite(system.M.subs(system.nominal_subs(dict(values))), system.q, lo, hi, seed=seed)


def _derived_pairs(pairs, what: str) -> tuple:
    """``(name, expression)`` pairs, validated without parsing any text."""
    if isinstance(pairs, Mapping):
        pairs = tuple(pairs.items())
    out = []
    try:
        items = list(pairs)
    except TypeError:
        raise ExpressionTypeError(f"{what} must be (name, expression) pairs, got {type(pairs).__name__}") from None
    for item in items:
        if not isinstance(item, (tuple, list)) or len(item) != 2 or not isinstance(item[0], str):
            raise ExpressionTypeError(f"{what} must be (name, expression) pairs with a string name, got {item!r:.80}")
        out.append((item[0], as_expr(item[1], f"{what} {item[0]}")))
    return tuple(out)


def _replace_term(V: sp.Expr, term: sp.Expr, theta: sp.Symbol) -> sp.Expr:
    """Replace ``term`` by ``theta`` in V, by elimination of one of its parameters.

    Plain ``subs`` misses products split across factors; eliminating a symbol of ``term``
    (solving ``term = theta`` for it) inside V is exact and, since V must become free of
    that symbol, it is checked.
    """
    direct = V.subs(term, theta)
    if direct.has(theta) and not (direct.free_symbols & term.free_symbols):
        return direct
    for sym in sorted(term.free_symbols, key=lambda s: s.name):
        sols = sp.solve(sp.Eq(term, theta), sym, dict=True)
        if len(sols) != 1:
            continue
        candidate = sp.simplify(V.subs(sym, sols[0][sym]))
        if not candidate.has(sym) and candidate.has(theta):
            return sp.expand(candidate)
    return V
