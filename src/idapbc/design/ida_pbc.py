"""Classical IDA-PBC design (eqs. 3-10): Md, Vd, J2, Kv and the target equilibrium, verified."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import sympy as sp

from idapbc.core.lambdify import jax_function, numpy_function
from idapbc.core.symbolic import Matrix, as_expr, as_matrix, gradient, hessian
from idapbc.design.verification import Check, VerificationReport, property_check, residual_check
from idapbc.errors import DesignError, DimensionError, ExpressionTypeError, MatchingError, OptionError, ParameterError
from idapbc.model.systems.mechanical import MechanicalSystem, _derived_pairs
from idapbc.model.systems.parameters import Parameter, check_reserved, resolve_values


def _numbers(values, what: str) -> tuple:
    """A tuple of finite floats (strings refused, never parsed)."""
    if isinstance(values, (str, bytes)):
        raise ExpressionTypeError(f"{what}: got the string {values!r:.60}; give numbers")
    try:
        items = list(np.ravel(np.asarray(values, dtype=object)))
    except TypeError:
        raise ExpressionTypeError(f"{what}: expected a sequence of numbers, got {type(values).__name__}") from None
    from idapbc.core.bounded_eval import numeric_value
    from idapbc.errors import NumericBudget

    out = []
    for v in items:
        expr = as_expr(v, what)
        if expr.free_symbols:
            raise ExpressionTypeError(f"{what}: {str(expr)[:60]} is not a number")
        try:
            x = numeric_value(expr, what)  # bounded: complex() of an exp tower never returns
        except NumericBudget as exc:
            raise DesignError(f"{what}: the value is not a finite float, at most about 1.8e308 ({exc})") from None
        except (TypeError, ValueError):
            raise ExpressionTypeError(f"{what}: {str(expr)[:60]} is not a number") from None
        if x.imag != 0 or not np.isfinite(x.real):
            raise DesignError(f"{what}: {expr} is not a finite real number")
        out.append(x.real)
    return tuple(out)


def _count(value, what: str, low: int = 1, high: int = 10**7) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= high:
        raise OptionError(f"{what} must be an integer in [{low}, {high}], got {value!r}")
    return int(value)


def _real_values(mat) -> np.ndarray | None:
    """Entries of a numeric SymPy matrix as floats, or None if any is not a finite real number."""
    from idapbc.core.bounded_eval import numeric_value
    from idapbc.errors import NumericBudget

    out = []
    for e in Matrix(mat):
        try:
            z = numeric_value(e, "value at q_e")  # bounded: sp.N of an exp tower never returns
        except (NumericBudget, TypeError, ValueError, OverflowError):
            return None
        if abs(z.imag) > 1e-12 * max(1.0, abs(z.real)) or not np.isfinite(z.real):
            return None
        out.append(z.real)
    return np.array(out, dtype=float)


@dataclass(frozen=True)
class IDAPBCDesign:
    """An IDA-PBC design for a :class:`MechanicalSystem`.

    Parameters
    ----------
    system: the model the controller is designed on.
    Md: desired inertia matrix (n x n, symmetric positive definite; may depend on q).
    Vd: desired potential energy (scalar expression of q).
    Kv: damping-injection gain (m x m, symmetric positive definite), Rd = G Kv G^T (eq. 6).
    J2: free skew-symmetric matrix of (3), default zero; may depend on q and p.
    q_e: target equilibrium (eq. 5), default the origin.
    parameters: design constants (Parameter objects) appearing in Md, Vd, Kv, J2.
    constants: ``(name, expression)`` pairs of derived constants (Acrobot b1..b4, mu...).
    printed: ``(name, value)`` pairs of the values printed in the paper, for comparison.
    name: label used in reports.
    """

    system: MechanicalSystem
    Md: Matrix
    Vd: sp.Expr
    Kv: Matrix
    J2: Matrix | None = None
    q_e: tuple = ()  # () or None: the origin
    parameters: tuple = ()
    constants: tuple = ()
    printed: tuple = ()
    name: str = ""

    def __post_init__(self):
        sysm = self.system
        if not isinstance(sysm, MechanicalSystem):
            raise ExpressionTypeError(f"system must be a MechanicalSystem, got {type(sysm).__name__}")
        n, m = sysm.n, sysm.m
        object.__setattr__(self, "Md", as_matrix(self.Md, "Md", (n, n)))
        object.__setattr__(self, "Vd", as_expr(self.Vd, "Vd"))
        object.__setattr__(self, "Kv", as_matrix(self.Kv, "Kv", (m, m)))
        J2 = Matrix.zeros(n, n) if self.J2 is None else as_matrix(self.J2, "J2", (n, n))
        object.__setattr__(self, "J2", J2)
        q_e = (0.0,) * n if self.q_e is None or (isinstance(self.q_e, tuple) and not self.q_e) \
            else _numbers(self.q_e, "q_e")
        if len(q_e) != n:
            raise DimensionError(f"q_e must have {n} entries, got {len(q_e)}")
        if not all(np.isfinite(q_e)):
            raise DesignError(f"q_e must be finite, got {q_e}")
        object.__setattr__(self, "q_e", q_e)
        try:
            params = tuple(self.parameters)
        except TypeError:
            raise ExpressionTypeError("parameters must be a sequence of Parameter objects") from None
        for prm in params:
            if not isinstance(prm, Parameter):
                raise ExpressionTypeError(f"design parameters must be Parameter objects, got {prm!r:.80}")
            check_reserved(prm.name, "design")
        if len({p.name for p in params}) != len(params):
            raise ParameterError(f"duplicate design parameter names in {[p.name for p in params]}")
        clash = set(p.name for p in params) & (set(sysm.parameter_names) | {v.name for v in sysm.x})
        if clash:
            raise ParameterError(f"design parameter names clash with system parameters: {sorted(clash)}")
        object.__setattr__(self, "parameters", params)
        object.__setattr__(self, "constants", _derived_pairs(self.constants, "constants"))
        printed = _derived_pairs(self.printed, "printed")
        object.__setattr__(self, "printed", tuple((k, _numbers([v], f"printed {k}")[0]) for k, v in printed))
        if not isinstance(self.name, str):
            raise ExpressionTypeError(f"the design name must be a string, got {type(self.name).__name__}")
        object.__setattr__(self, "name", self.name or f"IDA-PBC design for {sysm.name}")
        allowed = set(sysm.q) | set(sysm.parameter_symbols) | {p.symbol for p in params}
        for what, expr, extra in (("Md", self.Md, ()), ("Vd", self.Vd, ()), ("Kv", self.Kv, ()),
                                  ("J2", self.J2, sysm.p)):
            unknown = expr.free_symbols - allowed - set(extra)
            if unknown:
                raise DesignError(f"{what} uses undeclared symbols {sorted(map(str, unknown))}; declare them "
                                  "as design parameters")
        if self.Kv.free_symbols & (set(sysm.q) | set(sysm.p)):
            raise DesignError("Kv must be constant")

    # ------------------------------------------------------------------ values
    @property
    def parameter_symbols(self) -> tuple:
        return tuple(p.symbol for p in self.parameters)

    def values(self, overrides: Mapping[str, float] | None = None) -> dict[str, float]:
        """Values of system and design parameters by name (nominal, updated by ``overrides``)."""
        overrides = dict(overrides or {})
        sys_over = {k: v for k, v in overrides.items() if k in self.system.parameter_names}
        des_over = {k: v for k, v in overrides.items() if k not in self.system.parameter_names}
        vals = self.system.values(sys_over)
        vals.update(resolve_values(self.parameters, des_over, owner=self.name))
        return vals

    def subs(self, overrides: Mapping[str, float] | None = None) -> dict:
        """SymPy substitution of every system and design parameter symbol by its value."""
        vals = self.values(overrides)
        syms = {p.name: p.symbol for p in self.system.parameters}
        syms.update({p.name: p.symbol for p in self.parameters})
        return {syms[k]: v for k, v in vals.items()}

    def numeric(self, expr, overrides: Mapping[str, float] | None = None):
        """``expr`` with all parameters replaced by their (nominal) values."""
        return expr.subs(self.subs(overrides)) if hasattr(expr, "subs") else expr

    def constant_values(self, overrides: Mapping[str, float] | None = None) -> dict[str, float]:
        """Derived constants (``constants``) evaluated at the parameter values."""
        from idapbc.core.bounded_eval import numeric_value
        from idapbc.errors import NumericBudget

        sub = self.subs(overrides)
        out = {}
        for k, v in self.constants:
            try:
                z = numeric_value(v.subs(sub), f"constant {k}")  # bounded, unlike sp.N
            except NumericBudget as exc:
                raise DesignError(f"{self.name}: the constant {k} is not a finite number ({exc})") from None
            if abs(z.imag) > 1e-12 * max(1.0, abs(z.real)):
                raise DesignError(f"{self.name}: the constant {k} is complex ({z.real:.6g} {z.imag:+.6g}i)")
            out[k] = z.real
        return out

    def constant(self, name: str) -> sp.Expr:
        for k, v in self.constants:
            if k == name:
                return v
        raise KeyError(f"design has no constant {name!r}")

    # ------------------------------------------------------------------ derived structure
    @cached_property
    def Md_inv(self) -> Matrix:
        return Matrix(self.Md.inv()) if self.Md.free_symbols & set(self.system.q) else \
            Matrix(self.Md.adjugate() / sp.factor(self.Md.det()))

    @property
    def Md_constant(self) -> bool:
        return not (self.Md.free_symbols & set(self.system.q))

    @cached_property
    def Rd(self) -> Matrix:
        """Injected damping ``G Kv G^T`` (eq. 6)."""
        return Matrix(self.system.G * self.Kv * self.system.G.T)

    @cached_property
    def Vd_shifted(self) -> sp.Expr:
        """Vd - Vd(q_e), so that Hd(q_e, 0) = 0."""
        assert self.q_e is not None  # set by __post_init__
        return self.Vd - self.Vd.subs(dict(zip(self.system.q, self.q_e)))

    @cached_property
    def Hd(self) -> sp.Expr:
        """Desired energy (eq. 4), normalised to zero at the target."""
        p = Matrix(self.system.p)
        return (p.T * self.Md_inv * p)[0, 0] / 2 + self.Vd_shifted

    @cached_property
    def grad_Vd(self) -> Matrix:
        return gradient(self.Vd, self.system.q)

    @cached_property
    def grad_q_Hd(self) -> Matrix:
        """``grad_q Vd + 1/2 sum e_i p^T d(Md^-1)/dq_i p`` (Remark 1)."""
        p = Matrix(self.system.p)
        kin = Matrix([(p.T * sp.diff(self.Md_inv, qi) * p)[0, 0] / 2 for qi in self.system.q])
        return self.grad_Vd + kin

    @cached_property
    def grad_p_Hd(self) -> Matrix:
        return Matrix(self.Md_inv * Matrix(self.system.p))

    @cached_property
    def u_es(self) -> Matrix:
        """Energy shaping (eq. 8): ``G^+ (grad_q H - Md M^-1 grad_q Hd + J2 Md^-1 p)``."""
        s = self.system
        return Matrix(s.G_dagger * (s.grad_q_H - self.Md * s.Minv * self.grad_q_Hd + self.J2 * self.grad_p_Hd))

    @cached_property
    def u_di(self) -> Matrix:
        """Damping injection (eq. 10): ``-Kv G^T grad_p Hd``."""
        return Matrix(-self.Kv * self.system.G.T * self.grad_p_Hd)

    @cached_property
    def u(self) -> Matrix:
        """IDA-PBC law ``u_es + u_di`` (eq. 7)."""
        return Matrix(self.u_es + self.u_di)

    @cached_property
    def closed_loop_field(self) -> Matrix:
        """Target closed loop (eq. 3): ``[0, M^-1 Md; -Md M^-1, J2 - Rd] grad Hd``."""
        s = self.system
        qdot = s.Minv * self.Md * self.grad_p_Hd
        pdot = -self.Md * s.Minv * self.grad_q_Hd + (self.J2 - self.Rd) * self.grad_p_Hd
        return Matrix.vstack(qdot, pdot)

    def latex(self) -> dict[str, str]:
        return {"u_es": sp.latex(self.u_es), "u_di": sp.latex(self.u_di), "Vd": sp.latex(self.Vd),
                "Md": sp.latex(self.Md)}

    def u_function(self, overrides: Mapping[str, float] | None = None, backend: str = "jax"):
        """Compiled ``u(q, p)`` with parameters at their values (JAX by default)."""
        expr = self.numeric(self.u, overrides)
        make = jax_function if backend == "jax" else numpy_function
        return make([self.system.q, self.system.p], expr)

    # ------------------------------------------------------------------ verification
    def sample_states(self, count: int, seed: int = 0, p_scale: float = 2.0) -> np.ndarray:
        """Sample (q, p): angles in [-pi, pi], other coordinates in [-2, 2], momenta in ±p_scale."""
        rng = np.random.default_rng(seed)
        n = self.system.n
        qlim = np.array([np.pi if a else 2.0 for a in self.system.angles])
        qs = rng.uniform(-qlim, qlim, size=(count, n))
        ps = rng.uniform(-p_scale, p_scale, size=(count, n))
        return np.hstack([qs, ps])

    def verify(self, *, samples: int = 200, seed: int = 0, symbolic: bool = True,
               overrides: Mapping[str, float] | None = None) -> VerificationReport:
        """Check every condition of the design (eqs. 3-6 and the matching equations).

        Checks: Md = Md^T > 0, Kv = Kv^T > 0, J2 = -J2^T, kinetic- and potential-energy
        matching (symbolic exact zero and worst residual at ``samples`` random states),
        grad Vd(q_e) = 0 and a positive-definite Hessian of Vd at q_e (eq. 5).
        """
        s = self.system
        assert self.J2 is not None and self.q_e is not None  # set by __post_init__
        samples = _count(samples, "samples")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise OptionError(f"seed must be an integer, got {seed!r}")
        sub = self.subs(overrides)
        X = self.sample_states(samples, seed)
        names = [v.name for v in s.x]
        checks: list[Check] = []

        checks.append(residual_check("Md symmetric", "eq. 3", self.Md, self.Md.T, coords=s.q,
                                     args=[s.q, s.p], samples=X, subs=sub, arg_names=names))
        checks.append(self._pd_check("M positive definite", "eq. 1", s.M, X[:, :s.n], sub))
        checks.append(self._pd_check("Md positive definite", "eq. 3", self.Md, X[:, :s.n], sub,
                                     box=self.coordinate_box()))
        checks.append(residual_check("Kv symmetric", "eq. 10", self.Kv, self.Kv.T, coords=s.q,
                                     args=[s.q, s.p], samples=X, subs=sub, arg_names=names))
        checks.append(self._pd_check("Kv positive definite", "eq. 10", self.Kv, X[:, :s.n], sub))
        checks.append(residual_check("J2 skew-symmetric", "eq. 3", self.J2, -self.J2.T, coords=s.q,
                                     args=[s.q, s.p], samples=X, subs=sub, arg_names=names))

        # Kinetic-energy matching: G_perp {grad_q(p^T M^-1 p) - Md M^-1 grad_q(p^T Md^-1 p) + 2 J2 Md^-1 p} = 0
        p = Matrix(s.p)
        ke = gradient((p.T * s.Minv * p)[0, 0], s.q)
        ked = gradient((p.T * self.Md_inv * p)[0, 0], s.q)
        lhs = s.G_perp * ke
        rhs = s.G_perp * (self.Md * s.Minv * ked - 2 * self.J2 * self.Md_inv * p)
        checks.append(residual_check("kinetic-energy matching", "G_perp KE PDE (eq. 3 vs 1)", lhs, rhs,
                                     coords=s.q, args=[s.q, s.p], samples=X, subs=sub, arg_names=names,
                                     symbolic=symbolic))
        lhs = s.G_perp * s.grad_V
        rhs = s.G_perp * self.Md * s.Minv * self.grad_Vd
        checks.append(residual_check("potential-energy matching", "eq. 32 without Psi terms", lhs, rhs,
                                     coords=s.q, args=[s.q, s.p], samples=X, subs=sub, arg_names=names,
                                     symbolic=symbolic))

        at_qe = dict(zip(s.q, self.q_e))
        vd_e = _real_values(Matrix([self.Vd]).subs(at_qe).subs(sub))
        vd_s = numpy_function([s.q], Matrix([self.Vd]).subs(sub))(X[:, :s.n]).reshape(samples)
        bad = ~np.isfinite(vd_s)
        real_ok = vd_e is not None and not bad.any()
        first_bad = X[int(np.argmax(bad)), :s.n].round(4).tolist()
        where = "at q_e" if vd_e is None else f"at q = {dict(zip(names, first_bad))}"
        checks.append(property_check(
            "Vd real and finite", "eq. 4", real_ok,
            "Vd(q_e) = %s" % (f"{vd_e[0]:.6g}" if vd_e is not None else "not a finite real number")
            + ("" if real_ok else f"; Vd is complex or not finite {where} (log/sqrt of a negative value?)")))
        grad_e = _real_values(self.grad_Vd.subs(at_qe).subs(sub))
        hess = _real_values(hessian(self.Vd, s.q).subs(at_qe).subs(sub))
        if grad_e is None or hess is None:
            checks.append(property_check(
                "Vd twice differentiable at q_e", "eq. 5", False,
                "grad Vd or its Hessian at q_e is not a finite real number (abs, sign, or a non-smooth "
                "function at the target?); use a smooth Vd"))
            return VerificationReport(self.name, tuple(checks))
        grad_e = grad_e.ravel()
        scale_v = _real_values(self.grad_Vd.subs(sub).subs(dict(zip(s.q, X[0, :s.n]))))
        scale = max(1.0, float(np.abs(scale_v).max())) if scale_v is not None else 1.0
        checks.append(property_check(
            "grad Vd(q_e) = 0", "eq. 5", np.abs(grad_e).max() <= 1e-9 * scale,
            f"grad Vd(q_e) = {np.round(grad_e, 12).tolist()}", numeric_worst=float(np.abs(grad_e).max()),
            numeric_scale=scale))
        hess = hess.reshape(s.n, s.n)
        eig = np.linalg.eigvalsh((hess + hess.T) / 2)
        checks.append(property_check(
            "Vd strict minimum at q_e", "eq. 5", bool(eig.min() > 0),
            f"Hessian eigenvalues at q_e: {np.array2string(eig, precision=5)}"))
        return VerificationReport(self.name, tuple(checks))

    def coordinate_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The coordinate range on which the design claims to be valid (Md > 0 is checked there):
        the system's box, unless a local design (the cart-pole's |q1| < pi/2) narrows it."""
        return self.system.coordinate_box()

    def _pd_check(self, name: str, eq: str, mat: Matrix, qs: np.ndarray, sub: dict, box=None) -> Check:
        """Positive definiteness over the whole coordinate box (``box``, default the system's), not
        only at the samples ``qs``: proven by bounded leading minors where cheap, else a dense
        search plus local minimisation (systems.definiteness)."""
        from idapbc.model.systems.definiteness import check_definite

        s = self.system
        lo, hi = s.coordinate_box() if box is None else box
        res = check_definite(Matrix(mat).subs(sub), s.q, lo, hi)
        state = {v.name: res.point.get(v.name, float(x)) for v, x in zip(s.q, qs[0])} if res.point else None
        return Check(name, eq, res.ok, detail=res.describe(), numeric_worst=res.min_eig,
                     numeric_scale=res.scale, worst_state=state)

    @cached_property
    def numeric_report(self) -> VerificationReport:
        """Numerical verification at 64 sampled states (cached); what controllers require."""
        return self.verify(samples=64, symbolic=False)

    def assert_valid(self, **kw) -> IDAPBCDesign:
        """Raise :class:`MatchingError` / :class:`DesignError` if :meth:`verify` fails.

        Without keywords the cached numerical report is used (fast); keywords are passed to
        :meth:`verify` (``symbolic=True`` for the exact check; ``overrides`` alone runs the same
        64-state numerical check at other parameter values).  The message is one line and
        names every failed check."""
        if not kw.get("overrides"):
            kw.pop("overrides", None)
        if set(kw) == {"overrides"}:  # the controllers' check at believed values: numerical, like the cache
            kw.update(samples=64, symbolic=False)
        report = self.numeric_report if not kw else self.verify(**kw)
        if not report.passed and any(c.symbolic is None and "matching" in c.name for c in report.failures()):
            # failure: worth the exact residual for the message
            report = self.verify(**{**kw, "symbolic": True})
        where = f" at {dict(kw['overrides'])}" if kw.get("overrides") else ""
        for c in report.failures():
            if "matching" in c.name:
                text = c.symbolic if c.symbolic is None or len(c.symbolic) <= 300 else c.symbolic[:297] + "..."
                raise MatchingError(
                    f"{self.name}: the {c.name} equation does not hold{where}; residual {text}; worst sampled "
                    f"|residual| {c.numeric_worst:.3g} at {c.worst_state}",
                    residual=c.symbolic, worst_state=c.worst_state, worst_value=c.numeric_worst)
        if not report.passed:
            raise DesignError(f"{self.name} fails verification{where}: " + "; ".join(
                c.line() for c in report.failures()))
        return self
