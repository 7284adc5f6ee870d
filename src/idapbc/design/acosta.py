"""IDA-PBC with Md(q_r) and J2(q, p) for n = 2, one input: the constructive route of Acosta,
Ortega, Astolfi & Mahindrakar (IEEE TAC 50(12), 2005), derived here for a generic model.

**Class.**  n = 2, m = 1, G a constant multiple of a unit vector e_a (so G_perp is a multiple of
e_r, r the unactuated coordinate), and M = M(q_r): it depends on the unactuated coordinate only.
Anything else raises :class:`DesignError` naming the assumption.

**Kinetic energy.**  Let ``N = [n_r, n_a](q_r)`` be row r of ``Md M^-1`` (so row r of Md is
``N M``), ``J2 = [[0, j], [-j, 0]]`` and ``j = alpha^T pt`` with ``pt = Md^-1 p``.  Since M and Md
depend on q_r only, the KE matching equation ``G_perp{grad(p^T M^-1 p) - Md M^-1 grad(p^T Md^-1 p)
+ 2 J2 Md^-1 p} = 0`` is the quadratic form ``pt^T Q pt + 2 s (alpha^T pt) pt_a = 0`` with
``Q = Md dM^-1/dq_r Md + n_r dMd/dq_r`` and ``s = e_r^T J2 e_a / j = +1 (r = 1) or -1 (r = 2)``:

* pt_r^2: ``Q_rr = 0``, which involves row r of Md only, i.e. N: one ODE in q_r,
  ``M_rr n_r n_r' + M_ra n_r n_a' - M_ra' n_r n_a - M_aa' n_a^2 = 0``;
* pt_r pt_a and pt_a^2: ``alpha_r = -s Q_ra``, ``alpha_a = -s Q_aa / 2`` (J2 from the construction).

**Free choice** (documented, not the publication's wording): the ratio ``u = n_a / n_r``, which is
the slope dq_a/dq_r of the characteristics of the PE matching PDE, is chosen as
``u = lambda M_rr / M_ra`` (``lambda`` = :data:`RATIOS`, default -3).  With n_a = u n_r the ODE
is linear and homogeneous in n_r (a quadrature, also when M_aa depends on q_r, where fixing n_a
instead would give an Abel equation), and its leading coefficient ``M_rr + u M_ra = (1 + lambda)
M_rr`` never vanishes.  For the cart-pole, lambda = -3 gives exactly the hand design's
``n2 = kappa cos^2 q1`` (idapbc.design.cart_pole).  The scale is fixed by ``n_a(q_e) = sigma kappa``
(kappa > 0, sigma = +-1 chosen so that Md_rr(q_e) > 0), and ``Md_aa = Md_ra^2 / Md_rr + m0``
(``det Md = Md_rr m0``), so Md > 0 exactly where Md_rr > 0.

**Potential energy.**  ``N grad Vd = dV/dq_r`` has characteristics ``dq_a/dq_r = u``; they are the
level sets of ``z = q_a - int u dq_r``.  A particular solution is integrated along them (in the
coordinates (q_r, z)), and ``Vd = Vd_p + k_lin (z - z_e) + k_z (z - z_e)^2 / 2`` (k_lin from
grad Vd(q_e) = 0).  Phi(z) is constant along the characteristic direction w = N^T, so a strict
minimum needs ``w^T Hess(Vd_p + k_lin z)(q_e) w > 0``; then every k_z above ``k_z_min`` gives one.

**Where the design holds.**  N is defined where M_ra != 0 and the quadrature is finite; the
declared coordinate box is :data:`MARGIN` times the distance from q_e to the first point where
n_r, Md_rr, z or Vd_p stops being finite, real and of its sign at q_e (for the cart-pole
|q1| < 0.75 pi/2).  :class:`BoxedDesign` samples and checks Md > 0 there.

**Gains** (``kappa``, ``m0``, ``k_z``, ``kv``): by default the point of :func:`gain_grid` that
maximises the decay rate ``min(-Re lambda)`` of the closed loop linearised at (q_e, 0) (J2 and the
p-quadratic terms do not enter there).  A rule on the linearisation, not a basin estimate.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import sympy as sp

from idapbc.core.symbolic import Matrix, gradient, hessian, numeric_zero_certificate, simplify_residual
from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.errors import DesignError, NoClosedForm  # noqa: F401  (NoClosedForm re-exported)
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

#: Values of lambda in u = lambda M_rr / M_ra tried in order (the first feasible is used).
RATIOS = (-3, -2, -5, sp.Rational(-3, 2), -10, 2, sp.Rational(1, 2))

#: The declared box is this fraction of the distance from q_e to the first singularity.
MARGIN = 0.75

_SRC = "idapbc.design.acosta (Md(q_r) synthesis, Acosta et al. 2005 route)"
GAIN_NAMES = ("kappa", "m0", "k_z", "kv")


@dataclass(frozen=True)
class BoxedDesign(IDAPBCDesign):
    """An IDA-PBC design valid on a coordinate box only: ``box`` is one ``(lo, hi)`` pair per
    coordinate (empty: the system's box).  :meth:`verify` samples states and checks Md > 0 there."""

    box: tuple = ()

    def __post_init__(self):
        super().__post_init__()
        if not self.box:
            return
        try:
            box = tuple((float(lo), float(hi)) for lo, hi in self.box)
        except (TypeError, ValueError):
            raise DesignError("box must be one (lo, hi) pair of numbers per coordinate") from None
        if len(box) != self.system.n:
            raise DesignError(f"box must have {self.system.n} (lo, hi) pairs, got {len(box)}")
        for (lo, hi), qe, q in zip(box, self.q_e, self.system.q):
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise DesignError(f"box for {q}: need finite lo < hi, got ({lo}, {hi})")
            if not lo < qe < hi:
                raise DesignError(f"box for {q}: q_e = {qe} must lie inside ({lo}, {hi})")
        object.__setattr__(self, "box", box)

    def coordinate_box(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.box:
            return super().coordinate_box()
        return np.array([b[0] for b in self.box]), np.array([b[1] for b in self.box])

    def sample_states(self, count: int, seed: int = 0, p_scale: float = 2.0) -> np.ndarray:
        X = super().sample_states(count, seed, p_scale)
        if self.box:
            lo, hi = self.coordinate_box()
            X[:, :self.system.n] = np.random.default_rng(seed + 1).uniform(lo, hi, (count, self.system.n))
        return X


@dataclass(frozen=True)
class Derivation:
    """The symbolic pieces of the construction for one ratio lambda (module docstring).

    ``r``/``a``: indices of the unactuated/actuated coordinate; ``ode``: the pt_r^2 coefficient
    divided by n_r, an ODE in ``f(q_r)`` = n_r; ``n_r``, ``n_a``, ``u``; ``alpha`` (coordinate
    order); ``z``; ``Vd_p``; ``k_lin``; ``symbols``: kappa, m0, k_z, kv; ``sigma``: sign of n_a(q_e).
    """

    ratio: sp.Expr
    r: int
    a: int
    ode: sp.Expr
    ode_solution: sp.Expr
    n_r: sp.Expr
    n_a: sp.Expr
    u: sp.Expr
    Md: Matrix
    alpha: Matrix
    J2: Matrix
    z: sp.Expr
    Vd_p: sp.Expr
    k_lin: sp.Expr
    q_e: tuple
    params: tuple
    sigma: int
    numeric: dict | None = None  # the numeric path's fits and why it was taken (acosta_numeric)
    box: tuple | None = None  # the numeric path's box (its fits hold there only)


@dataclass(frozen=True)
class Attempt:
    """One ratio tried: ``feasible`` and ``reason`` (why not, in words), ``curvature`` w^T H w."""

    ratio: str
    feasible: bool
    reason: str
    curvature: float | None = None


@dataclass(frozen=True)
class AcostaReport:
    """What :func:`acosta_design` chose and why (the JSON summary of ``idapbc design``)."""

    unactuated: str
    ratio: str
    attempts: tuple
    ode: str
    ode_solution: str
    n: tuple
    z: str
    Vd_particular: str
    box: tuple
    k_z_min: float
    rules: dict
    gains: dict
    eigenvalues: tuple = field(default=())
    numeric: dict | None = None

    def as_dict(self) -> dict:
        return {"ke_ode_method": "numeric" if self.numeric else "symbolic (sympy.dsolve)", "numeric": self.numeric,
                "unactuated_coordinate": self.unactuated, "ratio_lambda": self.ratio,
                "free_choice": f"u = n_a/n_r = lambda M_rr/M_ra with lambda = {self.ratio}",
                "attempts": [a.__dict__ for a in self.attempts], "ke_ode": self.ode,
                "ke_ode_solution": self.ode_solution, "N": list(self.n), "z": self.z,
                "Vd_particular": self.Vd_particular, "box": [list(b) for b in self.box],
                "k_z_min": self.k_z_min, "rules": dict(self.rules), "gains": dict(self.gains),
                "linearised_eigenvalues": [list(e) for e in self.eigenvalues]}


# ----------------------------------------------------------------------------- class detection
def check_class(system: MechanicalSystem) -> tuple[int, int]:
    """(r, a): the unactuated and actuated indices, or :class:`DesignError` naming the assumption."""
    if system.n != 2 or system.m != 1:
        raise DesignError(f"acosta2005 handles n = 2 with one input; {system.name} has n = {system.n}, "
                          f"m = {system.m}")
    nz = [i for i, g in enumerate(system.G) if g != 0]
    if len(nz) != 1:
        raise DesignError(f"acosta2005 needs G to be a multiple of a unit vector (one actuated coordinate); "
                          f"G = {list(system.G)}: change coordinates so that the input acts on one of them")
    a = nz[0]
    r = 1 - a
    deps = system.M.free_symbols & set(system.q)
    if system.q[a] in deps:
        raise DesignError(f"acosta2005 needs M to depend only on the unactuated coordinate {system.q[r]}; M of "
                          f"{system.name} depends on the actuated {system.q[a]} (the constant-Md method covers M "
                          "independent of the unactuated coordinate)")
    return r, a


# ----------------------------------------------------------------------------- symbolic helpers
def _pick_branches(expr: sp.Expr, sub: Mapping) -> sp.Expr:
    """Replace each Piecewise by its branch whose condition holds at the nominal values."""
    def pick(pw):
        for e, c in pw.args:
            cond = c.subs(sub) if hasattr(c, "subs") else c
            if cond is sp.true or cond is True:
                return e
        raise DesignError(f"no branch of {str(pw)[:80]} holds at the nominal parameter values")
    return expr.replace(lambda e: isinstance(e, sp.Piecewise), pick)


def _real_logs(expr: sp.Expr, at: Mapping) -> sp.Expr:
    """``log(x)`` -> ``log(-x)`` where x < 0 at ``at``: the same derivative, a real antiderivative
    (it changes it by the constant i pi)."""
    def fix(e):
        try:
            v = complex(sp.N(e.args[0].subs(at)))
        except (TypeError, ValueError):
            return e
        return sp.log(-e.args[0]) if v.real < 0 and abs(v.imag) <= 1e-12 * max(1.0, abs(v.real)) else e
    return expr.replace(lambda e: isinstance(e, sp.log), fix)


def _antiderivative(expr: sp.Expr, var: sp.Symbol, sub: Mapping, at: Mapping, what: str,
                    budget: float | None = None) -> sp.Expr:
    from idapbc.design.acosta_numeric import DSOLVE_TIMEOUT_S, time_budget

    try:
        with time_budget(DSOLVE_TIMEOUT_S if budget is None else budget):
            result = sp.integrate(expr, var)
    except TimeoutError as exc:
        raise NoClosedForm(f"acosta2005: sp.integrate of {what} {exc}") from None
    if result.has(sp.Integral):
        raise NoClosedForm(f"acosta2005: SymPy found no closed form for {what} = integral of {str(expr)[:120]} "
                           f"d{var}")
    return _real_logs(_pick_branches(result, sub), {**sub, **at})


def _zero(expr: sp.Expr, coords) -> bool:
    """The construction's internal guards: exact zero test, else 30-digit evaluation at random
    points (exponentials of rational trigonometric functions, as for the Pendubot, defeat the
    exact test; the design's own :meth:`verify` reports which it got)."""
    return simplify_residual(expr, coords).zero or numeric_zero_certificate(expr, coords)[0]


def _tidy(e: sp.Expr) -> sp.Expr:
    return sp.factor(sp.cancel(sp.together(e)))


#: Budget of one tidying step of the numeric path (factor is slow with square roots of trig functions;
#: the synthetic elliptic model's largest took 4.6 s).  Past it the step is skipped, which keeps the
#: design correct but can make its expressions too long for a model file.
TIDY_TIMEOUT_S = 60.0


def _tidy_bounded(e: sp.Expr) -> sp.Expr:
    """:func:`_tidy` within :data:`TIDY_TIMEOUT_S`, else ``together(e)`` (the same function)."""
    from idapbc.design.acosta_numeric import time_budget

    try:
        with time_budget(TIDY_TIMEOUT_S):
            return _tidy(e)
    except TimeoutError:
        return sp.together(e)


def _compact(e: sp.Expr, coords: Sequence[sp.Symbol]) -> sp.Expr:
    """The shorter of two equivalent forms (factored, or trigsimp-ed then factored)."""
    forms = [_tidy(e)]
    forms.append(sp.factor(sp.trigsimp(forms[0])))
    return min(forms, key=lambda f: len(str(f)))


def _tidy_exp(h: sp.Expr) -> sp.Expr:
    """``exp(sum c_i log X_i + rest)`` -> ``prod X_i^c_i exp(rest)``, coefficients cancelled (dsolve
    returns the quadrature of a linear ODE in the first form, which the zero test cannot reduce)."""
    def split(e):
        E = sp.expand(e.args[0])
        parts = sp.collect(E, sorted(E.atoms(sp.log), key=str), evaluate=False)
        out = sp.S.One
        for k, c in parts.items():
            c = sp.cancel(c)
            out *= sp.exp(c) if k == 1 else k.args[0] ** c
        return out
    return sp.powsimp(h.replace(lambda e: isinstance(e, sp.exp), split))


def _exact(v: float) -> sp.Expr:
    return sp.nsimplify(sp.Float(repr(float(v))), rational=True)


# ----------------------------------------------------------------------------- the construction
#: Ways of solving the KE ODE: closed form else numeric, closed form only, numeric only.
ODE_MODES = ("auto", "symbolic", "numeric")


def derive(system: MechanicalSystem, q_e: Sequence[float], ratio=-3, ode: str = "auto") -> Derivation:
    """The construction of the module docstring for one ratio lambda (cached; see :func:`_derive`).

    ``ode``: ``"auto"`` solves the KE ODE and the PE quadratures symbolically and falls back to
    the numeric path (:mod:`idapbc.design.acosta_numeric`) when SymPy finds no closed form or runs
    past its budget; ``"symbolic"`` raises instead; ``"numeric"`` skips ``sp.dsolve``."""
    if ode not in ODE_MODES:
        raise DesignError(f"ode must be one of {', '.join(ODE_MODES)}, got {ode!r}")
    args = (system, tuple(float(v) for v in q_e), str(sp.nsimplify(ratio)), ode)
    try:
        hash(system)
    except TypeError:  # not cacheable: derive afresh
        return _derive.__wrapped__(*args)
    return _derive(*args)


@lru_cache(maxsize=32)
def _derive(system: MechanicalSystem, q_e: tuple, ratio: str, ode: str = "auto") -> Derivation:
    """:func:`_derive_once`, symbolic first unless ``ode == "numeric"`` (see :func:`derive`)."""
    if ode == "numeric":
        return _derive_once(system, q_e, ratio, "requested (--ode numeric)")
    try:
        return _derive_once(system, q_e, ratio, None)
    except NoClosedForm as exc:
        if ode == "symbolic":
            raise DesignError(f"{exc}; give --ode auto or --ode numeric for the numeric path, or supply Md and Vd "
                              "yourself") from None
        return _derive_once(system, q_e, ratio, str(exc))


def _derive_once(system: MechanicalSystem, q_e: tuple, ratio: str, numeric: str | None) -> Derivation:
    """The construction of the module docstring for one ratio lambda (symbolic in every parameter),
    or, when ``numeric`` (the reason) is given, its numeric path (:func:`_derive_numeric`).

    Raises :class:`DesignError` when the class does not apply or when ``M_ra(q_e) = 0``, and
    :class:`NoClosedForm` when SymPy finds no closed form (one line, saying which integral)."""
    r, a = check_class(system)
    q = system.q
    qr, qa = q[r], q[a]
    sub = system.nominal_subs()
    lam = sp.Rational(ratio)
    if lam == 0 or lam == -1:
        raise DesignError(f"ratio lambda = {ratio}: must differ from 0 and -1 (n_a = 0, or a singular ODE)")
    qe_exact = tuple(_exact(v) for v in q_e)
    at = dict(zip(q, qe_exact))
    M, Minv = system.M, system.Minv
    Mrr, Mra = M[r, r], M[r, a]
    if abs(complex(sp.N(Mra.subs(at).subs(sub)))) < 1e-12:
        raise DesignError(f"acosta2005: the free choice u = lambda M_rr/M_ra needs M_ra(q_e) != 0; here M_ra = "
                          f"{Mra} vanishes at q_e = {tuple(q_e)}")
    u = _tidy(lam * Mrr / Mra)
    if qa in system.grad_V[r].free_symbols and qr in u.free_symbols:
        # Checked first: it holds for every lambda, and SymPy can spend many minutes on the integral.
        raise DesignError(
            f"acosta2005: dV/d{qr} depends on the actuated {qa} and the characteristics dq_a/dq_r = u = {u} are "
            "curved (u is lambda M_rr/M_ra for every lambda), so the particular Vd along them has no closed form in "
            "this implementation (nor does the numeric path, which integrates Vd along straight characteristics "
            "or for dV/dq_r independent of q_a only); supply Vd yourself")

    # KE matching, pt_r^2 coefficient, with n_r = f(q_r), n_a = u f: an ODE for f.
    f = sp.Function("n_r")
    N = [sp.S.Zero, sp.S.Zero]
    N[r], N[a] = f(qr), u * f(qr)
    col = M * sp.Matrix(N)  # column r of Md = M N^T
    Qrr = (col.T * sp.diff(Minv, qr) * col)[0] + f(qr) * sp.diff(col[r], qr)
    ode = sp.together(sp.expand(Qrr / f(qr)))
    u_e = sp.simplify(u.subs(at))
    # The sign sigma of n_a(q_e) makes Md_rr(q_e) = (1 + lambda) M_rr n_r(q_e) > 0 (kappa > 0).
    md_rr_sign = float(sp.N(((1 + lam) * Mrr / u).subs(at).subs(sub)))
    sigma = 1 if md_rr_sign > 0 else -1
    if numeric is not None:
        return _derive_numeric(system, qe_exact, lam, r, a, ode, f, u, u_e, sigma, numeric)
    from idapbc.design.acosta_numeric import DSOLVE_TIMEOUT_S, time_budget

    try:
        with time_budget(DSOLVE_TIMEOUT_S):
            ode = sp.simplify(ode)
            sol = sp.dsolve(ode, f(qr))
    except (NotImplementedError, ValueError) as exc:
        raise NoClosedForm(f"acosta2005: sp.dsolve cannot solve the kinetic-energy ODE {ode} = 0 ({exc})") from None
    except TimeoutError as exc:
        raise NoClosedForm(f"acosta2005: sp.dsolve of the kinetic-energy ODE {ode} = 0 {exc}") from None
    sol = sol[0] if isinstance(sol, list) else sol
    consts = sol.rhs.free_symbols - set(q) - set(system.parameter_symbols)  # dsolve's C1
    h = sol.rhs.subs({c: 1 for c in consts})
    if h.has(sp.Integral):
        raise NoClosedForm(f"acosta2005: sp.dsolve left an integral in the solution of the kinetic-energy ODE "
                           f"{ode} = 0")
    h = _tidy_exp(_pick_branches(sp.simplify(h), sub))
    h_e = sp.simplify(h.subs(at))
    kappa, m0, kz, kv = _gain_parameters(system)
    ks, m0s = kappa.symbol, m0.symbol
    n_r = sp.simplify(sigma * ks / u_e * h / h_e)
    residual = ode.subs(f(qr), n_r).doit()
    if not _zero(residual, q):
        raise DesignError(f"acosta2005: could not prove that n_r = {str(n_r)[:200]} (from sp.dsolve) solves the "
                          "kinetic-energy ODE")
    n_a = sp.simplify(u * n_r)
    N = [sp.S.Zero, sp.S.Zero]
    N[r], N[a] = n_r, n_a
    row = (sp.Matrix([N]) * M).applyfunc(_tidy)
    md_rr, md_ra = row[r], row[a]
    md_aa = _tidy(md_ra ** 2 / md_rr) + m0s
    Md = sp.zeros(2, 2)
    Md[r, r], Md[r, a], Md[a, r], Md[a, a] = md_rr, md_ra, md_ra, md_aa
    Q = Md * sp.diff(Minv, qr) * Md + n_r * sp.diff(Md, qr)
    if not _zero(Q[r, r], q):
        raise DesignError("acosta2005: internal error: the pt_r^2 coefficient of the KE matching form is not zero")
    s = 1 if r == 0 else -1  # e_r^T J2 pt = s j pt_a for J2 = [[0, j], [-j, 0]]
    alpha = sp.zeros(2, 1)
    alpha[r], alpha[a] = _compact(-s * Q[r, a], q), _compact(-s * Q[a, a] / 2, q)
    adj = sp.Matrix([[Md[1, 1], -Md[0, 1]], [-Md[1, 0], Md[0, 0]]])
    # j = alpha^T Md^-1 p, Md^-1 = adj(Md) / (Md_rr m0); kept as a sum of two products (expanded it
    # is several times longer, and model files bound expression sizes).
    adj_p = (adj * sp.Matrix(system.p)).applyfunc(_tidy)
    j = (alpha[0] * adj_p[0] + alpha[1] * adj_p[1]) / (md_rr * m0s)
    J2 = sp.Matrix([[0, j], [-j, 0]])

    # PE matching along the characteristics dq_a/dq_r = u.
    U = _antiderivative(u, qr, sub, at, "the characteristic coordinate (int u dq_r)")
    z = sp.expand(qa - U)
    dV = sp.simplify(system.grad_V[r])
    if qa not in dV.free_symbols:
        Vd_p = _antiderivative(dV / n_r, qr, sub, at, "the particular Vd (int dV/dq_r / n_r dq_r)")
    else:
        zeta = sp.Dummy("zeta", real=True)
        F = (dV / n_r).subs(qa, zeta + U)
        Vd_p = _antiderivative(sp.simplify(F), qr, sub, {**at, zeta: 0}, "the particular Vd along the "
                               "characteristics").subs(zeta, z)
    Vd_p = sp.simplify(Vd_p)
    pe = n_r * sp.diff(Vd_p, qr) + n_a * sp.diff(Vd_p, qa) - dV
    if not _zero(pe, q):
        raise DesignError(f"acosta2005: internal error: Vd_p = {Vd_p} does not solve the PE matching PDE")
    gz = gradient(z, q).subs(at)
    gp = gradient(Vd_p, q).subs(at)
    k_lin = sp.simplify(-(gz.T * gp)[0] / (gz.T * gz)[0])
    return Derivation(lam, r, a, ode, sol.rhs, n_r, n_a, u, Matrix(Md), Matrix(alpha), Matrix(J2), z, Vd_p,
                      k_lin, tuple(float(v) for v in q_e), (kappa, m0, kz, kv), sigma)


def _derive_numeric(system: MechanicalSystem, qe_exact: tuple, lam: sp.Expr, r: int, a: int, ode: sp.Expr, f,
                    u: sp.Expr, u_e: sp.Expr, sigma: int, why: str) -> Derivation:
    """The numeric path (:mod:`idapbc.design.acosta_numeric`): the KE ODE, linear in n_r, is
    ``A1 n_r' + A0 n_r = 0``; ``h = n_r / n_r(q_e)`` solves ``h' = -(A0/A1) h``, ``h(q_e) = 1``.
    solve_ivp integrates it, the particular potential ``W' = dV/dq_r / (n_r/kappa)`` (Vd_p = W/kappa)
    and, where SymPy has no antiderivative, ``U' = u``, from q_e to the ends of the box (MARGIN times
    the distance to the first point where A1 or u changes sign or stops being finite).  Each is
    replaced by a polynomial fit; Md, alpha and J2 are built exactly as in the symbolic path from
    the fitted n_r.  Everything numeric is at the nominal parameter values."""
    from scipy.integrate import solve_ivp

    from idapbc.design.acosta_numeric import fit_integral

    q = system.q
    qr, qa = q[r], q[a]
    sub = system.nominal_subs()
    at = dict(zip(q, qe_exact))
    qe = tuple(float(v) for v in qe_exact)
    D, F = sp.Dummy("D"), sp.Dummy("F")
    lin = ode.subs(sp.Derivative(f(qr), qr), D).subs(f(qr), F)
    A1, A0 = sp.diff(lin, D), sp.diff(lin, F)
    if lin.has(f) or (A1.free_symbols | A0.free_symbols) & {D, F} or not _zero(lin - A1 * D - A0 * F, q):
        raise DesignError(f"acosta2005: internal error: the kinetic-energy ODE {ode} = 0 is not linear in n_r")
    dV = sp.simplify(system.grad_V[r])
    if qa in dV.free_symbols:
        raise DesignError(f"acosta2005 (numeric path): dV/d{qr} = {dV} depends on the actuated {qa}; the numeric path "
                          "integrates the particular Vd for dV/dq_r independent of q_a only; supply Vd yourself")
    c_fun = sp.lambdify(qr, (-A0 / A1).subs(sub), "numpy")
    a1_fun = sp.lambdify(qr, A1.subs(sub), "numpy")
    u_fun = sp.lambdify(qr, u.subs(sub), "numpy")
    dv_fun = sp.lambdify(qr, dV.subs(sub), "numpy")
    cn = sigma / float(sp.N(u_e.subs(sub)))  # n_r(q_e) / kappa

    def vec(fun, x):
        return np.broadcast_to(np.asarray(fun(x), dtype=complex), np.shape(x))

    lo_sys, hi_sys = system.coordinate_box()
    q0 = qe[r]
    ref_a1, ref_u = complex(a1_fun(q0)).real, complex(u_fun(q0)).real
    ends = []
    for direction, limit in ((-1, lo_sys[r]), (1, hi_sys[r])):
        span = abs(limit - q0) if (limit - q0) * direction > 0 else 0.0
        grid = q0 + direction * np.linspace(0.0, span, 4001)[1:]
        with np.errstate(all="ignore"):
            bad = np.zeros(grid.shape, bool)
            for fun, ref in ((c_fun, None), (a1_fun, ref_a1), (u_fun, ref_u)):
                v = vec(fun, grid)
                bad |= ~np.isfinite(v) | (np.abs(v.imag) > 1e-9 * np.maximum(1.0, np.abs(v.real)))
                if ref is not None:
                    bad |= np.sign(v.real) != np.sign(ref)
        ends.append(q0 + direction * (MARGIN * abs(grid[int(np.argmax(bad))] - q0) if bad.any() else span))
    lo, hi = ends

    def rhs(t, y):
        return [float(np.real(c_fun(t))) * y[0], float(np.real(dv_fun(t))) / (cn * y[0]), float(np.real(u_fun(t)))]

    sols = []
    for end in (lo, hi):
        sol = solve_ivp(rhs, (q0, end), [1.0, 0.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-14, dense_output=True)
        if not sol.success:
            raise DesignError(f"acosta2005 (numeric path): solve_ivp failed on the KE ODE from {qr} = {q0:g} to "
                              f"{end:g}: {sol.message}")
        sols.append(sol.sol)

    def component(k):
        return lambda x: np.where(np.asarray(x) < q0, sols[0](np.asarray(x))[k], sols[1](np.asarray(x))[k])

    def real(fun):
        return lambda x: np.real(np.broadcast_to(np.asarray(fun(x), dtype=complex), np.shape(x)))

    # G = log h = int c (h > 0): h enters every expression as one exp() term (model files bound the
    # expanded size of an expression).  G' is the fitted c exactly; solve_ivp's h cross-checks G.
    fh = fit_integral("G = log(n_r / n_r(q_e)) = int c dq_r", real(c_fun), lo, hi, qr, q0)
    g_fun = sp.lambdify(qr, fh.expr, "numpy")
    grid = np.linspace(lo, hi, 2001)
    h_ivp = component(0)(grid)
    if not np.all(h_ivp > 0):  # pragma: no cover - h = exp(int c) cannot change sign
        raise DesignError("acosta2005 (numeric path): internal error: the KE ODE's solution changed sign")
    ivp_gap = float(np.abs(np.exp(g_fun(grid)) - h_ivp).max() / np.abs(h_ivp).max())
    # W = kappa Vd_p = int dV/dq_r / (n_r / kappa) with the fitted n_r: W' matches to the fit error.
    fw = fit_integral("W = kappa Vd_p = int dV/dq_r / (n_r/kappa) dq_r",
                      lambda x: real(dv_fun)(x) / (cn * np.exp(g_fun(x))), lo, hi, qr, q0)
    w_ivp = component(1)(grid)
    w_gap = float(np.abs(sp.lambdify(qr, fw.expr, "numpy")(grid) - w_ivp).max() / max(np.abs(w_ivp).max(), 1e-300))
    fits = [fh, fw]
    try:
        U = _antiderivative(u, qr, sub, at, "the characteristic coordinate (int u dq_r)")
        u_how = "closed form (sp.integrate)"
    except NoClosedForm:
        fu = fit_integral("U = int u dq_r", real(u_fun), lo, hi, qr, q0)
        fits.append(fu)
        U, u_how = fu.expr, "numeric (Chebyshev fit of u, integrated)"

    kappa, m0, kz, kv = _gain_parameters(system)
    ks, m0s = kappa.symbol, m0.symbol
    M, Minv = system.M, system.Minv
    Hf = sp.Function("h_fit")(qr)
    n_r = sigma * ks / u_e * Hf
    k_r, k_a = _tidy_bounded(M[r, r] + u * M[a, r]), _tidy_bounded(M[r, a] + u * M[a, a])  # row r of Md = n_r [k_r, k_a]
    Md = sp.zeros(2, 2)
    Md[r, r], Md[r, a] = n_r * k_r, n_r * k_a
    Md[a, r], Md[a, a] = Md[r, a], n_r * _tidy_bounded(k_a ** 2 / k_r) + m0s
    Q = Md * sp.diff(Minv, qr) * Md + n_r * sp.diff(Md, qr)
    # J2 is built with h' = c h (the ODE, c exact): alpha is then a quadratic in h; the KE residual
    # left is the fit's error in G' - c.
    cex = _tidy_bounded(-A0 / A1)
    # J2 is free: it is built at the nominal parameter values (exact rationals), as the fits are;
    # fewer symbols keep its expression short enough for a model file.
    exact = {k: _exact(v) for k, v in sub.items()}
    Qc = Q.subs(sp.Derivative(Hf, qr), cex * Hf).subs(exact)
    if not _zero(Qc[r, r].subs(Hf, sp.Dummy("h", positive=True)), q):
        raise DesignError("acosta2005 (numeric path): internal error: the pt_r^2 coefficient is not the KE ODE")
    s = 1 if r == 0 else -1
    alpha = sp.zeros(2, 1)
    alpha[r], alpha[a] = _tidy_bounded(-s * Qc[r, a]), _tidy_bounded(-s * Qc[a, a] / 2)
    h_expr = sp.exp(fh.expr)  # h(q_e) = 1: G(q_e) = 0

    def put(e):
        return sp.sympify(e).subs(sp.Derivative(Hf, qr), sp.diff(h_expr, qr)).subs(Hf, h_expr)

    ke_rr = sp.lambdify(qr, put(Q[r, r] / (ks ** 2 * Hf)).subs(sub).subs({ks: 1}), "numpy")  # ODE with the fit
    grid = np.linspace(lo, hi, 2001)
    with np.errstate(all="ignore"):
        terms = sp.lambdify(qr, put(((Md * sp.diff(Minv, qr) * Md)[r, r]) / (ks ** 2 * Hf)).subs(sub).subs(
            {ks: 1}), "numpy")
        ke_res = float(np.abs(np.broadcast_to(ke_rr(grid), grid.shape)).max()
                       / max(np.abs(np.broadcast_to(terms(grid), grid.shape)).max(), 1e-300))
    adj = sp.Matrix([[Md[1, 1], -Md[0, 1]], [-Md[1, 0], Md[0, 0]]]).subs(exact)
    adj_p = adj * sp.Matrix(system.p)
    # j = alpha^T adj(Md) p / det Md, det Md = Md_rr m0 = h (Md_rr / h) m0: the numerator is a cubic
    # in h without constant term (alpha_r(h = 0) = 0, adj(Md) p (h = 0) = m0 p_r e_r), so j is a
    # quadratic in h (Horner form: h written twice).
    j = put(_horner(sp.expand(alpha[0] * adj_p[0] + alpha[1] * adj_p[1]), Hf, 3, divide=True)
            / ((Md[r, r] / Hf).subs(exact) * m0s))
    J2 = sp.Matrix([[0, j], [-j, 0]])
    Md, alpha = Md.applyfunc(put), alpha.applyfunc(put)
    n_r = put(n_r)
    z = qa - U
    Vd_p = fw.expr / ks
    gz = gradient(z, q).subs(at)
    gp = gradient(Vd_p, q).subs(at)
    k_lin = sp.simplify(-(gz.T * gp)[0] / (gz.T * gz)[0])
    box = [(float(lo_sys[i] + qe[i]), float(hi_sys[i] + qe[i])) for i in range(system.n)]
    box[r] = (float(lo), float(hi))
    info = {"why": why, "integrator": "scipy.integrate.solve_ivp DOP853, rtol 1e-12, atol 1e-14, dense output",
            "ode": f"h' = c({qr}) h, h(q_e) = 1, c = {cex}",
            "characteristic_coordinate": u_how, "fits": [ft.as_dict() for ft in fits],
            "ke_ode_max_rel_residual": ke_res, "solve_ivp_vs_fit_max_rel_gap": {"h": ivp_gap, "W": w_gap}, "parameters": "fits and J2 made at the nominal parameter values (the design matches the model there only)",
            "label": "numeric, not a proof"}
    return Derivation(lam, r, a, ode, h_expr, n_r, u * n_r, u, Matrix(Md), Matrix(alpha), Matrix(J2),
                      z, Vd_p, k_lin, qe, (kappa, m0, kz, kv), sigma, numeric=info, box=tuple(box))


def _horner(e: sp.Expr, x: sp.Expr, degree: int, divide: bool = False) -> sp.Expr:
    """``e``, a polynomial of ``degree`` in ``x`` (an exp of a fit), in Horner form, each
    coefficient ``d^k e/dx^k (x = 0) / k!`` tidied: x is written ``degree`` times.  ``divide``:
    the constant coefficient must vanish, and ``e / x`` is returned."""
    xs = sp.Dummy("x")
    E = e.subs(x, xs)
    coeffs = []
    for k in range(degree + 1):
        coeffs.append(_tidy_bounded(E.subs(xs, 0) / sp.factorial(k)))
        E = sp.diff(E, xs)
    rng = np.random.default_rng(3)

    def value(expr):
        free = sorted(expr.free_symbols, key=str)
        return complex(sp.N(expr.subs({v: sp.Float(rng.uniform(0.5, 1.5)) for v in free})))

    if abs(value(E)) > 1e-9 or (divide and abs(value(coeffs[0])) > 1e-9):  # pragma: no cover - guards the form
        raise DesignError(f"acosta2005 (numeric path): internal error: not a polynomial of degree {degree} in h"
                          + (" without constant term" if divide else ""))
    if divide:
        coeffs = coeffs[1:]
    out = sp.S.Zero
    for c in reversed(coeffs):
        out = out * x + c
    return out


def _gain_parameters(system: MechanicalSystem) -> tuple:
    """kappa, m0, k_z, kv as Parameters (renamed ``*_design`` where the model uses the name)."""
    taken = set(system.parameter_names) | {v.name for v in system.x}
    name = {k: (k if k not in taken else f"{k}_design") for k in GAIN_NAMES}  # no clash with the model's names
    return (Parameter(name["kappa"], 1.0, "1", "scale of Md: n_a(q_e) = sigma kappa, N = [n_r, n_a] row r of Md M^-1",
                      _SRC, "positive"),
            Parameter(name["m0"], 1.0, "1", "constant added to Md_aa = Md_ra^2/Md_rr + m0 (det Md = Md_rr m0)", _SRC,
                      "positive"),
            Parameter(name["k_z"], 1.0, "J", "gain of Phi(z) = k_lin (z - z_e) + k_z (z - z_e)^2 / 2", _SRC,
                      "positive"),
            Parameter(name["kv"], 1.0, "1", "damping injection gain Kv", _SRC, "positive"))


def _qe(system, q_e):
    q_e = tuple(float(v) for v in (q_e if q_e is not None else (0.0,) * system.n))
    if len(q_e) != system.n:
        raise DesignError(f"q_e must have {system.n} entries, got {len(q_e)}")
    at = dict(zip(system.q, q_e))
    assign = float((system.G_perp * system.grad_V)[0].subs(at).subs(system.nominal_subs()))
    if abs(assign) > 1e-9:
        raise DesignError(f"q_e = {q_e} cannot be an equilibrium of any IDA-PBC closed loop: G_perp grad V(q_e) = "
                          f"{assign:.4g} != 0 (the unactuated force does not vanish there)")
    return q_e


class _Numeric:
    """Numeric views of a derivation at the nominal system parameters (functions of the gains)."""

    def __init__(self, system: MechanicalSystem, d: Derivation):
        self.system, self.d = system, d
        sub = system.nominal_subs()
        ks, m0s, kzs, _ = (p.symbol for p in d.params)
        q = system.q
        at = dict(zip(q, d.q_e))
        self.Minv = np.array(system.Minv.subs(sub).subs(at), dtype=float)
        self.G = np.array(system.G.subs(sub), dtype=float)
        self.Md_e = sp.lambdify((ks, m0s), d.Md.subs(sub).subs(at), "numpy")
        Hp = hessian(d.Vd_p + d.k_lin * d.z, q).subs(sub).subs(at)
        self.Hp = sp.lambdify((ks,), Hp, "numpy")
        self.a = np.array(gradient(d.z, q).subs(sub).subs(at), dtype=float).ravel()
        self.w = np.array([float(sp.N(e.subs(sub).subs(at).subs(ks, 1)))
                           for e in ((d.n_r, d.n_a) if d.r == 0 else (d.n_a, d.n_r))])
        scan = [d.n_r, d.Md[d.r, d.r], d.z, d.Vd_p, d.u]
        self.scan = sp.lambdify((q[d.r],), [e.subs(sub).subs({ks: 1, m0s: 1}).subs(q[d.a], d.q_e[d.a])
                                            for e in scan], "numpy")

    def curvature(self) -> float:
        H = np.array(self.Hp(1.0), dtype=float)
        return float(self.w @ H @ self.w)

    def k_z_min(self, kappa: float) -> float:
        H = np.array(self.Hp(kappa), dtype=float)
        adj = np.array([[H[1, 1], -H[0, 1]], [-H[1, 0], H[0, 0]]])
        return max(0.0, -float(np.linalg.det(H)) / float(self.a @ adj @ self.a))

    def box(self) -> tuple:
        """Box around q_e (module docstring): MARGIN times the distance to the first singularity
        (the numeric path fixed it before fitting)."""
        d, s = self.d, self.system
        if d.box:
            return d.box
        lo_sys, hi_sys = s.coordinate_box()
        r = d.r
        qe = d.q_e[r]
        out = []
        ref = None
        for direction, limit in ((-1, lo_sys[r]), (1, hi_sys[r])):
            span = abs(limit - qe) if (limit - qe) * direction > 0 else 0.0
            grid = qe + direction * np.linspace(0.0, span, 4001)[1:] if span > 0 else np.array([])
            with np.errstate(all="ignore"):
                vals = [np.broadcast_to(np.asarray(v, dtype=complex), grid.shape) for v in self.scan(grid)] \
                    if grid.size else []
                if ref is None:
                    ref = [complex(np.asarray(v)) for v in self.scan(np.array(qe))]
            dist = span
            if grid.size:
                bad = np.zeros(grid.shape, bool)
                for k, v in enumerate(vals):
                    bad |= ~np.isfinite(v) | (np.abs(v.imag) > 1e-9 * np.maximum(1.0, np.abs(v.real)))
                    if k < 2:  # n_r and Md_rr keep their sign at q_e
                        bad |= np.sign(v.real) != np.sign(ref[k].real)
                    if k == 4:  # u: a sign change means M_ra crossed zero
                        bad |= np.sign(v.real) != np.sign(ref[k].real)
                if bad.any():
                    dist = MARGIN * abs(grid[int(np.argmax(bad))] - qe)
            out.append(qe + direction * dist)
        # the other coordinate: the system's range, centred on q_e
        box = [(float(lo_sys[i] + d.q_e[i]), float(hi_sys[i] + d.q_e[i])) for i in range(s.n)]
        box[r] = (float(out[0]), float(out[1]))
        return tuple(box)

    def A(self, kappa, m0, kz, kv) -> np.ndarray:
        Md = np.array(self.Md_e(kappa, m0), dtype=float)
        H = np.array(self.Hp(kappa), dtype=float) + kz * np.outer(self.a, self.a)
        n = 2
        return np.block([[np.zeros((n, n)), self.Minv],
                         [-Md @ self.Minv @ H, -kv * self.G @ self.G.T @ np.linalg.inv(Md)]])


#: Grids of :func:`gain_grid` (kappa log-spaced, m0 relative to M_aa(q_e), k_z relative to its scale).
KAPPA_GRID = tuple(float(v) for v in np.logspace(-2, 1, 7))
M0_GRID = (0.3, 1.0, 3.0)
KZ_GRID = (0.3, 1.0, 3.0, 10.0, 30.0)
KV_GRID = tuple(float(v) for v in np.logspace(-2, 3, 26))


def gain_grid(num: _Numeric, fixed: Mapping[str, float]) -> tuple[dict, np.ndarray, float]:
    """The default gains: over the grids above (a gain in ``fixed`` is held), the point that
    maximises the decay rate min(-Re lambda) of the linearised closed loop.  Returns
    (gains, eigenvalues, k_z_min at the chosen kappa)."""
    sys = num.system
    d = num.d
    at = dict(zip(sys.q, d.q_e))
    maa = abs(float(sys.M[d.a, d.a].subs(sys.nominal_subs()).subs(at)))
    grids = {"kappa": [fixed["kappa"]] if "kappa" in fixed else KAPPA_GRID,
             "m0": [fixed["m0"]] if "m0" in fixed else [maa * v for v in M0_GRID],
             "kv": [fixed["kv"]] if "kv" in fixed else KV_GRID}
    best = None
    for kappa in grids["kappa"]:
        H = np.array(num.Hp(kappa), dtype=float)
        kmin = num.k_z_min(kappa)
        if "k_z" in fixed:
            kzs = [fixed["k_z"]]
        else:
            scale = max(2 * kmin, abs(np.trace(H)) / max(float(num.a @ num.a), 1e-12), 1e-9)
            kzs = [scale * v for v in KZ_GRID if scale * v > kmin]
        for m0, kz, kv in itertools.product(grids["m0"], kzs, grids["kv"]):
            eig = np.linalg.eigvals(num.A(kappa, m0, kz, kv))
            rate = float(-eig.real.max())
            if best is None or rate > best[0] * (1 + 1e-9):
                best = (rate, dict(kappa=kappa, m0=m0, k_z=kz, kv=kv), eig, kmin)
    if best is None:
        raise DesignError("no gains on the default grid give Vd a strict minimum (k_z > k_z_min); give --gain k_z")
    return best[1], best[2], best[3]


def acosta_design(system: MechanicalSystem, *, q_e: Sequence[float] | None = None, ratio=None,
                  gains: Mapping[str, float] | None = None, ode: str = "auto") -> tuple[BoxedDesign, AcostaReport]:
    """Md(q_r), J2(q, p) IDA-PBC for the class of the module docstring.

    ``ratio`` fixes lambda (default: the first feasible of :data:`RATIOS`); ``gains`` overrides
    any of kappa, m0, k_z, kv (else :func:`gain_grid`); ``ode`` as in :func:`derive` (the numeric
    path returns a :class:`~idapbc.design.acosta_numeric.NumericDesign`).  Returns (design,
    report).  Raises :class:`DesignError` with the reason for every ratio tried when none is
    feasible."""
    if ode not in ODE_MODES:
        raise DesignError(f"ode must be one of {', '.join(ODE_MODES)}, got {ode!r}")
    qe = _qe(system, q_e)
    check_class(system)
    gains = dict(gains or {})
    unknown = set(gains) - set(GAIN_NAMES)
    if unknown:
        raise DesignError(f"unknown gain(s) {sorted(unknown)}; acosta2005's gains are {', '.join(GAIN_NAMES)}")
    for k, v in gains.items():
        if not (np.isfinite(v) and v > 0):
            raise DesignError(f"gain {k} must be a finite number > 0, got {v:g}")
    attempts = []
    chosen = None
    for lam in ((ratio,) if ratio is not None else RATIOS):
        try:
            d = derive(system, qe, lam, ode)
            num = _Numeric(system, d)
            curv = num.curvature()
        except DesignError as exc:
            attempts.append(Attempt(str(lam), False, str(exc)))
            if "M_ra(q_e)" in str(exc) or "curved" in str(exc):
                break  # the same for every lambda
            continue
        if not curv > 0:
            attempts.append(Attempt(str(lam), False, (
                f"wherever Md > 0 the particular part of Vd has curvature w^T Hess(Vd_p)(q_e) w = {curv:.4g} <= 0 "
                "along the characteristic direction w = N^T; Phi(z) is constant along it, so no Phi gives Vd a "
                "minimum at q_e"), curv))
            continue
        attempts.append(Attempt(str(lam), True, "feasible", curv))
        chosen = (d, num)
        break
    if chosen is None:
        lines = "; ".join(f"lambda = {a.ratio}: {a.reason}" for a in attempts)
        raise DesignError(f"no Md(q) IDA-PBC (acosta2005) for {system.name} at q_e = {qe}: {lines}")
    d, num = chosen
    box = num.box()
    choice, eig, kmin = gain_grid(num, gains)
    if "k_z" in gains and not gains["k_z"] > kmin:
        raise DesignError(f"k_z = {gains['k_z']:g} gives Vd no strict minimum at q_e: it must be > {kmin:.6g}")
    kappa, m0, kz, kv = (p.with_value(float(choice[k])) for k, p in zip(GAIN_NAMES, d.params))
    params = (kappa, m0, kz, kv)
    at = dict(zip(system.q, (_exact(v) for v in qe)))
    z_e = sp.simplify(d.z.subs(at))
    Vd = d.Vd_p + d.k_lin * (d.z - z_e) + kz.symbol * (d.z - z_e) ** 2 / 2
    consts = (("lambda", d.ratio), ("sigma", sp.Integer(d.sigma)),
              ("n_r(q_e)", sp.simplify(d.n_r.subs(at))), ("n_a(q_e)", sp.simplify(d.n_a.subs(at))),
              ("alpha_r(q_e)", sp.simplify(d.alpha[d.r].subs(at))),
              ("alpha_a(q_e)", sp.simplify(d.alpha[d.a].subs(at))),
              ("k_lin", d.k_lin), ("k_z_min", sp.Float(kmin)))
    if d.numeric:
        from idapbc.design.acosta_numeric import NumericDesign

        design: BoxedDesign = NumericDesign(
            system, d.Md, Vd, sp.Matrix([[kv.symbol]]), d.J2, qe, params, consts,
            name=f"Md(q) IDA-PBC for {system.name} (acosta2005, numeric KE ODE, synthesised)", box=box,
            fits=tuple(ft["name"] for ft in d.numeric["fits"]))
    else:
        design = BoxedDesign(system, d.Md, Vd, sp.Matrix([[kv.symbol]]), d.J2, qe, params, consts,
                             name=f"Md(q) IDA-PBC for {system.name} (acosta2005, synthesised)", box=box)
    edges = {"kappa": (KAPPA_GRID[0], KAPPA_GRID[-1]), "kv": (KV_GRID[0], KV_GRID[-1])}
    rules = {}
    for k in GAIN_NAMES:
        rules[k] = "user (--gain)" if k in gains else \
            "default: maximises the decay rate of the linearised closed loop over a grid"
        if k not in gains and k in edges and any(np.isclose(choice[k], e) for e in edges[k]):
            rules[k] += " (at the grid's edge: the rate may improve beyond it; override with --gain)"
    rules["k_lin"] = "fixed by grad Vd(q_e) = 0"
    report = AcostaReport(
        str(system.q[d.r]), str(d.ratio), tuple(attempts), f"{d.ode} = 0", str(d.ode_solution),
        (str(d.n_r), str(d.n_a)) if d.r == 0 else (str(d.n_a), str(d.n_r)), str(d.z), str(d.Vd_p), box, kmin,
        rules, {k: float(v) for k, v in choice.items()},
        tuple((float(e.real), float(e.imag)) for e in sorted(eig, key=lambda e: (e.real, e.imag))), d.numeric)
    return design, report
