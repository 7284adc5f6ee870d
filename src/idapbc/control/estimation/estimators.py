"""Parameter estimators on the filtered regression ``y = Phi_f vartheta`` (docs/estimation.md).

All of them use the normalised pair ``y / m``, ``Phi_f / m`` with ``m^2 = eps + |Phi_f|^2`` (written
``y``, ``Phi_f`` below and in the code's ``Estimator.y``, ``Estimator.Phi_f``).

* :class:`GradientEstimator`: ``theta' = gamma Phi_f^T (y - Phi_f theta)``, the gradient kind of the
  paper's laws (it converges only under persistent excitation);
* :class:`DREMEstimator`: Kreisselmeier regressor extension
  ``Y_e' = -a Y_e + phi y``, ``Phi_e' = -a Phi_e + phi phi^T`` (``phi = Phi_f^T``), mixing by the
  adjugate ``Delta = det Phi_e``, ``Y = adj(Phi_e) Y_e = Delta vartheta``, decoupled scalar updates
  ``theta_i' = gamma Delta (Y_i - Delta theta_i)`` (Aranovskiy et al., IEEE TAC 2017) and the
  finite-time estimate ``theta_FT = (theta - w theta0) / (1 - w)``, ``w' = -gamma Delta^2 w``,
  ``w(0) = 1``, used once ``w <= 1 - mu`` (Ortega et al., interval excitation);
* :class:`ConcurrentEstimator`: ``theta' = gamma [Phi_f^T (y - Phi_f theta) + S_y - S theta]`` with the
  recorded stack sums ``S = sum_j phi_j phi_j^T``, ``S_y = sum_j phi_j y_j``; the stack is kept by
  :func:`idapbc.sim.stack.simulate_with_stack` (a point is recorded when it raises the
  smallest eigenvalue of S, see there).

Each estimator is a set of states with symbolic rates (so that it runs inside
:func:`idapbc.sim.runner` as part of a controller's xi) and exposes its excitation signal.

Estimators are found through the registry (:func:`idapbc.core.registry.register_estimator`, the
built-in ones in :mod:`idapbc.control.controllers`): a new one subclasses :class:`Estimator`,
defines :meth:`~Estimator.correction` and :meth:`~Estimator.excitation` and registers its key, class
and gains (docs/extending.md, "A toy estimator").  :data:`ESTIMATORS` is the registered classes by key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import sympy as sp

from idapbc.control.estimation.noise import NoiseModel
from idapbc.control.estimation.regression import FilteredRegression, _positive
from idapbc.core.lambdify import numpy_function
from idapbc.core.symbolic import Matrix
from idapbc.errors import GainError


@dataclass(frozen=True, eq=False)
class Estimator:
    """Common part: filters (``FilteredRegression``), optional measurement noise, a clock.

    ``own_estimate``: whether the estimator keeps its own estimate states ``theta`` (True for a
    stand-alone / certainty-equivalence estimator; False when a composite controller owns the
    estimate and only uses :meth:`correction`).
    """

    filtered: FilteredRegression
    gamma: float = 1.0
    noise: NoiseModel | None = None
    own_estimate: bool = True
    theta_symbols: tuple = field(default=())  # names of the estimate states, default "<name>_hat"
    eps: float | None = 1e-6
    name = ""
    error_gain_name = "-d correction / d theta_hat"  # how reports write error_gain()

    def __post_init__(self):
        object.__setattr__(self, "gamma", _positive("gamma (estimator gain)", self.gamma))
        if self.eps is not None:
            object.__setattr__(self, "eps", _positive("eps (normalisation floor)", self.eps))
        if not self.theta_symbols:
            object.__setattr__(self, "theta_symbols", tuple(sp.Symbol(f"{t.name}_hat", real=True)
                                                            for t in self.regression.theta))
        if self.noise is not None and not isinstance(self.noise, NoiseModel):
            raise GainError(f"noise must be a NoiseModel or None, got {type(self.noise).__name__}")

    @property
    def regression(self):
        return self.filtered.regression

    @property
    def system(self):
        return self.filtered.system

    @property
    def n_theta(self) -> int:
        return self.regression.n_theta

    @cached_property
    def clock(self) -> tuple:
        return (sp.Symbol("tau_noise", real=True),) if self.noise is not None else ()

    @cached_property
    def theta(self) -> Matrix:
        return Matrix(list(self.theta_symbols))

    # measured q, p: true values plus the noise signal of the clock state
    @cached_property
    def measured(self) -> tuple[Matrix, Matrix]:
        s = self.system
        if self.noise is None:
            return Matrix(s.q), Matrix(s.p)
        nq, np_ = self.noise.signals(self.clock[0], s.n)
        return Matrix(Matrix(s.q) + nq), Matrix(Matrix(s.p) + np_)

    @cached_property
    def m2(self) -> sp.Expr:
        """Normalisation ``m^2 = eps + |Phi_f|_F^2`` (1 when eps is None): the estimators use
        ``y / m`` and ``Phi_f / m``, so that their rates do not depend on the units of the regressor;
        regressors with ``|Phi_f|^2 << eps`` count as no excitation."""
        if self.eps is None:
            return sp.Integer(1)
        return self.eps + sum(v ** 2 for v in self.filtered.Phi_f)

    @cached_property
    def y(self) -> Matrix:
        """Normalised measured output ``y / m``."""
        return Matrix(self.filtered.y_measured(self.measured[1], self.measured[0]) / sp.sqrt(self.m2))

    @cached_property
    def Phi_f(self) -> Matrix:
        """Normalised filtered regressor ``Phi_f / m`` (n x l)."""
        return Matrix(self.filtered.Phi_f / sp.sqrt(self.m2))

    # ------------------------------------------------------------------ to override
    def extension_states(self) -> tuple:
        return ()

    def extension_rates(self) -> Matrix:
        return Matrix.zeros(0, 1)

    def correction(self, theta: Matrix) -> Matrix:
        """The estimation-error term that drives ``theta`` (l x 1)."""
        raise NotImplementedError

    def error_gain(self) -> Matrix:
        """``C`` with ``correction(theta_hat) = -C (theta_hat - theta)`` on the filters' invariant
        manifold (l x l; the certificate's extra damping).  Default: ``-d correction / d theta_hat``,
        exact for a correction affine in ``theta_hat``."""
        return Matrix(-self.correction(self.theta).jacobian(list(self.theta)))

    def extra_states(self) -> tuple:
        """States after the estimate (DREM's w and theta0)."""
        return ()

    def extra_rates(self) -> Matrix:
        return Matrix.zeros(0, 1)

    def excitation(self) -> sp.Expr:
        """Scalar excitation signal (DREM: Delta; gradient: lambda_min proxy det(Phi_f^T Phi_f);
        concurrent: det(S))."""
        raise NotImplementedError

    @property
    def excitation_name(self) -> str:
        return "excitation"

    # ------------------------------------------------------------------ assembled
    @cached_property
    def states(self) -> tuple:
        own = tuple(self.theta_symbols) if self.own_estimate else ()
        return tuple(self.filtered.states) + self.extension_states() + own + self.extra_states() + self.clock

    def rates(self, u: Matrix) -> Matrix:
        """Rates of :attr:`states` given the applied input u (expression)."""
        q_m, p_m = self.measured
        parts = [self.filtered.rates(u, q_m, p_m), self.extension_rates()]
        if self.own_estimate:
            parts.append(Matrix(self.gamma * self.correction(self.theta)))
        parts.append(self.extra_rates())
        if self.clock:
            parts.append(Matrix([1]))
        return Matrix.vstack(*[p for p in parts if p.rows])

    def estimate(self) -> Matrix:
        """The estimate used by a certainty-equivalence controller (l x 1)."""
        return self.theta

    def default_state(self, theta0, x0=None) -> list:
        s = self.system
        q0 = np.zeros(s.n) if x0 is None else np.asarray(x0[:s.n], float)
        p0 = np.zeros(s.n) if x0 is None else np.asarray(x0[s.n:2 * s.n], float)
        if self.noise is not None:
            nq, np_ = self.noise.values(0.0, s.n)
            # momentum from q: p is not measured, its filters start from x0's p (the stated initial condition)
            q0, p0 = q0 + nq, (p0 if self.filtered.momentum == "q" else p0 + np_)
        out = self.filtered.consistent_state(q0, p0) + [0.0] * len(self.extension_states())
        if self.own_estimate:
            out += [float(v) for v in theta0]
        out += self.extra_default(theta0)
        out += [0.0] * len(self.clock)
        return out

    def extra_default(self, theta0) -> list:
        return []

    # ------------------------------------------------------------------ numeric outputs
    def output_functions(self, state_symbols: tuple) -> dict:
        """NumPy functions of the controller state vector xi for the outputs (excitation, estimate,
        and for DREM the finite-time estimate)."""
        xs = list(state_symbols)
        out = {self.excitation_name: numpy_function([xs], self.excitation())}
        if self.own_estimate:
            out["estimate"] = numpy_function([xs], self.estimate())
        return out


@dataclass(frozen=True, eq=False)
class GradientEstimator(Estimator):
    """``theta' = gamma Phi_f^T (y - Phi_f theta)``."""

    name = "gradient"
    error_gain_name = "Phi_f^T Phi_f"

    def correction(self, theta):
        return Matrix(self.Phi_f.T * (self.y - self.Phi_f * theta))

    def excitation(self):
        return sp.Matrix(self.Phi_f.T * self.Phi_f).det()

    def error_gain(self):
        return Matrix(self.Phi_f.T * self.Phi_f)

    @property
    def excitation_name(self):
        return "det(Phi_f^T Phi_f)"


@dataclass(frozen=True, eq=False)
class DREMEstimator(Estimator):
    """DREM with Kreisselmeier's extension (module docstring).

    a: forgetting rate of the extension (> 0); mu in (0, 1): finite-time threshold.
    """

    a: float = 1.0
    mu: float = 0.05

    name = "drem"
    error_gain_name = "Delta^2"

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "a", _positive("a (extension forgetting rate)", self.a))
        if not (0.0 < float(self.mu) < 1.0):
            raise GainError(f"mu (finite-time threshold) must be in (0, 1), got {self.mu!r}")
        object.__setattr__(self, "mu", float(self.mu))

    @cached_property
    def Y_e(self) -> Matrix:
        return Matrix([sp.Symbol(f"Ye_{i + 1}", real=True) for i in range(self.n_theta)])

    @cached_property
    def Phi_e(self) -> Matrix:
        return Matrix(self.n_theta, self.n_theta, [sp.Symbol(f"Phie_{i + 1}_{j + 1}", real=True)
                                       for i in range(self.n_theta) for j in range(self.n_theta)])

    @cached_property
    def w(self) -> Matrix:
        return Matrix([sp.Symbol(f"w_{t.name}", real=True) for t in self.regression.theta])

    @cached_property
    def theta0(self) -> Matrix:
        return Matrix([sp.Symbol(f"{t.name}_hat0", real=True) for t in self.regression.theta])

    def extension_states(self):
        return tuple(self.Y_e) + tuple(self.Phi_e)

    def extension_rates(self):
        phi = self.Phi_f.T
        dY = -self.a * self.Y_e + phi * self.y
        dP = -self.a * self.Phi_e + phi * phi.T
        return Matrix.vstack(Matrix(dY), Matrix(list(dP)))

    @cached_property
    def Delta(self) -> sp.Expr:
        return sp.Matrix(self.Phi_e).det() if self.n_theta > 1 else self.Phi_e[0, 0]

    @cached_property
    def Y(self) -> Matrix:
        adj = sp.Matrix(self.Phi_e).adjugate() if self.n_theta > 1 else sp.Matrix([[1]])
        return Matrix(adj * self.Y_e)

    def correction(self, theta):
        return Matrix(self.Delta * (self.Y - self.Delta * theta))

    def error_gain(self):
        return Matrix(self.Delta ** 2 * sp.eye(self.n_theta))

    def excitation(self):
        return self.Delta

    @property
    def excitation_name(self):
        return "Delta"

    def extra_states(self):
        return (tuple(self.w) + tuple(self.theta0)) if self.own_estimate else ()

    def extra_rates(self):
        if not self.own_estimate:
            return Matrix.zeros(0, 1)
        return Matrix.vstack(Matrix(-self.gamma * self.Delta ** 2 * self.w), Matrix.zeros(self.n_theta, 1))

    def extra_default(self, theta0):
        return ([1.0] * self.n_theta + [float(v) for v in theta0]) if self.own_estimate else []

    def finite_time_estimate(self) -> Matrix:
        """``(theta - w theta0) / (1 - w)`` once ``w <= 1 - mu``, else ``theta`` (per entry)."""
        out = []
        for th, w, t0 in zip(self.theta, self.w, self.theta0):
            ft = (th - w * t0) / sp.Max(1 - w, self.mu)
            out.append(sp.Piecewise((ft, w <= 1 - self.mu), (th, True)))
        return Matrix(out)

    def output_functions(self, state_symbols):
        out = super().output_functions(state_symbols)
        if self.own_estimate:
            out["finite_time_estimate"] = numpy_function([list(state_symbols)], self.finite_time_estimate())
        return out


@dataclass(frozen=True, eq=False)
class ConcurrentEstimator(Estimator):
    """Concurrent learning; the stack sums S, S_y are states with zero rate that the stack
    driver (:mod:`idapbc.sim.stack`) sets at recording instants."""

    stack_size: int = 20
    record_every: float = 0.1

    name = "concurrent"
    error_gain_name = "Phi_f^T Phi_f + S"

    def __post_init__(self):
        super().__post_init__()
        if not (isinstance(self.stack_size, (int, np.integer)) and self.stack_size >= self.n_theta):
            raise GainError(f"stack_size must be an integer >= {self.n_theta} (the number of unknowns), "
                            f"got {self.stack_size!r}")
        object.__setattr__(self, "record_every", _positive("record_every (stack sampling period)",
                                                           self.record_every))

    @cached_property
    def S(self) -> Matrix:
        return Matrix(self.n_theta, self.n_theta, [sp.Symbol(f"S_{i + 1}_{j + 1}", real=True)
                                       for i in range(self.n_theta) for j in range(self.n_theta)])

    @cached_property
    def S_y(self) -> Matrix:
        return Matrix([sp.Symbol(f"Sy_{i + 1}", real=True) for i in range(self.n_theta)])

    def extension_states(self):
        return tuple(self.S) + tuple(self.S_y)

    def extension_rates(self):
        return Matrix.zeros(self.n_theta * self.n_theta + self.n_theta, 1)

    def correction(self, theta):
        return Matrix(self.Phi_f.T * (self.y - self.Phi_f * theta) + self.S_y - self.S * theta)

    def error_gain(self):
        return Matrix(self.Phi_f.T * self.Phi_f + self.S)

    def excitation(self):
        return sp.Matrix(self.S).det() if self.n_theta > 1 else self.S[0, 0]

    @property
    def excitation_name(self):
        return "lambda_min(S)" if self.n_theta == 1 else "det(S)"


def __getattr__(name: str):
    if name == "ESTIMATORS":  # the registered estimator classes by key (built on access)
        from idapbc.core.registry import estimators

        return {k: e.cls for k, e in estimators().items()}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
