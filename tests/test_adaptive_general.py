"""Prop. 1 generalised to Md(q), J2(q, p), G(q) (adaptive-friction-ce; docs/adaptive-general.md).

Symbolic: the storage identity dH_z/dt = -grad_p Hd^T Rd grad_p Hd along the actual closed loop
(unknown friction r symbolic), J skew, R = diag(0, G Kv G^T, 0).  Numeric: convergence on the
cart-pole with friction, H_z non-increasing, agreement with a separate NumPy field in scipy, the
refusal of the Psi1 variant with evidence that its obstruction term is non-zero, and the
constant-Md Prop. 1 unchanged.
"""

import numpy as np
import pytest
import sympy as sp

pytest.importorskip("jax")
from scipy.integrate import solve_ivp  # noqa: E402

from idapbc.control.controllers import AdaptiveFriction, AdaptiveFrictionCE, AdaptivePotential, make_controller  # noqa: E402
from idapbc.core.symbolic import gradient, jacobian  # noqa: E402
from idapbc.core.zerotest import simplify_residual  # noqa: E402
from idapbc.errors import DesignError, GainError  # noqa: E402
from idapbc.model.systems.plant import Plant  # noqa: E402
from idapbc.runs import zoo  # noqa: E402


@pytest.fixture(scope="module")
def cp():
    return zoo.get("cart-pole").design()


@pytest.fixture(scope="module")
def cp_ce(cp):
    return AdaptiveFrictionCE(cp, gamma=2.0)


# ---------------------------------------------------------------- symbolic claims
@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_storage_identity_simplifies_to_zero_on_cart_pole(cp_ce):
    """dH_z/dt + grad_p Hd^T Rd grad_p Hd = 0 for every (q, p, r_hat, r): Md(q1), J2(q, p) ≠ 0."""
    c, d, s = cp_ce, cp_ce.design, cp_ce.system
    assert not d.Md_constant and any(e != 0 for e in d.J2)
    pch = c.closed_loop()
    field_ = c.certification_field()
    Hdot = (gradient(pch.storage, pch.x).T * field_)[0, 0]
    damping = (d.grad_p_Hd.T * d.Rd * d.grad_p_Hd)[0, 0]
    # Every model and design constant symbolic, r included: exact for all parameter values.
    assert set(c.uncertain_symbols) <= Hdot.free_symbols
    # A generous time budget: the default SYMBOLIC_TIMEOUT_S is wall time, exceeded on a loaded machine.
    test = simplify_residual(Hdot + damping, s.q, timeout_s=600)
    assert test.zero and test.exact, test.describe()
    # Not vacuous: without the update law the friction error term remains (constants as rationals).
    sub = {k: sp.Rational(str(v)) for k, v in c.subs().items()}
    wrong = (gradient(pch.storage, pch.x).T * c._field_with_laws(c.u, 0 * c.xi_dot))[0, 0]
    assert not simplify_residual((wrong + damping).subs(sub), s.q, timeout_s=600).zero


def test_j_skew_and_r_is_the_injected_damping(cp_ce):
    d = cp_ce.design
    pch = cp_ce.closed_loop()
    n, m = d.system.n, d.system.m
    assert all(sp.simplify(e) == 0 for e in pch.J + pch.J.T)
    R_expected = sp.diag(sp.zeros(n, n), d.Rd, sp.zeros(m, m))
    assert all(sp.simplify(e) == 0 for e in pch.R - R_expected)
    # R = G Kv G^T with Kv > 0 numerically: PSD.
    assert np.linalg.eigvalsh(np.array(d.Rd.subs(d.subs()), dtype=float)).min() >= 0


@pytest.mark.parametrize("system", ["cart-pole", pytest.param("vtol", marks=pytest.mark.slow),
                                    pytest.param("ball-and-beam", marks=pytest.mark.slow)])
def test_certifies_on_zoo_systems(system):
    ctrl = make_controller("adaptive-friction-ce", zoo.get(system).design())
    report = ctrl.certify(samples=30, raise_on_failure=False)
    assert report.passed, report.format()


def test_certification_catches_a_wrong_update_sign(cp_ce):
    bad = cp_ce.with_laws(xi_dot=-cp_ce.xi_dot)
    assert not bad.certify(samples=10, raise_on_failure=False).passed


# ---------------------------------------------------------------- closed loop, numerically
def _numpy_closed_loop(ctrl, r):
    """The plant with friction r and the CE laws, assembled here from lambdified M, G, grad H, Md, u_IDA."""
    s, d = ctrl.system, ctrl.design
    sub = ctrl.subs()
    args = (list(s.q), list(s.p))
    f = {k: sp.lambdify(args, sp.Matrix(v).subs(sub), "numpy") for k, v in
         {"M": s.M, "G": s.G, "dH": s.grad_q_H, "Md": d.Md, "uida": d.u}.items()}
    gam = np.asarray(ctrl.gamma, dtype=float)
    n = s.n

    def rhs(_t, y):
        q, p, rhat = y[:n], y[n:2 * n], y[2 * n:]
        M, G, Md = (np.asarray(f[k](q, p), dtype=float) for k in ("M", "G", "Md"))
        v = G.T @ np.linalg.solve(M, p)
        vd = G.T @ np.linalg.solve(Md, p)
        u = np.asarray(f["uida"](q, p), dtype=float).ravel() + v * rhat
        pdot = -np.asarray(f["dH"](q, p), dtype=float).ravel() - G @ (r * v) + G @ u
        return np.concatenate([np.linalg.solve(M, p), pdot, -gam @ (v * vd)])
    return rhs


@pytest.fixture(scope="module")
def cp_run(cp_ce):
    from idapbc.sim.runner import simulate

    plant = Plant.of(cp_ce.system, friction=0.5)
    x0 = zoo.get("cart-pole").x0
    return simulate(plant, cp_ce, x0, 15.0, samples=151), x0


def test_cart_pole_with_friction_converges_and_storage_never_rises(cp_run):
    sol, _ = cp_run
    assert sol.success, sol.message
    assert np.abs(sol.q[-1]).max() < 1e-3 and np.abs(sol.p[-1]).max() < 1e-3
    # H_z = Hd + (r - r_hat)^2 / (2 gamma) is non-increasing (certified: dH_z/dt = -|..|_Rd^2).
    assert np.all(np.diff(sol.Hd) <= 1e-9 * max(1.0, sol.Hd[0]))
    assert sol.Hd[-1] < 0.5 * sol.Hd[0]


def test_simulated_field_agrees_with_independent_numpy_scipy(cp_ce, cp_run):
    sol, x0 = cp_run
    rhs = _numpy_closed_loop(cp_ce, np.array([0.5]))
    y0 = np.concatenate([x0, cp_ce.default_xi0()])
    ref = solve_ivp(rhs, (0.0, 15.0), y0, t_eval=sol.t, method="DOP853", rtol=1e-10, atol=1e-12)
    assert ref.success
    ours = np.hstack([sol.q, sol.p, sol.xi])
    assert np.abs(ours - ref.y.T).max() < 1e-5


# ---------------------------------------------------------------- the Psi1 variant: refused, with evidence
def _psi1(system):
    from idapbc.control.controllers.gains import psi1_matrix

    return psi1_matrix(system, gain=1.0, subs=system.nominal_subs()) if system.constant_input else \
        sp.Matrix(system.G * system.G.T * system.Minv)


def _at(expr, sub, point):
    return np.array(sp.Matrix(expr).subs(sub).subs(point).evalf(), dtype=float)


def test_psi1_variant_obstruction_terms_are_nonzero():
    """The terms named by the refusals (docs/adaptive-general.md) do not vanish on the zoo designs."""
    rng = np.random.default_rng(3)
    cp = zoo.get("cart-pole").design()
    s, sub = cp.system, cp.subs()
    P1 = _psi1(s)
    z2 = sp.Matrix(sp.symbols("w1 w2", real=True))
    pt = dict(zip(list(s.q) + list(s.p) + list(z2), rng.uniform(-0.8, 0.8, 6)))
    # Md(q): q-row term M^-1 Psi1 grad_q(z2^T Md^-1 z2)/2.
    kin = gradient((z2.T * cp.Md_inv * z2)[0, 0] / 2, s.q)
    assert np.abs(_at(s.Minv * P1 * kin, sub, pt)).max() > 1e-3
    # J2 != 0: unactuated term G_perp J2 Md^-1 Psi1 grad Vd.
    assert np.abs(_at(s.G_perp * cp.J2 * cp.Md_inv * P1 * cp.grad_Vd, sub, pt)).max() > 1e-3
    # G(q): G_perp(q) d/dt(Psi1 grad Vd) on the VTOL (constant Md, J2 = 0).
    vt = zoo.get("vtol").design()
    s, sub = vt.system, vt.subs()
    P1 = _psi1(s)
    term = s.G_perp * jacobian(P1 * vt.grad_Vd, s.q) * s.Minv * sp.Matrix(s.p)
    pt = dict(zip(list(s.q) + list(s.p), rng.uniform(-0.8, 0.8, 2 * s.n)))
    assert np.abs(_at(term, sub, pt)).max() > 1e-3


def test_refusals_name_the_assumption():
    cp = zoo.get("cart-pole").design()
    with pytest.raises(DesignError, match=r"constant Md \(Assumption 1 for Md: .*M\^-1 Psi1 grad_q.*adaptive-friction-ce"):
        AdaptiveFriction(cp)
    with pytest.raises(DesignError, match=r"Assumption 1 of Ryalat et al. 2021\) for its Psi1 term: .*G_perp\(q\).*adaptive-friction-ce"):
        AdaptiveFriction(zoo.get("vtol").design())
    with pytest.raises(DesignError, match=r"constant Md .*implemented as printed.*adaptive-potential-ce"):
        AdaptivePotential(cp, uncertain=("g",))
    with pytest.raises(GainError, match="does not take option"):
        make_controller("adaptive-friction-ce", cp, psi1_gain=1.0)


# ---------------------------------------------------------------- constant Md: Prop. 1 unchanged
def test_constant_md_prop1_equals_ce_when_psi1_is_zero():
    """On the Acrobot (constant Md, J2 = 0) adaptive-friction with Psi1 = 0 and the CE variant are one law."""
    design = zoo.get("acrobot").design()
    af, ce = AdaptiveFriction(design, gamma=0.7), AdaptiveFrictionCE(design, gamma=0.7)
    assert af.state_symbols == ce.state_symbols and af.uncertain_symbols == ce.uncertain_symbols
    sub = af.subs()
    rng = np.random.default_rng(5)
    syms = list(design.system.x) + list(af.state_symbols)
    for _ in range(3):
        pt = dict(zip(syms, rng.uniform(-2, 2, len(syms))))
        for a, b in ((af.u, ce.u), (af.xi_dot, ce.xi_dot)):
            va, vb = _at(a, sub, pt), _at(b, sub, pt)
            assert np.allclose(va, vb, rtol=1e-12, atol=1e-12) and np.abs(va).max() > 0


# ---------------------------------------------------------------- Prop. 2: the extension is derived, not implemented
def test_prop2_certainty_equivalence_extends_to_md_of_q_on_cart_pole():
    """docs/adaptive-general.md, Prop. 2: with u = u_IDA(theta_hat) and theta_hat' = -Gamma K^T Md^-1 p,
    K = F - Md M^-1 F_d, dH_z/dt = -grad_p Hd^T Rd grad_p Hd also for Md(q1), J2(q, p) (theta = g)."""
    from idapbc.control.controllers.parametrisation import linear_parametrisation

    d = zoo.get("cart-pole").design()
    s = d.system
    lp = linear_parametrisation(d, ("g",))
    (g,), gh = lp.theta, sp.Symbol("g_hat", real=True)
    assert not (d.J2.has(g) or d.Md.has(g) or d.Kv.has(g))
    K = lp.F - d.Md * s.Minv * lp.Fd
    assert all(simplify_residual(e, s.q).zero for e in s.G_perp * K)  # K lies in range(G)
    gam = sp.Rational(3, 2)
    u = d.u.xreplace({g: gh})
    xdot = sp.Matrix.vstack(s.vector_field(list(u)), -gam * K.T * d.grad_p_Hd)
    Hz = d.Hd + (gh - g) ** 2 / (2 * gam)
    Hdot = (gradient(Hz, list(s.x) + [gh]).T * xdot)[0, 0]
    damping = (d.grad_p_Hd.T * d.Rd * d.grad_p_Hd)[0, 0]
    sub = {k: sp.Rational(str(v)) for k, v in d.subs().items() if k != g}
    test = simplify_residual((Hdot + damping).subs(sub), s.q, timeout_s=600)
    assert test.zero and test.exact, test.describe()


@pytest.mark.slow
@pytest.mark.parametrize("system", ["cart-pole", "ball-and-beam"])
def test_closed_loop_claim_holds_exactly(system, monkeypatch):
    """certify(symbolic=True): dz/dt - F grad H_z simplifies to 0 with every constant symbolic."""
    from idapbc.core import defaults

    monkeypatch.setattr(defaults, "SYMBOLIC_TIMEOUT_S", 600.0)  # wall time; a loaded machine must not decide
    ctrl = make_controller("adaptive-friction-ce", zoo.get(system).design())
    report = ctrl.certify(samples=20, symbolic=True, raise_on_failure=False)
    assert report.passed and report.checks[0].symbolic == "0 (exact)", report.format()
