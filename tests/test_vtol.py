"""The planar VTOL aircraft: G(theta) in the core, its derived constant-Md IDA-PBC, and the
refusal of the adaptive controllers (Assumption 1: constant G)."""

import json
import math

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

import idapbc
from idapbc import DesignError, Plant, simulate
from idapbc.control.controllers.adaptive_friction import AdaptiveFriction
from idapbc.control.controllers.adaptive_potential import AdaptivePotential
from idapbc.control.controllers.adaptive_potential_st import AdaptivePotentialST
from idapbc.control.controllers.classical import IDAPBC
from idapbc.core.symbolic import gradient
from idapbc.core.zerotest import simplify_residual
from idapbc.design.vtol import ZOO_INFO, vtol_design
from idapbc.model.systems.vtol import vtol

idapbc.configure()


@pytest.fixture(scope="module")
def design():
    return vtol_design()


@pytest.fixture(scope="module")
def controller(design):
    return IDAPBC(design)


# ---------------------------------------------------------------- model with G(theta)
def test_model_is_the_pvtol_equations():
    # The field (eq. 12) with M = I, V = g y and G(theta) against the equations written out by hand.
    s = vtol()
    x, y, th = s.q
    eps, g = s.symbol("eps"), s.symbol("g")
    u1, u2 = sp.symbols("u1 u2", real=True)
    f = s.vector_field([u1, u2])
    by_hand = [-u1 * sp.sin(th) + eps * u2 * sp.cos(th), u1 * sp.cos(th) + eps * u2 * sp.sin(th) - g, u2]
    assert list(f[:3]) == list(s.p)
    for got, want in zip(f[3:], by_hand):
        assert sp.simplify(got - want) == 0
    assert not s.constant_input


def test_g_perp_and_g_dagger_of_theta():
    s = vtol()
    th, eps = s.q[2], s.symbol("eps")
    assert all(simplify_residual(e, s.q).zero for e in s.G_perp * s.G)
    assert all(simplify_residual(e, s.q).zero for e in s.G_dagger * s.G - sp.eye(2))
    # proportional to [cos, sin, -eps]: full rank at every theta (no division by cos theta)
    row = s.G_perp.row(0)
    ref = sp.Matrix([[sp.cos(th), sp.sin(th), -eps]])
    assert all(sp.simplify(row[i] * ref[j] - row[j] * ref[i]) == 0 for i in range(3) for j in range(3))
    f = sp.lambdify([th], s.G_perp.subs(s.nominal_subs()))
    assert min(np.linalg.norm(np.array(f(t), float)) for t in np.linspace(-np.pi, np.pi, 73)) > 0.99


def test_friction_plant_is_q_dependent():
    # R_f = G(theta) diag(r) G(theta)^T: the plant field carries it at the state's theta.
    s = vtol()
    plant = Plant.of(s, friction=[0.3, 0.7])
    subs = dict(zip(plant.parameter_symbols, plant.parameter_vector()))
    field = plant.field.xreplace(dict(zip(plant.u_symbols, (0, 0)))).subs(subs)
    state = {s.q[0]: 0.1, s.q[1]: -0.2, s.q[2]: 0.7, s.p[0]: 0.5, s.p[1]: -1.0, s.p[2]: 0.3}
    got = np.array(field.subs(state), float).ravel()[3:]
    G = np.array(s.G.subs(s.nominal_subs()).subs(state), float)
    p = np.array([0.5, -1.0, 0.3])
    want = -np.array([0.0, 9.81, 0.0]) - G @ np.diag([0.3, 0.7]) @ G.T @ p
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------- the design
def test_design_verifies_with_exact_residuals(design):
    report = design.verify(samples=100)
    assert report.passed, report.format()
    checks = {c.name: c for c in report.checks}
    for name in ("kinetic-energy matching", "potential-energy matching", "J2 skew-symmetric", "Md symmetric"):
        assert checks[name].symbolic == "0 (exact)", checks[name].line()


def test_pe_matching_by_finite_differences(design):
    # Independent of the design's symbolic gradients: G_perp(q) (grad V - Md grad Vd) with a
    # central-difference gradient of Vd at random q on the strip.
    s = design.system
    sub = design.subs()
    Vd = sp.lambdify([s.q], design.Vd.subs(sub))
    Md = np.array(design.Md.subs(sub), float)
    eps, g = s.values()["eps"], s.values()["g"]
    h = 1e-6
    for q in design.sample_states(20, seed=3)[:, :3]:
        grad = np.array([(Vd(q + h * e) - Vd(q - h * e)) / (2 * h) for e in np.eye(3)])
        gp = np.array([math.cos(q[2]), math.sin(q[2]), -eps])
        assert abs(gp @ (np.array([0.0, g, 0.0]) - Md @ grad)) < 1e-6 * max(1.0, np.abs(grad).max())


def test_md_positive_and_vd_strict_minimum_at_hover(design):
    s = design.system
    sub = design.subs()
    assert np.linalg.eigvalsh(np.array(design.Md.subs(sub), float)).min() > 0
    at0 = dict(zip(s.q, (0, 0, 0)))
    assert all(abs(float(e.subs(sub).subs(at0))) < 1e-12 for e in gradient(design.Vd, s.q))
    H = np.array(sp.hessian(design.Vd, s.q).subs(sub).subs(at0), float)
    assert np.linalg.eigvalsh(H).min() > 0
    # the particular part's curvature along theta is g / (c - f eps) > 0 (docs/systems/vtol.md)
    c, v = design.constant_values(), design.values()
    assert c["c"] > v["f"] * v["eps"] and c["curvature_theta"] == pytest.approx(v["g"] / (c["c"] - v["f"] * v["eps"]))


def test_curvature_along_the_characteristic_is_g_w3(design):
    # Along a characteristic gamma' = w(gamma) the PDE gives d/ds Vd = g sin(theta), hence at hover
    # w^T Hess(Vd) w = g w3(0) = g (Md[0, 2] - eps Md[2, 2]) whatever Phi: the reason c > f eps is needed.
    s = design.system
    sub = design.subs()
    at0 = dict(zip(s.q, (0, 0, 0)))
    Md = np.array(design.Md.subs(sub), float)
    eps, g = s.values()["eps"], s.values()["g"]
    w = Md @ np.array([1.0, 0.0, -eps])
    H = np.array(sp.hessian(design.Vd, s.q).subs(sub).subs(at0), float)
    assert w @ H @ w == pytest.approx(g * w[2], rel=1e-10) and w[2] > 0


def test_vd_is_a_barrier_at_the_strip_edges(design):
    # Vd -> +infinity as cos(theta) -> k, so a closed loop with Hd non-increasing stays on the strip.
    s = design.system
    Vd = sp.lambdify([s.q], design.Vd.subs(design.subs()))
    edge = math.acos(design.constant_values()["k"])
    for side in (-1, 1):
        vals = [Vd(np.array([0.0, 0.0, side * edge * (1 - d)])) for d in (1e-2, 1e-4, 1e-6)]
        assert vals[0] < vals[1] < vals[2] and vals[2] > 100


def test_design_refuses_infeasible_parameters():
    with pytest.raises(DesignError, match="tau must be in"):
        vtol_design(tau=1.0)
    with pytest.raises(DesignError, match="not positive definite"):
        vtol_design(a=0.1)


# ---------------------------------------------------------------- closed loop
def test_closed_loop_is_the_claimed_pch_form(controller):
    assert controller.certify(samples=60, raise_on_failure=False).passed


def _hand_field(design):
    """scipy reference: the PVTOL equations typed by hand, closed by the design's u (NumPy)."""
    s = design.system
    u = design.u_function(backend="numpy")
    eps, g = s.values()["eps"], s.values()["g"]

    def f(t, z):
        q, p = z[:3], z[3:]
        u1, u2 = np.ravel(u(q, p))
        th = q[2]
        return [p[0], p[1], p[2], -u1 * math.sin(th) + eps * u2 * math.cos(th),
                u1 * math.cos(th) + eps * u2 * math.sin(th) - g, u2]

    return f


def test_converges_from_zoo_initial_condition_and_agrees_with_scipy(design, controller):
    x0, t1 = ZOO_INFO["x0"], ZOO_INFO["t1"]
    sol = simulate(design.system, controller, x0, t1, samples=151)
    assert sol.success, sol.message
    assert np.abs(sol.q[-1]).max() < 1e-6 and np.abs(sol.p[-1]).max() < 1e-6
    assert np.all(np.diff(sol.Hd) <= 1e-9 * max(1.0, sol.Hd[0]))
    assert np.abs(sol.q[:, 2]).max() < design.theta_limit()
    ref = solve_ivp(_hand_field(design), (0.0, t1), list(x0), t_eval=sol.t, rtol=1e-10, atol=1e-12,
                    method="DOP853")
    assert ref.success
    np.testing.assert_allclose(np.hstack([sol.q, sol.p]), ref.y.T, atol=1e-6)


def test_zoo_registration_repeats_zoo_info(design):
    from idapbc.runs import zoo

    entry = zoo.get("vtol")
    assert entry.x0 == tuple(ZOO_INFO["x0"]) and entry.t1 == ZOO_INFO["t1"] and entry.title == ZOO_INFO["title"]
    assert entry.controllers == tuple(ZOO_INFO["controllers"]) and entry.doc == ZOO_INFO["source"]
    built = entry.design()  # may come from the artefact cache: compared by value
    assert len(ZOO_INFO["x0"]) == 2 * design.system.n and built.system.name == "vtol"
    assert built.Md == design.Md and sp.simplify(built.Vd - design.Vd) == 0


# ---------------------------------------------------------------- adaptive controllers refuse G(q)
@pytest.mark.parametrize("make", [
    lambda d: AdaptiveFriction(d),
    lambda d: AdaptivePotential(d, uncertain=("g",)),
    lambda d: AdaptivePotentialST(d, uncertain=("g",)),
], ids=["prop1", "prop2", "prop3"])
def test_adaptive_controllers_refuse_q_dependent_g(design, make):
    with pytest.raises(DesignError, match=r"constant input matrix G \(Assumption 1 of Ryalat et al. 2021\)"):
        make(design)


def test_estimated_controller_refuses_q_dependent_g(design):
    from idapbc.control.controllers.estimated import EstimatedController

    with pytest.raises(DesignError, match="Assumption 1"):
        EstimatedController(design, base="adaptive-friction")


def test_cli_refuses_adaptive_on_vtol(capsys):
    from idapbc.cli import main

    rc = main(["simulate", "vtol", "--controller", "adaptive-friction", "--json"])
    err = capsys.readouterr().err
    assert rc == 2 and "Assumption 1" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_cli_verify_and_simulate(capsys):
    from idapbc.cli import main

    assert main(["verify", "vtol", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["passed"]
    assert report["residuals"]["potential-energy matching"]["symbolic"] == "0 (exact)"
    assert main(["simulate", "vtol", "--controller", "ida-pbc", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["outcome"]["verdict"] == "converged"


# ---------------------------------------------------------------- the VTOL as a model file (G(theta))
VTOL_TOML = """
version = 1

[system]
name = "vtol"
coordinates = ["x", "y", "theta"]
angles = [false, false, true]
coordinate_units = ["m", "m", "rad"]
inertia = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
potential = "g*y"
input = [["-sin(theta)", "eps*cos(theta)"], ["cos(theta)", "eps*sin(theta)"], [0, 1]]

[parameters]
eps = { value = 0.1, kind = "positive", unit = "m" }
g = { value = 9.81, kind = "positive", unit = "m/s^2" }

[design]
Md = [["a", 0, "c"], [0, "d", 0], ["c", 0, "f"]]
Kv = [["kv1", 0], [0, "kv2"]]
Vd = "-(g/c)*log((cos(theta) - k)/(1 - k)) + kx*(x - (a/c)*theta - kz*log((1 - k*cos(theta) + r*sin(theta))/(cos(theta) - k)))**2/2 + ky*(y + (d/c)*log((cos(theta) - k)/(1 - k)))**2/2"
box = [[-2, 2], [-2, 2], [-1.2347538538827003, 1.2347538538827003]]

[design.parameters]
a = { value = 0.8, kind = "positive" }
d = { value = 0.8, kind = "positive" }
c = { value = 1.269848484848485, kind = "positive", description = "Md[0, 2] = f eps / k of the zoo design (f = 3.4)" }
tau = { value = 0.76, kind = "positive" }
kx = { value = 6.0, kind = "positive" }
ky = { value = 2.0, kind = "positive" }
kv1 = { value = 1.2, kind = "positive" }
kv2 = { value = 6.0, kind = "positive" }

[design.derived]
k = "(1 - tau**2)/(1 + tau**2)"
r = "2*tau/(1 + tau**2)"
f = "c*k/eps"
kz = "eps*(a*f - c**2)/(c**2*r)"

[simulation]
x0 = [1.0, -0.5, 0.3, 0, 0, 0]
t1 = 30
"""


def test_vtol_model_file_verifies_like_the_zoo_design(tmp_path, design):
    """A G(theta) model file loads (MechanicalSystem's checks apply) and verifies as the zoo VTOL does.

    The file takes c = Md[0, 2] as its parameter and derives f = c k / eps (the zoo takes f and derives
    c): the same design, but written with f as the parameter z1**2 would expand past the model files'
    term limit (derived constants are substituted before the estimate)."""
    from idapbc.design.modelfile import load_model

    path = tmp_path / "vtol.toml"
    path.write_text(VTOL_TOML, encoding="utf-8")
    bundle = load_model(str(path))
    assert not bundle.system.constant_input
    assert sp.simplify(bundle.system.G - design.system.G) == sp.zeros(3, 2)
    # the file's box is the zoo design's strip |theta| < 0.95 arccos(k)
    assert math.isclose(bundle.design.coordinate_box()[1][2], design.theta_limit(), rel_tol=1e-12)
    assert math.isclose(dict(bundle.design.constant_values())["f"], 3.4, rel_tol=1e-12)
    mine, zoo = bundle.design.verify(samples=100), design.verify(samples=100)
    assert mine.passed == zoo.passed is True, mine.format()
    assert [(c.name, c.passed, c.symbolic_zero) for c in mine.checks] == [(c.name, c.passed, c.symbolic_zero) for c in zoo.checks]
    # and the same control law at states inside the strip
    X = design.sample_states(64, seed=3)
    a = bundle.design.u_function(backend="numpy")(X[:, :3], X[:, 3:])
    b = design.u_function(backend="numpy")(X[:, :3], X[:, 3:])
    assert np.all(np.isfinite(b))
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(b).max())
    with pytest.raises(DesignError, match=r"constant input matrix G \(Assumption 1"):
        AdaptiveFriction(bundle.design)


def test_model_file_g_of_q_rank_is_checked(tmp_path):
    """A G(q) that loses rank at some q is refused with the input key named."""
    from idapbc.design.modelfile import load_model
    from idapbc.errors import IDAPBCError

    text = VTOL_TOML.replace('input = [["-sin(theta)", "eps*cos(theta)"], ["cos(theta)", "eps*sin(theta)"], [0, 1]]',
                             'input = [["sin(theta)", 0], [0, 1], [0, 0]]')
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(IDAPBCError, match=r"\[system\]\.input: G\(q\) of vtol must have rank 2"):
        load_model(str(path))
