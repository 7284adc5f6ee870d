"""Prop. 2 generalised to Md(q), J2(q, p), G(q) (adaptive-potential-ce; docs/adaptive-general.md).

Symbolic: dH_z/dt = -grad_p Hd^T Rd grad_p Hd along the actual closed loop with the true theta and
theta_hat symbolic (cart-pole, theta = g: Md(q1), J2(q, p)), J skew, R = diag(0, G Kv G^T, 0).
Numeric: certify(), convergence with H_z non-increasing, agreement with a separate NumPy field
integrated by scipy, the refusal of a design whose Kv depends on theta, and equality with the
printed Prop. 2 on a constant-Md, J2 = 0 design.
"""

import dataclasses

import numpy as np
import pytest
import sympy as sp

pytest.importorskip("jax")
from scipy.integrate import solve_ivp  # noqa: E402

from idapbc.control.controllers import AdaptivePotential, AdaptivePotentialCE, make_controller  # noqa: E402
from idapbc.control.controllers.adaptive_potential_ce import require_theta_free  # noqa: E402
from idapbc.core.symbolic import gradient  # noqa: E402
from idapbc.core.zerotest import simplify_residual  # noqa: E402
from idapbc.errors import ParametrisationError  # noqa: E402
from idapbc.model.systems.plant import Plant  # noqa: E402
from idapbc.runs import zoo  # noqa: E402


@pytest.fixture(scope="module")
def cp():
    return zoo.get("cart-pole").design()


@pytest.fixture(scope="module")
def cp_ce(cp):
    return AdaptivePotentialCE(cp, uncertain=("g",), gamma=2.0)


# ---------------------------------------------------------------- symbolic claims
def test_storage_identity_simplifies_to_zero_on_cart_pole(cp_ce):
    """dH_z/dt + grad_p Hd^T Rd grad_p Hd = 0 for every (q, p, g_hat, g): Md(q1), J2(q, p) != 0."""
    c, d, s = cp_ce, cp_ce.design, cp_ce.system
    assert not d.Md_constant and any(e != 0 for e in d.J2)
    pch = c.closed_loop()
    grad = gradient(pch.storage, pch.x).T
    Hdot = (grad * c.certification_field())[0, 0]
    damping = (d.grad_p_Hd.T * d.Rd * d.grad_p_Hd)[0, 0]
    (g,) = c.uncertain_symbols
    assert g in Hdot.free_symbols and c.state_symbols[0] in Hdot.free_symbols
    # Other constants as exact rationals (g and g_hat stay symbolic): exact for every g, g_hat.
    sub = {k: sp.Rational(str(v)) for k, v in c.subs().items()}
    test = simplify_residual((Hdot + damping).subs(sub), s.q, timeout_s=600)
    assert test.zero and test.exact, test.describe()
    # Not vacuous: without the update law the cross term (grad_p Hd)^T K theta_tilde remains.
    wrong = (grad * c._field_with_laws(c.u, 0 * c.xi_dot))[0, 0]
    assert not simplify_residual((wrong + damping).subs(sub), s.q, timeout_s=600).zero


def test_j_skew_r_is_the_injected_damping_and_k_lies_in_range_g(cp_ce):
    d, s = cp_ce.design, cp_ce.system
    pch = cp_ce.closed_loop()
    n, k = s.n, 1
    assert all(simplify_residual(e, s.q).zero for e in pch.J + pch.J.T)
    R_expected = sp.diag(sp.zeros(n, n), d.Rd, sp.zeros(k, k))
    assert all(simplify_residual(e, s.q).zero for e in pch.R - R_expected)
    assert np.linalg.eigvalsh(np.array(d.Rd.subs(d.subs()), dtype=float)).min() >= 0
    # The (2,2) block carries J2 (not only -Rd as printed in eq. 38), and J2 != 0 here.
    J22 = pch.J.extract(list(range(n, 2 * n)), list(range(n, 2 * n)))
    assert all(simplify_residual(e, s.q).zero for e in J22 - d.J2) and any(e != 0 for e in d.J2)
    assert all(simplify_residual(e, s.q).zero for e in s.G_perp * cp_ce.K)


def test_certifies_on_cart_pole(cp_ce):
    report = cp_ce.certify(samples=30, raise_on_failure=False)
    assert report.passed, report.format()


@pytest.mark.slow
@pytest.mark.parametrize("system,theta", [("inertia-wheel", "m3"), ("ball-and-beam", "g"), ("pendubot", "c5"),
                                          ("vtol", "g")])
def test_certifies_on_zoo_systems(system, theta):
    # The Pendubot and the VTOL certify but are not registered (docs/adaptive-general.md, Numbers).
    ctrl = make_controller("adaptive-potential-ce", zoo.get(system).design(), uncertain=(theta,))
    report = ctrl.certify(samples=30, raise_on_failure=False)
    assert report.passed, report.format()


def test_certification_catches_a_wrong_update_sign(cp_ce):
    bad = cp_ce.with_laws(xi_dot=-cp_ce.xi_dot)
    assert not bad.certify(samples=10, raise_on_failure=False).passed


# ---------------------------------------------------------------- closed loop, numerically
TRUE_G, G_HAT0, T1 = 9.81, 9.0, 15.0


def _numpy_closed_loop(ctrl, g_true):
    """The plant with the true g and the CE laws, assembled here from lambdified pieces.

    u_IDA is evaluated at g_hat; K = F - Md M^-1 F_d is rebuilt here from grad V and grad Vd.
    """
    s, d = ctrl.system, ctrl.design
    (g,) = ctrl.uncertain_symbols
    sub = ctrl.subs()
    gh = sp.Symbol("gh")
    args = (list(s.q), list(s.p), gh)
    F = sp.Matrix(s.grad_V).diff(g)
    Fd = sp.Matrix(d.grad_Vd).diff(g)
    exprs = {"M": s.M, "G": s.G, "Md": d.Md, "F": F, "Fd": Fd,
             "dH": s.grad_q_H.subs(g, g_true), "u": d.u.subs(g, gh)}
    f = {k: sp.lambdify(args, sp.Matrix(v).subs(sub), "numpy") for k, v in exprs.items()}
    gam = float(np.asarray(ctrl.gamma).ravel()[0])
    n = s.n

    def rhs(_t, y):
        q, p, th = y[:n], y[n:2 * n], y[2 * n]
        M, G, Md, Fm, Fdm = (np.asarray(f[k](q, p, th), dtype=float) for k in ("M", "G", "Md", "F", "Fd"))
        K = Fm - Md @ np.linalg.solve(M, Fdm)
        u = np.asarray(f["u"](q, p, th), dtype=float).ravel()
        pdot = -np.asarray(f["dH"](q, p, th), dtype=float).ravel() + G @ u
        thdot = -gam * (K.T @ np.linalg.solve(Md, p))
        return np.concatenate([np.linalg.solve(M, p), pdot, thdot])
    return rhs


@pytest.fixture(scope="module")
def cp_run(cp_ce):
    from idapbc.sim.runner import simulate

    plant = Plant.of(cp_ce.system, values={"g": TRUE_G})
    x0 = zoo.get("cart-pole").x0
    return simulate(plant, cp_ce, x0, T1, xi0=[G_HAT0], samples=151), x0


def test_cart_pole_converges_with_a_wrong_estimate_and_storage_never_rises(cp_run):
    sol, _ = cp_run
    assert sol.success, sol.message
    assert abs(sol.xi[0, 0] - TRUE_G) > 0.5  # the estimate starts wrong
    assert np.abs(sol.q[-1]).max() < 1e-3 and np.abs(sol.p[-1]).max() < 1e-3
    # H_z = Hd + (g_hat - g)^2 / (2 gamma) is non-increasing (certified: dH_z/dt = -|Md^-1 p|_Rd^2).
    assert np.all(np.diff(sol.Hd) <= 1e-9 * max(1.0, sol.Hd[0]))
    assert sol.Hd[-1] < 0.5 * sol.Hd[0]
    # At rest the storage left is the estimation error alone (g_hat need not reach g).
    assert sol.Hd[-1] == pytest.approx((sol.xi[-1, 0] - TRUE_G) ** 2 / (2 * 2.0), rel=1e-4, abs=1e-9)


def test_simulated_field_agrees_with_independent_numpy_scipy(cp_ce, cp_run):
    sol, x0 = cp_run
    rhs = _numpy_closed_loop(cp_ce, TRUE_G)
    y0 = np.concatenate([x0, [G_HAT0]])
    ref = solve_ivp(rhs, (0.0, T1), y0, t_eval=sol.t, method="DOP853", rtol=1e-10, atol=1e-12)
    assert ref.success
    ours = np.hstack([sol.q, sol.p, sol.xi])
    assert np.abs(ours - ref.y.T).max() < 1e-5


# ---------------------------------------------------------------- scope
def test_refuses_a_design_whose_kv_depends_on_theta(cp):
    (g,) = (cp.system.symbol("g"),)
    # A valid design (Kv > 0 at the nominal g), but u_IDA is then not affine in g.
    bad = dataclasses.replace(cp, Kv=cp.Kv * g / sp.Float(9.81))
    with pytest.raises(ParametrisationError, match=r"needs Md, J2, Kv and G free of the uncertain parameter.*"
                                                   r"this design's Kv depends on g") as exc:
        AdaptivePotentialCE(bad, uncertain=("g",))
    assert "\n" not in str(exc.value)
    # J2 and Md are named the same way (such designs fail the matching, so the check is called directly).
    for field, scaled in (("J2", cp.J2 * g), ("Md", cp.Md * g)):
        with pytest.raises(ParametrisationError, match=rf"this design's {field} depends on g"):
            require_theta_free(dataclasses.replace(cp, **{field: scaled}), ("g",), "who")
    # A parameter of M is not a potential parameter (eq. 33).
    with pytest.raises(ParametrisationError, match="inertia matrix"):
        AdaptivePotentialCE(cp, uncertain=("m",))


def test_equals_printed_prop2_on_a_constant_md_design():
    """Disk-on-disk (constant Md, J2 = 0, constant G): the laws and claim are those of eq. 35-38."""
    d = zoo.get("disk-on-disk").design()
    a, b = AdaptivePotential(d, gamma=1.5), AdaptivePotentialCE(d, gamma=1.5)
    for x, y in ((a.u, b.u), (a.xi_dot, b.xi_dot), (a.closed_loop().F, b.closed_loop().F)):
        assert all(sp.simplify(e) == 0 for e in x - y)
    assert sp.simplify(a.closed_loop().storage - b.closed_loop().storage) == 0
    assert b.certify(samples=20, raise_on_failure=False).passed


@pytest.mark.parametrize("system", [name for name in zoo.names() if "adaptive-potential-ce" in zoo.get(name).controllers])
def test_registered_systems_keep_the_target_as_equilibrium_for_every_estimate(system):
    """K(q_e) = 0: at (q_e, 0) p' = K theta_tilde vanishes for any theta_hat (the VTOL, with
    grad V = g e_y, has K(q_e) != 0 and settles off target; docs/adaptive-general.md)."""
    entry = zoo.get(system)
    ctrl = make_controller("adaptive-potential-ce", entry.design(), uncertain=entry.uncertain)
    at = dict(zip(ctrl.system.q, ctrl.design.q_e))
    K = np.array(sp.Matrix(ctrl.K).subs(ctrl.subs()).subs(at).evalf(), dtype=float)
    assert np.abs(K).max() < 1e-12
    F = np.array(ctrl.parametrisation.F.subs(ctrl.subs()).subs(dict(zip(ctrl.system.q, [0.3] * ctrl.system.n)))
                 .evalf(), dtype=float)
    assert np.abs(F).max() > 1e-3  # theta does enter the model away from q_e
