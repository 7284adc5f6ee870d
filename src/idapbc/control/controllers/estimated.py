"""Controllers driven by the estimators of :mod:`idapbc.control.estimation` (docs/estimation.md).

* ``mode="ce"``: certainty-equivalence IDA-PBC: the control law of the base controller
  (Prop. 1's for friction, which compensates ``Psi2 r_hat``; Prop. 2's ``design.u`` with
  ``theta_hat`` for the potential) with the estimator's estimate in place of the unknown.
  The estimate has its own dynamics (filters, extension, decoupled updates);
* ``mode="composite"``: the base controller (Props. 1, 2 or 3) with the composite update

      theta_hat' = (paper's adaptive term) + k Gamma c(theta_hat)

  where ``c`` is the estimator's estimation-error term (DREM: ``Delta (Y - Delta theta_hat)``;
  gradient: ``Phi_f^T (y - Phi_f theta_hat)``; concurrent: that plus ``S_y - S theta_hat``).

State xi = (controller estimate, estimator states).  Certification: see :meth:`certify`; the
closed loop is a cascade (the estimator's error is autonomous given the regressor), not a
single PCH system on the whole state, and the report says so.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from functools import cached_property
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from idapbc.control.controllers.adaptive_friction import AdaptiveFriction
from idapbc.control.controllers.adaptive_potential import AdaptivePotential
from idapbc.control.controllers.adaptive_potential_st import AdaptivePotentialST
from idapbc.control.controllers.base import ClosedLoopPCH, Controller
from idapbc.control.estimation.estimators import ConcurrentEstimator, DREMEstimator, Estimator
from idapbc.control.estimation.noise import NoiseModel
from idapbc.control.estimation.regression import FilteredRegression, build_regression
from idapbc.core import registry
from idapbc.core.lambdify import numpy_function
from idapbc.core.symbolic import Matrix
from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.design.verification import Check, VerificationReport
from idapbc.errors import CertificationError, GainError

BASES = ("adaptive-friction", "adaptive-potential", "adaptive-potential-st")
MODES = ("ce", "composite")
#: The command line's flat spelling of a NoiseModel (turned into ``noise`` by make_estimated_controller).
FLAT_NOISE = ("noise_q", "noise_p", "noise_seed")


@dataclass(frozen=True, eq=False)
class EstimatedController(Controller):
    """IDA-PBC driven by an estimator (module docstring).

    Parameters
    ----------
    design: verified IDA-PBC design (constant Md, J2 = 0, as Props. 1-3 need).
    base: ``adaptive-friction`` (unknown matched friction) or ``adaptive-potential(-st)``
        (unknown potential parameters ``uncertain``).
    mode: ``ce`` or ``composite``.
    estimator: a registered estimator key (:func:`idapbc.core.registry.register_estimator`; built in:
        ``gradient``, ``drem``, ``concurrent``); its class is looked up in the registry.
    eps: normalisation floor of the regressor (``m^2 = eps + |Phi_f|^2``; None: no normalisation).
    lam: filter bandwidth lambda of ``lambda / (s + lambda)`` (rad/s).
    filter_order: k, filter every signal by ``(lambda / (s + lambda))^k`` (k >= 2: no direct
        feedthrough of the measured p into y; docs/estimation.md §2.1).
    q_momentum: take the momentum in y from the measured q (``p = d/dt (M q)``: constant M and a p-free
        regression only, filter_order >= 2) instead of the measured p (docs/estimation.md §2.1).
    gamma: estimator gain.  a: DREM extension forgetting rate.  mu: DREM finite-time threshold.
    finite_time: (CE with DREM) drive the controller with the finite-time estimate; default (None):
        True for CE with DREM (the variant that converges under interval excitation), else False.
    composite_gain: k of the composite update.  adaptation_gain: the paper's Gamma.
    psi1_gain: K1 of ``Psi1 = G K1 G^T M^-1`` (Props. 1 and 3; default 0).
    theta_hat0: initial estimate (friction: 0; potential: half the nominal value).
    noise: :class:`NoiseModel` on the estimator's measured q, p (None: noise-free).
    stack_size, record_every: concurrent learning stack (see idapbc.sim.stack).
    estimator_options: further registered gains of the estimator that have no field here (a plugin
        estimator's own gains), passed to its class by name.
    """

    if TYPE_CHECKING:  # set in __post_init__ (not dataclass fields)
        _base: Any
        _est: Any

    design: IDAPBCDesign
    base: str = "adaptive-friction"
    mode: str = "ce"
    estimator: str = "drem"
    eps: float | None = 1e-6
    lam: float = 5.0
    gamma: float = 1.0
    a: float = 1.0
    filter_order: int = 1
    q_momentum: bool = False
    mu: float = 0.05
    finite_time: bool | None = None
    composite_gain: float = 1.0
    adaptation_gain: float = 1.0
    psi1_gain: object = None
    uncertain: Sequence[str] = ("theta",)
    theta_hat0: object = None
    noise: NoiseModel | None = None
    stack_size: int = 20
    record_every: float = 0.1
    estimator_options: Mapping[str, Any] = field(default_factory=dict)
    equations = "docs/estimation.md (cascade of Props. 1-3 / IDA-PBC and an estimator)"
    # named generically in reports: the cascade is certified by a cascade argument, not one PCH storage
    storage_label = "closed-loop storage"

    def __post_init__(self):
        if self.base not in BASES:
            raise GainError(f"base must be one of {', '.join(BASES)}, got {self.base!r}")
        if self.mode not in MODES:
            raise GainError(f"mode must be 'ce' or 'composite', got {self.mode!r}")
        found = registry.estimators()
        if self.estimator not in found:
            raise GainError(f"estimator must be one of {', '.join(found)}, got {self.estimator!r}")
        entry = found[self.estimator]
        if entry.controllers and self.base not in entry.controllers:
            raise GainError(f"the {self.estimator} estimator does not drive {self.base}; it drives "
                            f"{', '.join(entry.controllers)}")
        est_cls = entry.cls
        drem = isinstance(est_cls, type) and issubclass(est_cls, DREMEstimator)
        if self.finite_time is None:
            object.__setattr__(self, "finite_time", drem and self.mode == "ce")
        if self.finite_time and (not drem or self.mode != "ce"):
            raise GainError("finite_time=True needs estimator='drem' and mode='ce' (the finite-time "
                            "estimate is built from DREM's own decoupled estimate)")
        object.__setattr__(self, "uncertain", tuple(self.uncertain))
        ag = self.adaptation_gain
        if self.base == "adaptive-friction":
            base = AdaptiveFriction(self.design, gamma=ag, psi1_gain=self.psi1_gain)
            reg = build_regression(self.design.system, friction=True)
        else:
            cls = AdaptivePotentialST if (self.base == "adaptive-potential-st" and self.mode == "composite") \
                else AdaptivePotential
            kw = {"psi1_gain": self.psi1_gain} if cls is AdaptivePotentialST else {}
            if cls is AdaptivePotential and self.psi1_gain not in (None, 0, 0.0):
                raise GainError("psi1_gain is a gain of Props. 1 and 3; the CE / Prop. 2 law has no Psi1")
            base = cls(self.design, uncertain=self.uncertain, gamma=ag, theta_hat0=self.theta_hat0, **kw)
            reg = build_regression(self.design.system, potential=base.uncertain_names)
        if tuple(reg.theta) != tuple(base.uncertain_symbols):  # pragma: no cover - internal consistency
            raise GainError("internal: the regression's unknowns differ from the controller's")
        object.__setattr__(self, "_base", base)
        kw = {"gamma": self.gamma, "eps": self.eps, "noise": self.noise, "own_estimate": self.mode == "ce",
              "theta_symbols": base.state_symbols} | self._estimator_keywords(entry, est_cls)
        if not isinstance(self.q_momentum, (bool, np.bool_)):
            raise GainError(f"q_momentum must be True or False, got {self.q_momentum!r}")
        object.__setattr__(self, "q_momentum", bool(self.q_momentum))
        filt = FilteredRegression(reg, self.lam, order=self.filter_order, momentum="q" if self.q_momentum else "p")
        est = est_cls(filt, **kw)
        if not isinstance(est, Estimator):
            raise GainError(f"the {self.estimator} estimator's class {type(est).__name__} is not an "
                            "idapbc.control.estimation.estimators.Estimator")
        object.__setattr__(self, "_est", est)
        object.__setattr__(self, "filter_order", est.filtered.order)
        try:
            k = float(self.composite_gain)
        except (TypeError, ValueError):
            raise GainError(f"composite_gain must be a number >= 0, got {self.composite_gain!r}") from None
        if not (np.isfinite(k) and k >= 0):
            raise GainError(f"composite_gain must be a finite number >= 0, got {self.composite_gain!r}")
        object.__setattr__(self, "composite_gain", k)
        if self.theta_hat0 is not None:
            th0 = np.atleast_1d(np.asarray(self.theta_hat0, dtype=float))
            if th0.size != reg.n_theta or not np.all(np.isfinite(th0)):
                raise GainError(f"theta_hat0 must be {reg.n_theta} finite numbers, got {self.theta_hat0!r}")
            object.__setattr__(self, "theta_hat0", th0)

    def _estimator_keywords(self, entry, est_cls) -> dict:
        """The registered gains the estimator class takes, by name: a field's value here, else the
        :attr:`estimator_options` value or the registered default.  A registered gain that neither
        the class nor this controller takes is an error (a registration mistake)."""
        takes = set(inspect.signature(est_cls).parameters)
        own = {f.name for f in fields(self)}
        names = {g.name for g in entry.gains}
        opts = dict(self.estimator_options)
        bad = sorted(set(opts) - (names - own))
        if bad:
            raise GainError(f"the {self.estimator} estimator does not take {', '.join(bad)} as an "
                            f"estimator option; it takes {', '.join(sorted(names - own)) or 'none'}")
        kw = {}
        for g in entry.gains:
            if g.name in ("gamma", "eps", "noise") or g.name in FLAT_NOISE:
                continue
            if g.name in takes:
                value = getattr(self, g.name) if g.name in own else opts.get(g.name, g.default)
                if g.name in own or value is not None:
                    kw[g.name] = value
            elif g.name not in own:
                raise GainError(f"the {self.estimator} estimator declares the gain {g.name}, which neither "
                                f"{est_cls.__name__} nor EstimatedController takes")
        return kw

    # ------------------------------------------------------------------ structure
    @property
    def key(self):  # type: ignore[override]
        return f"{self.base}+{self.estimator}" + ("" if self.mode == "composite" else "-ce") + \
            ("-ft" if self.finite_time else "")

    @property
    def base_controller(self) -> Controller:
        return self._base

    @property
    def estimator_object(self) -> Estimator:
        return self._est

    @property
    def uncertain_names(self):
        return self._base.uncertain_names

    @property
    def uncertain_symbols(self):
        return self._base.uncertain_symbols

    @cached_property
    def state_symbols(self):
        own = tuple(self._base.state_symbols) if self.mode == "composite" else ()
        return own + tuple(self._est.states)

    def default_theta_range(self):
        return self._base.default_theta_range()

    def subs(self):
        return self._base.subs()

    def theta0(self) -> np.ndarray:
        if self.theta_hat0 is not None:
            return np.asarray(self.theta_hat0, dtype=float)
        return np.asarray(self._base.default_xi0(), dtype=float)

    def default_xi0(self, x0=None, theta_hat0=None) -> np.ndarray:
        """Initial xi; pass ``x0`` for filters consistent with a nonzero initial momentum, and
        ``theta_hat0`` for another initial estimate than the controller's."""
        th0 = self.theta0() if theta_hat0 is None else np.atleast_1d(np.asarray(theta_hat0, dtype=float))
        if th0.size != self._est.n_theta:
            raise GainError(f"theta_hat0 must be {self._est.n_theta} numbers, got {th0.size}")
        own = list(th0) if self.mode == "composite" else []
        return np.asarray(own + self._est.default_state(th0, x0), dtype=float)

    def gain_values(self):
        return {"mode": self.mode, "estimator": self.estimator, "eps": self.eps, "lam": self.lam,
                "filter_order": self.filter_order, "q_momentum": self.q_momentum,
                "gamma": self._est.gamma,
                "a": self.a, "mu": self.mu, "finite_time": self.finite_time,
                "composite_gain": self.composite_gain, "base": self._base.gain_values(),
                "noise": None if self.noise is None else vars(self.noise)} | \
            ({"estimator_options": dict(self.estimator_options)} if self.estimator_options else {})

    # ------------------------------------------------------------------ laws
    def u_law(self) -> Matrix:
        u = Matrix(self._base.u_law())
        if self.finite_time:
            assert isinstance(self._est, DREMEstimator)
            u = Matrix(u.xreplace(dict(zip(self._base.state_symbols, self._est.finite_time_estimate()))))
        return u

    def xi_dot_law(self) -> Matrix:
        est_rates = self._est.rates(self.u)
        if self.mode == "ce":
            return est_rates
        th = Matrix(list(self._base.state_symbols))
        Gam = Matrix(np.atleast_2d(self._base.gamma).tolist())
        upd = Matrix(self._base.xi_dot_law() + self.composite_gain * Gam * self._est.correction(th))
        return Matrix.vstack(upd, est_rates)

    def _field_with_laws(self, u, xi_dot):
        s = self.system
        if self.base == "adaptive-friction":
            r = sp.diag(*self.uncertain_symbols)
            return Matrix.vstack(s.vector_field(list(u), s.G * r * s.G.T), xi_dot)
        return Matrix.vstack(s.vector_field(list(u)), xi_dot)

    def storage(self):
        """The base controller's storage (H_z of eq. 22 / Hd of eq. 37 / H_z of Prop. 3)."""
        return self._base.storage()

    # ------------------------------------------------------------------ claims
    def _extra_damping(self) -> Matrix:
        """``C`` with ``c(theta_hat) = -C (theta_hat - theta)`` on the invariant manifold."""
        return Matrix(self._est.error_gain())

    def closed_loop(self) -> ClosedLoopPCH:
        """Composite mode: the base form with the extra block ``-k Gamma C Gamma`` (valid on the
        invariant manifold of the filters, see :meth:`certify`).  CE mode has no such form."""
        if self.mode == "ce":
            raise CertificationError(
                f"the certainty-equivalence loop {self.key} is not one PCH system: its estimate error obeys "
                "its own autonomous dynamics (a cascade, docs/estimation.md §4); use certify(), which checks "
                "the cascade argument")
        pch = self._base.closed_loop()
        n = self.system.n
        Gam = Matrix(np.atleast_2d(self._base.gamma).tolist())
        F = sp.Matrix(pch.F)  # mutable copy
        extra = -self.composite_gain * Gam * self._extra_damping() * Gam
        F[2 * n:, 2 * n:] = F[2 * n:, 2 * n:] + extra
        F = Matrix(F)
        blocks = tuple((name + " + composite", idx, cond) if min(idx) >= 2 * n else (name, idx, cond)
                       for name, idx, cond in pch.blocks)
        return ClosedLoopPCH(self.system.x + self.state_symbols, pch.theta, pch.z, pch.z_map, pch.Hz, F,
                             blocks, pch.equation + " + composite term, on the filter manifold")

    def sample_points(self, count, seed=0, *, p_scale=2.0, xi_scale=1.0, theta_range=None):
        """Random (q, p, xi, theta) on the invariant manifold ``y = Phi_f theta``,
        ``Y_e = Phi_e theta``, ``S_y = S theta`` (Phi_e and S positive semidefinite)."""
        X = super().sample_points(count, seed, p_scale=p_scale, xi_scale=xi_scale, theta_range=theta_range)
        return self._onto_manifold(X, seed)

    def _onto_manifold(self, X, seed):
        e, s = self._est, self.system
        n, nt = s.n, e.n_theta
        rng = np.random.default_rng(seed + 1)
        idx = {v: 2 * n + i for i, v in enumerate(self.state_symbols)}
        th = X[:, -nt:]
        fr = e.filtered
        # a_j = lambda (P_{j-1} - P_j) - Phi_j theta depends on momentum and Phi stages only
        xs = list(s.x) + list(self.state_symbols)
        tsym = list(self.uncertain_symbols)
        for A, expr in zip(fr.a_stages, fr.manifold_a(tsym)):
            f = numpy_function([xs, tsym], Matrix(expr).subs(self.subs()))
            af = np.asarray(f(X[:, :len(xs)], th)).reshape(X.shape[0], -1)
            for j, v in enumerate(A):
                X[:, idx[v]] = af[:, j]
        if isinstance(e, (DREMEstimator, ConcurrentEstimator)):
            A = rng.normal(size=(X.shape[0], nt, nt))
            P = np.einsum("kij,klj->kil", A, A)
            Pm, Ym = (e.Phi_e, e.Y_e) if isinstance(e, DREMEstimator) else (e.S, e.S_y)
            for k, v in enumerate(Pm):
                X[:, idx[v]] = P[:, k // nt, k % nt]
            Yv = np.einsum("kij,kj->ki", P, th)
            for j, v in enumerate(Ym):
                X[:, idx[v]] = Yv[:, j]
        if isinstance(e, DREMEstimator) and self.mode == "ce":
            for v in e.w:
                X[:, idx[v]] = rng.uniform(0.0, 1.0, size=X.shape[0])
        return X

    def certify(self, *, samples: int = 60, seed: int = 0, tol: float = 1e-9, symbolic: bool = False,
                raise_on_failure: bool = True) -> VerificationReport:
        """Check the cascade argument of docs/estimation.md (not a single PCH certificate):

        1. the regression is the plant's momentum equation (symbolic);
        2. the filter residual ``eps = y - Phi_f theta`` obeys ``eps' = -lambda eps`` (at random states);
        3. (DREM) the extension error ``E = Y_e - Phi_e theta`` obeys ``E' = -a E + phi eps``;
        4. on the invariant manifold (eps = 0, E = 0) the estimator's error is autonomous:
           DREM ``e' = -gamma Delta^2 e``, gradient ``e' = -gamma Phi_f^T Phi_f e``, concurrent
           ``e' = -gamma (Phi_f^T Phi_f + S) e`` (CE mode);
        5. CE: the base controller's own certificate (its u law is the one applied, so at
           ``theta_hat = theta`` the (q, p) loop is the base's PCH form);
           composite: the base form plus ``-k Gamma C Gamma`` holds on the manifold (``Controller.certify``
           at manifold samples).
        Measurement noise breaks 2-4 by design; certify the noise-free controller.
        """
        if self.noise is not None:
            raise CertificationError("certify() checks the noise-free closed loop; build the controller with "
                                     "noise=None (noise enters the estimator only, docs/estimation.md §6)")
        e, s = self._est, self.system

        checks: list[Check] = []
        e.regression.verify()
        checks.append(Check("regression p' = a + Phi theta is the plant's momentum equation", "estimation.md §1",
                            True, "0 (simplified)", True))
        field_ = self.certification_field()
        xs = list(self.system.x) + list(self.state_symbols)
        theta = list(self.uncertain_symbols)
        sub = self.subs()
        X = super().sample_points(samples, seed)
        Xm = self._onto_manifold(X.copy(), seed)
        nx = len(xs)

        def evaluate(expr, rows):
            f = numpy_function([xs, theta], Matrix(expr).subs(sub))
            return np.asarray(f(rows[:, :nx], rows[:, nx:])).reshape(rows.shape[0], -1)

        def deriv(vec):
            return Matrix([sum(sp.diff(c, v) * d for v, d in zip(xs, field_)) for c in vec])

        def add(name, eq, resid_expr, scale_expr, rows, detail):
            r = evaluate(resid_expr, rows)
            sc = np.maximum(np.abs(evaluate(scale_expr, rows)).max(axis=1), 1.0)
            rel = np.abs(r).max(axis=1) / sc
            w = int(np.argmax(rel))
            checks.append(Check(name, eq, bool(np.all(np.isfinite(rel)) and rel[w] <= tol),
                                numeric_worst=float(rel[w]), numeric_scale=float(sc[w]), detail=detail))

        th = Matrix(theta)
        eps_stages = e.filtered.stage_residuals(th)
        eps = eps_stages[-1]
        lam_f = e.filtered.lam
        prev = [Matrix.zeros(s.n, 1)] + eps_stages[:-1]
        d_eps = Matrix.vstack(*[deriv(ej) for ej in eps_stages])
        add("filter residual eps' = -lambda eps" + ("" if len(eps_stages) == 1 else
            " (per stage: eps_j' = -lambda eps_j + lambda eps_{j-1})"), "estimation.md §2",
            d_eps + lam_f * Matrix.vstack(*eps_stages) - lam_f * Matrix.vstack(*prev),
            Matrix.vstack(d_eps, Matrix.vstack(*eps_stages) * lam_f), X, "relative, at random states")
        if isinstance(e, DREMEstimator):
            E = Matrix(e.Y_e - e.Phi_e * th)
            add("extension error E' = -a E + phi eps", "estimation.md §3",
                deriv(E) + e.a * E - e.Phi_f.T * eps / sp.sqrt(e.m2), Matrix.vstack(deriv(E), e.a * E), X, "relative, at random states")
        C = self._extra_damping()
        if self.mode == "ce":
            err = Matrix(list(self._base.state_symbols)) - th
            rate = deriv(Matrix(list(self._base.state_symbols)))
            add("estimate error autonomous on the manifold: e' = -gamma C e", "estimation.md §4",
                rate + e.gamma * C * err, rate, Xm, f"C = {e.error_gain_name}")
            base_rep = self._base.certify(samples=samples, seed=seed, raise_on_failure=False)
            checks.append(Check(f"base {self._base.key} closed loop ({base_rep.checks[0].equation}) with the applied u law",
                                base_rep.checks[0].equation, base_rep.passed,
                                detail="; ".join(c.name for c in base_rep.failures()) or
                                "all checks of the base certificate pass"))
            subject = f"{self.key} on {s.name}: cascade argument (docs/estimation.md §4), not a single PCH certificate"
        else:
            rep = Controller.certify(self, samples=samples, seed=seed, tol=tol, symbolic=symbolic,
                                     raise_on_failure=False)
            checks.extend(rep.checks)
            subject = (f"{self.key} on {s.name}: composite PCH form on the filter manifold plus its exponential "
                       "attractivity (cascade, docs/estimation.md §5)")
        report = VerificationReport(subject, tuple(checks))
        if raise_on_failure and not report.passed:
            raise CertificationError(f"{subject} fails:\n" + "\n".join("  " + c.line() for c in report.failures()))
        return report

    # ------------------------------------------------------------------ outputs
    def outputs(self, sol) -> dict:
        """Excitation signal and estimates along a :class:`Solution` (numpy arrays)."""
        return self.outputs_of(sol.xi)

    def outputs_of(self, xi) -> dict:
        """:meth:`outputs` for controller states ``xi`` (rows: samples or runs, columns: xi)."""
        xi = np.atleast_2d(np.asarray(xi, dtype=float))
        fns = self._est.output_functions(self.state_symbols)
        out = {name: np.asarray(f(xi)).reshape(xi.shape[0], -1) for name, f in fns.items()}
        if self.mode == "composite":
            out["estimate"] = xi[:, :self._est.n_theta]
        return out

    def estimate_of(self, xi) -> np.ndarray:
        """The estimate that drives the controller (the finite-time one where used), one row per
        row of ``xi``."""
        o = self.outputs_of(xi)
        return o["finite_time_estimate"] if self.finite_time else o["estimate"]

    def summary(self, sol, true=None, rel: float = 0.01) -> dict:
        """JSON-ready estimation outputs of a run: the estimate driving the controller (the
        finite-time one where used) at the start and end, the excitation signal's largest
        magnitude and, given the true values (reporting only: the estimator never sees them),
        the relative error and the time from which the estimate stays within ``rel``."""
        o = self.outputs(sol)
        used = o["finite_time_estimate"] if self.finite_time else o["estimate"]
        exc = np.asarray(o[self._est.excitation_name], dtype=float)
        out = {"estimator": self.estimator, "mode": self.mode, "finite_time": bool(self.finite_time),
               "unknowns": list(self.uncertain_names), "estimate_initial": used[0].tolist(),
               "estimate_final": used[-1].tolist(), "excitation": self._est.excitation_name,
               "excitation_max_abs": float(np.nanmax(np.abs(exc))) if exc.size else 0.0,
               "excitation_final": exc[-1].tolist()}
        if self.finite_time:
            out["drem_estimate_final"] = o["estimate"][-1].tolist()
        if self.noise is not None:
            from idapbc.control.estimation.noise import regressor_noise_floor

            out["noise"] = {"sigma_q": self.noise.sigma_q, "sigma_p": self.noise.sigma_p, "seed": self.noise.seed,
                            "band_rad_s": list(self.noise.band), "modes": self.noise.modes}
            out["eps"] = self.eps
            # the floor the experiments use as eps under this noise (docs/estimation.md §8)
            out["noise_floor_eps"] = regressor_noise_floor(self._est.regression, self.noise, self.design.q_e,
                                                           self.subs())
        if true is not None:
            tv = np.atleast_1d(np.asarray(true, dtype=float))
            out["true"] = tv.tolist()
            out["relative_error"] = (np.abs(used[-1] - tv) / np.maximum(np.abs(tv), 1e-300)).tolist()
            out["within_1pct_from" if rel == 0.01 else f"within_{rel:g}_from"] = [
                _within(sol.t, used[:, i], tv[i], rel) for i in range(tv.size)]
        return out


def _within(t, est, true, rel):
    """First time after which ``|est - true| <= rel |true|`` for good (None if not at the end)."""
    ok = np.abs(est - true) <= rel * abs(true)
    if not ok[-1]:
        return None
    bad = np.nonzero(~ok)[0]
    return float(t[bad[-1] + 1]) if bad.size else float(t[0])
