"""Dynamic state feedback ``u = alpha(x, xi)``, ``xi' = beta(x, xi)`` with a certified PCH closed loop.

Every controller exposes, besides its laws, the closed-loop port-Hamiltonian form it claims
(:class:`ClosedLoopPCH`): coordinates ``z = z(x, xi, theta)``, a storage function ``H_z(z)``
and an interconnection matrix ``F = J - R``.  :meth:`Controller.certify` checks, at random
states and parameter values, that the actual closed loop (plant + laws) mapped through z
equals ``F grad H_z``, that J is skew and R positive semidefinite.  The claim is built from
the design and the gains, independently of the laws, so a wrong sign in a law is caught.
"""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import numpy as np
import sympy as sp

from idapbc.core.lambdify import numpy_function
from idapbc.core.symbolic import Matrix, as_matrix, gradient, jacobian
from idapbc.core.zerotest import simplify_residual
from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.design.verification import Check, VerificationReport
from idapbc.errors import CertificationError, DesignError, ExpressionTypeError, GainError


@dataclass(frozen=True, eq=False)
class ClosedLoopPCH:
    """A claimed closed loop ``z' = F(x) grad H_z(z)`` with ``z = z_map(x, theta)``.

    Attributes
    ----------
    x: state symbols of the closed loop (q, p, xi).
    theta: symbols of the uncertain true parameters the map and storage depend on.
    z: symbols of the new coordinates.
    z_map: z as expressions of (x, theta).
    Hz: storage function in the z symbols.
    F: interconnection-and-damping matrix ``J - R`` as expressions of (x, theta).
    blocks: ``(name, indices, conditional)`` diagonal blocks of R to report; a conditional
        block's positive semidefiniteness depends on the state (Prop. 3's Psi4) and is
        monitored rather than required.
    equation: the paper's equation number of this form.
    """

    x: tuple
    theta: tuple
    z: tuple
    z_map: Matrix
    Hz: sp.Expr
    F: Matrix
    blocks: tuple
    equation: str

    @cached_property
    def grad_Hz(self) -> Matrix:
        """``grad_z H_z`` evaluated at ``z = z_map(x, theta)``."""
        grad = gradient(self.Hz, self.z)
        return Matrix(grad.xreplace(dict(zip(self.z, self.z_map))))

    @cached_property
    def J(self) -> Matrix:
        return Matrix((self.F - self.F.T) / 2)

    @cached_property
    def R(self) -> Matrix:
        return Matrix(-(self.F + self.F.T) / 2)

    @cached_property
    def storage(self) -> sp.Expr:
        """H_z as an expression of (x, theta)."""
        return self.Hz.xreplace(dict(zip(self.z, self.z_map)))

    @cached_property
    def dissipation(self) -> sp.Expr:
        """``-grad H_z^T R grad H_z``, the claimed dH_z/dt (eqs. 11, 27, 51)."""
        g = self.grad_Hz
        return -(g.T * self.R * g)[0, 0]


class Controller(abc.ABC):
    """Abstract base of all controllers (frozen dataclasses, compared by identity).

    Subclasses define :meth:`u_law`, :meth:`xi_dot_law`, :meth:`closed_loop`,
    :meth:`certification_field` and the class attributes ``key`` and ``equations``.
    """

    key: str = ""
    equations: str = ""
    #: What a run's storage series holds: "Hd" (eq. 4) or "H_z" (the adaptive storages of Props. 1, 3)
    #: (``Solution.storage_name``), and how reports name it.
    storage_name: ClassVar[str] = "Hd"
    storage_label: ClassVar[str] = "Hd (eq. 4)"
    design: IDAPBCDesign

    # ------------------------------------------------------------------ structure
    @property
    def system(self):
        return self.design.system

    @property
    def state_symbols(self) -> tuple:
        """Controller states xi (empty for static feedback)."""
        return ()

    @property
    def state_names(self) -> tuple:
        return tuple(s.name for s in self.state_symbols)

    @property
    def n_states(self) -> int:
        return len(self.state_symbols)

    @property
    def uncertain_names(self) -> tuple:
        """Plant parameters whose true values the storage function and certification use."""
        return ()

    @property
    def uncertain_symbols(self) -> tuple:
        return ()

    def default_xi0(self) -> np.ndarray:
        return np.zeros(self.n_states)

    @abc.abstractmethod
    def u_law(self) -> Matrix:
        """alpha(x, xi): m x 1 matrix in q, p, xi and the parameter symbols."""

    def xi_dot_law(self) -> Matrix:
        """beta(x, xi): k x 1 matrix (empty for static feedback)."""
        return Matrix.zeros(0, 1)

    @abc.abstractmethod
    def closed_loop(self) -> ClosedLoopPCH:
        """The claimed closed-loop PCH form, built from the design and gains only."""

    def certification_field(self) -> Matrix:
        """Closed-loop field (q', p', xi') of the model plant with the uncertain parameters
        left symbolic, using this controller's laws."""
        return self._field_with_laws(self.u, self.xi_dot)

    @abc.abstractmethod
    def _field_with_laws(self, u: Matrix, xi_dot: Matrix) -> Matrix:
        """The model plant (uncertain parameters symbolic) closed by the laws ``u``, ``xi_dot``."""

    def storage(self) -> sp.Expr:
        """The closed-loop storage function as an expression of (q, p, xi, theta)."""
        return self.closed_loop().storage

    def gain_values(self) -> dict:
        """Numerical gains of the controller itself (for reports)."""
        return {}

    def subs(self) -> dict:
        """Nominal values of every system and design parameter except the uncertain ones."""
        unknown = set(self.uncertain_symbols)
        return {k: v for k, v in self.design.subs().items() if k not in unknown}

    # ------------------------------------------------------------------ laws, cached
    @cached_property
    def u(self) -> Matrix:
        return Matrix(self.u_law())

    @cached_property
    def xi_dot(self) -> Matrix:
        return Matrix(self.xi_dot_law())

    def with_laws(self, *, u: sp.MatrixBase | None = None, xi_dot: sp.MatrixBase | None = None) -> Controller:
        """A copy whose control law or update law is replaced (for experiments and tests).

        The closed-loop claim stays that of this controller, so :meth:`certify` tells whether
        the new laws still realise it.
        """
        return CustomLaws(self, None if u is None else as_matrix(u, "u", (self.system.m, 1)),
                          None if xi_dot is None else as_matrix(xi_dot, "xi_dot", (self.n_states, 1)))

    # ------------------------------------------------------------------ certification
    def sample_points(self, count: int, seed: int = 0, *, p_scale: float = 2.0,
                      xi_scale: float = 1.0, theta_range: Sequence[tuple[float, float]] | None = None) -> np.ndarray:
        """Random (q, p, xi, theta) rows for certification."""
        rng = np.random.default_rng(seed)
        X = self.design.sample_states(count, seed, p_scale)
        xi = rng.uniform(-xi_scale, xi_scale, size=(count, self.n_states))
        ranges = theta_range or self.default_theta_range()
        th = np.column_stack([rng.uniform(lo, hi, size=count) for lo, hi in ranges]) if ranges else \
            np.zeros((count, 0))
        return np.hstack([X, xi, th])

    def default_theta_range(self) -> list[tuple[float, float]]:
        return []

    def certify(self, *, samples: int = 100, seed: int = 0, tol: float = 1e-9, symbolic: bool = False,
                raise_on_failure: bool = True) -> VerificationReport:
        """Check that the closed loop is the claimed PCH system (see module docstring).

        Checks (at ``samples`` random (x, xi, theta)): the closed-loop field mapped through
        z equals ``F grad H_z`` (relative error below ``tol``); J is skew-symmetric (by
        construction); every non-conditional diagonal block of R is positive semidefinite
        and R has no off-diagonal coupling between them; dH_z/dt equals the dissipation
        ``-grad H_z^T R grad H_z``.  Conditional blocks are reported with the fraction of
        samples where they are PSD.  Raises :class:`CertificationError` on failure unless
        ``raise_on_failure`` is False.
        """
        pch = self.closed_loop()
        s = self.system
        field_ = self.certification_field()
        X = self.sample_points(samples, seed)
        groups = [pch.x, pch.theta]
        sub = self.subs()
        n_x = len(pch.x)
        args = [X[:, :n_x], X[:, n_x:]]
        names = [v.name for v in pch.x] + [t.name for t in pch.theta]
        checks: list[Check] = []

        Dz = jacobian(pch.z_map, pch.x)
        lhs_expr = Matrix(Dz * field_)
        rhs_expr = Matrix(pch.F * pch.grad_Hz)
        lhs = numpy_function(groups, lhs_expr.subs(sub))(*args)
        rhs = numpy_function(groups, rhs_expr.subs(sub))(*args)
        err = np.abs(lhs - rhs).reshape(samples, -1).max(axis=1)
        scale = np.maximum(np.abs(lhs).reshape(samples, -1).max(axis=1),
                           np.abs(rhs).reshape(samples, -1).max(axis=1))
        rel = err / np.maximum(scale, 1.0)
        worst = int(np.nanargmax(np.where(np.isfinite(rel), rel, np.inf)))
        ok = bool(np.all(np.isfinite(rel)) and rel[worst] <= tol)
        sym_text = None
        if symbolic:
            tests = [simplify_residual(e, s.q) for e in (lhs_expr - rhs_expr)]
            ok = ok and all(t.zero for t in tests)
            sym_text = "0 (exact)" if all(t.exact for t in tests) else "; ".join(
                t.describe() for t in tests if not t.exact)
        checks.append(Check(
            "closed loop equals the claimed PCH form", pch.equation, ok, sym_text, None,
            float(rel[worst]), float(scale[worst]), dict(zip(names, X[worst].tolist())),
            "relative error of dz/dt against F grad H_z"))

        Rf = numpy_function(groups, pch.R.subs(sub))(*args)
        Jf = numpy_function(groups, pch.J.subs(sub))(*args)
        skew = float(np.abs(Jf + np.swapaxes(Jf, -1, -2)).max())
        checks.append(Check("J skew-symmetric", pch.equation, skew <= 1e-12, numeric_worst=skew,
                            numeric_scale=float(np.abs(Jf).max()), detail="max |J + J^T|"))
        covered = np.zeros(Rf.shape[-1], dtype=bool)
        for name, idx, conditional in pch.blocks:
            idx = list(idx)
            covered[idx] = True
            block = Rf[:, idx][:, :, idx]
            eig = np.linalg.eigvalsh((block + np.swapaxes(block, -1, -2)) / 2)
            tol_b = 1e-10 * max(1.0, float(np.abs(block).max()))
            psd = eig.min(axis=1) >= -tol_b
            w = int(np.argmin(eig.min(axis=1)))
            detail = f"smallest eigenvalue {eig[w].min():.4g}"
            wrow, wval = X[w], float(eig[w].min())
            Rsym = Matrix(pch.R.subs(sub)).extract(idx, idx)
            if not conditional and psd.all() and Rsym.free_symbols:
                # Sampling can miss a small region where R is not PSD: minimise from the worst samples.
                Rblock = numpy_function(groups, Rsym)
                low, point = refine_min_eigenvalue(Rblock, X, n_x, np.argsort(eig.min(axis=1))[:2])
                if low < -tol_b:
                    psd[w] = False
                    wrow, wval = point, low
                    detail = f"smallest eigenvalue {low:.4g} (found by local minimisation between samples)"
            if conditional:
                detail += (f"; PSD at {100 * psd.mean():.1f}% of samples (state-dependent condition, "
                           "monitored along trajectories)")
            checks.append(Check(f"R block {name} positive semidefinite", pch.equation,
                                bool(psd.all()) or conditional, numeric_worst=wval,
                                numeric_scale=float(np.abs(block).max()),
                                worst_state=dict(zip(names, np.asarray(wrow).tolist())), detail=detail))
        off = Rf.copy()
        for _, idx, _c in pch.blocks:
            idx = list(idx)
            off[np.ix_(range(samples), idx, idx)] = 0.0
        coupling = float(np.abs(off).max()) if covered.all() else float("nan")
        checks.append(Check("R block-diagonal", pch.equation, bool(covered.all()) and coupling <= 1e-10 * max(
            1.0, float(np.abs(Rf).max())), numeric_worst=coupling, numeric_scale=float(np.abs(Rf).max()),
            detail="no damping coupling between the blocks"))

        # dH_z/dt along the actual field equals the claimed dissipation (eqs. 11, 27, 51).
        Hdot = numpy_function(groups, (gradient(pch.storage, pch.x).T * field_)[0, 0].subs(sub))(*args)
        diss = numpy_function(groups, pch.dissipation.subs(sub))(*args)
        derr = np.abs(Hdot - diss) / np.maximum(1.0, np.maximum(np.abs(Hdot), np.abs(diss)))
        w = int(np.nanargmax(np.where(np.isfinite(derr), derr, np.inf)))
        checks.append(Check("dH_z/dt equals the dissipation -grad H^T R grad H", pch.equation,
                            bool(np.all(np.isfinite(derr)) and derr[w] <= tol), numeric_worst=float(derr[w]),
                            numeric_scale=float(max(abs(Hdot[w]), abs(diss[w]))),
                            worst_state=dict(zip(names, X[w].tolist()))))
        report = VerificationReport(f"{self.key} controller for {s.name}", tuple(checks))
        if raise_on_failure and not report.passed:
            raise CertificationError(
                f"the {self.key} closed loop is not the PCH system {pch.equation} it claims:\n"
                + "\n".join("  " + c.line() for c in report.failures())
                + "\nA sign or term in the control or update law is wrong, or a gain breaks the conditions.")
        return report

    # ------------------------------------------------------------------ numerics
    def numeric_laws(self) -> tuple[Matrix, Matrix]:
        """u and xi' with every parameter at its nominal value."""
        sub = self.subs()
        return Matrix(self.u.subs(sub)), Matrix(self.xi_dot.subs(sub))

    def numeric_storage(self) -> sp.Expr:
        return self.storage().subs(self.subs())

    def numeric(self, backend: str = "auto"):
        """The laws as a function of one state: ``u, xi_dot = f(q, p, xi)`` (1-D arrays).

        Compiled from SymPy-generated C (``backend="c"``, the default where a C compiler
        exists) or a flat Python function of scalar math calls (``"python"``); parameters at
        the values this controller believes (:meth:`subs`).  ``f.momentum(q, qdot)`` gives
        ``p = M(q) qdot``.  Use it to run the controller in another simulator.
        """
        from idapbc.control.stepper import numeric_controller

        return numeric_controller(self, backend)

    def discrete(self, dt: float, *, xi0=None, substeps: int = 1, backend: str = "auto"):
        """A sampled-data stepper of period ``dt`` (zero-order hold): ``u = s.step(q, qdot)``.

        See :class:`idapbc.control.stepper.DiscreteController`: p = M(q) qdot is formed internally and
        xi is integrated over each period (RK4, ``substeps`` per period) with (q, p) held.
        """
        from idapbc.control.stepper import DiscreteController

        return DiscreteController(self, dt, xi0=xi0, substeps=substeps, backend=backend)

    def describe(self) -> str:
        return f"{self.key} ({self.equations}) on {self.system.name}"


def require_valid_design(design, who: str, overrides=None) -> None:
    """Refuse to build a controller on a design that fails verification (never a silently
    wrong controller): raises MatchingError/DesignError naming the failed check.

    ``overrides`` are parameter values the controller believes instead of the nominal ones
    (``IDAPBC(model_values=...)``, ``--believe``); the design is verified at those values too,
    since a design valid at nominal values can fail at others (no bypass)."""
    if not isinstance(design, IDAPBCDesign):
        raise ExpressionTypeError(f"{who}: design must be an IDAPBCDesign, got {type(design).__name__}")
    design.assert_valid()
    if overrides:
        design.assert_valid(overrides=overrides)


def require_constant_input(design, who: str) -> None:
    """Refuse a system whose input matrix depends on q: Props. 1-3 (and the estimators built
    on them) are derived under Assumption 1 of Ryalat et al. (2021), a constant G (the matching
    of Psi1 = G K1 G^T M^-1, eq. 31, and the friction regressor G diag(G^T M^-1 p) use it).
    Classical IDA-PBC (Ortega et al. 2002) allows G(q)."""
    system = getattr(design, "system", None)
    if system is not None and not system.constant_input:
        raise DesignError(
            f"{who} needs a constant input matrix G (Assumption 1 of Ryalat et al. 2021); {system.name}'s G "
            f"depends on {', '.join(sorted(str(v) for v in system.G.free_symbols & set(system.q)))}: use the "
            "classical ida-pbc controller")


def refine_min_eigenvalue(fn, X: np.ndarray, n_x: int, starts) -> tuple[float, np.ndarray]:
    """Local minimisation (L-BFGS-B inside the samples' bounding box) of the smallest eigenvalue
    of the symmetric part of ``fn(x, theta)``, started from the rows ``starts`` of ``X``.
    Returns the lowest value found and its point."""
    from scipy.optimize import minimize

    lo, hi = X.min(axis=0), X.max(axis=0)

    def smallest(v):
        m = np.asarray(fn(v[:n_x], v[n_x:]), dtype=float)
        if not np.all(np.isfinite(m)):
            return -1e300
        return float(np.linalg.eigvalsh((m + m.T) / 2)[0])

    best, point = np.inf, X[int(starts[0])]
    for j in starts:
        res = minimize(smallest, X[int(j)], method="L-BFGS-B", bounds=list(zip(lo, hi)),
                       options={"maxiter": 40})
        if res.fun < best:
            best, point = float(res.fun), res.x
    return best, point


def check_symmetric_pd(name: str, mat, size: int, *, semidefinite: bool = False) -> np.ndarray:
    """Validate a numeric gain matrix: shape, finite, symmetric, (semi)definite."""
    if isinstance(mat, (str, bytes)) or (isinstance(mat, np.ndarray) and mat.dtype.kind in "USO"):
        raise GainError(f"{name} must be a number or a {size}x{size} matrix of numbers, got {mat!r:.60}")
    try:
        arr = np.atleast_2d(np.asarray(mat, dtype=float))
        if any(isinstance(v, (str, bytes)) for v in np.ravel(np.asarray(mat, dtype=object))):
            raise TypeError
    except (TypeError, ValueError, OverflowError):
        raise GainError(f"{name} must be a number or a {size}x{size} matrix, got {mat!r}") from None
    if arr.shape == (1, 1) and size > 1:
        arr = arr[0, 0] * np.eye(size)
    if arr.shape != (size, size):
        raise GainError(f"{name} must be {size}x{size}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise GainError(f"{name} must be finite, got {arr.tolist()}")
    if not np.allclose(arr, arr.T, atol=1e-12):
        raise GainError(f"{name} must be symmetric, got {arr.tolist()}")
    eig = np.linalg.eigvalsh(arr)
    if semidefinite and eig.min() < 0:
        raise GainError(f"{name} must be positive semidefinite; its smallest eigenvalue is {eig.min():.4g}")
    if not semidefinite and eig.min() <= 0:
        raise GainError(f"{name} must be positive definite; its smallest eigenvalue is {eig.min():.4g}")
    return arr


@dataclass(frozen=True, eq=False)
class CustomLaws(Controller):
    """A controller with replaced laws but its base's closed-loop claim (see ``with_laws``)."""

    base: Controller
    u_override: Matrix | None
    xi_dot_override: Matrix | None

    def __post_init__(self):
        object.__setattr__(self, "design", self.base.design)

    @property
    def key(self):  # type: ignore[override]
        return self.base.key + " (modified laws)"

    @property
    def storage_name(self):  # type: ignore[override]
        return self.base.storage_name

    @property
    def storage_label(self):  # type: ignore[override]
        return self.base.storage_label

    @property
    def equations(self):  # type: ignore[override]
        return self.base.equations

    @property
    def state_symbols(self):
        return self.base.state_symbols

    @property
    def uncertain_names(self):
        return self.base.uncertain_names

    @property
    def uncertain_symbols(self):
        return self.base.uncertain_symbols

    def default_xi0(self):
        return self.base.default_xi0()

    def default_theta_range(self):
        return self.base.default_theta_range()

    def subs(self):
        return self.base.subs()

    def u_law(self):
        return self.u_override if self.u_override is not None else self.base.u

    def xi_dot_law(self):
        return self.xi_dot_override if self.xi_dot_override is not None else self.base.xi_dot

    def closed_loop(self):
        return self.base.closed_loop()

    def _field_with_laws(self, u, xi_dot):
        return self.base._field_with_laws(u, xi_dot)

    def storage(self):
        return self.base.storage()
