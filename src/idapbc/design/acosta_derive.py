"""The construction of the Acosta et al. (2005) route (:mod:`idapbc.design.acosta`): the kinetic-energy
ODE in the coordinate M depends on, its symbolic or numeric solution, and the potential-energy
matching along the characteristics."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from idapbc.core.symbolic import Matrix, gradient
from idapbc.design.acosta_symbolic import (
    _antiderivative,
    _compact,
    _exact,
    _horner,
    _pick_branches,
    _tidy,
    _tidy_bounded,
    _tidy_exp,
    _zero,
)
from idapbc.errors import DesignError, NoClosedForm
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter

_SRC = "idapbc.design.acosta (Md(q_r) synthesis, Acosta et al. 2005 route)"
GAIN_NAMES = ("kappa", "m0", "k_z", "kv")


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


#: The declared box is this fraction of the distance from q_e to the first singularity.
MARGIN = 0.75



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
