"""Zoo systems: parameter values, physical constructors, the inertia-wheel pendulum and the Pendubot."""

import numpy as np
import pytest
import sympy as sp

import idapbc
from cli_helpers import run as _cli
from idapbc import DesignError, IDAPBCDesign, ModelError, ParameterError, Plant, simulate
from idapbc.control.controllers.adaptive_friction import AdaptiveFriction
from idapbc.control.controllers.classical import IDAPBC
from idapbc.core.zerotest import simplify_residual
from idapbc.design.acrobot import acrobot_design
from idapbc.design.inertia_wheel import ZOO_INFO as IWP_INFO
from idapbc.design.inertia_wheel import inertia_wheel_design
from idapbc.model.systems.acrobot import acrobot, acrobot_from_physical, two_link_constants
from idapbc.model.systems.inertia_wheel import inertia_wheel
from idapbc.model.systems.pendubot import pendubot, pendubot_from_physical

if hasattr(idapbc, "configure"):
    idapbc.configure()

PHYS = ("m1", "m2", "l1", "lc1", "lc2", "I1", "I2")


# ---------------------------------------------------------------- parameter values
def test_with_values_keeps_units_and_records_sources():
    s = acrobot()
    t = s.with_values(c1=1.5, c4=2.0, source="my bench")
    assert t.values()["c1"] == 1.5 and t.values()["c4"] == 2.0
    assert t.values()["c2"] == s.values()["c2"]
    for name in s.parameter_names:
        assert t.parameter(name).unit == s.parameter(name).unit
        assert t.parameter(name).description == s.parameter(name).description
    assert "my bench" in t.parameter("c1").source and "2.3333" in t.parameter("c1").source
    assert t.parameter("c2").source == s.parameter("c2").source
    assert t.M == s.M and t.V == s.V  # the model is unchanged; only values are
    assert acrobot(c1=1.5, c4=2.0).values() == s.with_values(c1=1.5, c4=2.0).values()


def test_every_zoo_model_takes_values():
    from idapbc.model.systems.ball_and_beam import ball_and_beam
    from idapbc.model.systems.disk_on_disk import disk_on_disk

    for make, name, value in ((acrobot, "c3", 1.5), (pendubot, "c1", 0.04), (inertia_wheel, "m3", 0.5),
                              (disk_on_disk, "r2", 0.1), (cart_pole, "mc", 2.0), (ball_and_beam, "L", 0.5)):
        s = make(**{name: value})
        assert s.values()[name] == value and s.values() == make().values() | {name: value}


def test_with_values_rejects_bad_values():
    with pytest.raises(ParameterError, match="no parameter 'c9'"):
        acrobot(c9=1.0)
    with pytest.raises(ParameterError, match="must be > 0"):
        acrobot().with_values(c2=-1.0)
    # c3^2 > c1 c2 makes M indefinite at q2 = 0.
    with pytest.raises(ModelError, match="not positive definite"):
        acrobot(c1=1.0, c2=2.0)
    with pytest.raises(ParameterError, match="lc1"):
        acrobot_from_physical(1, 1, 1, 1.5, 0.5, 0.1, 0.1)


def _two_link_lagrangian():
    """M(q) and V(q) of a two-link planar arm by Lagrange's method (sympy.physics.mechanics).

    q1: link 1 from the upright, q2: link 2 relative to link 1, gravity along -y.
    """
    me = pytest.importorskip("sympy.physics.mechanics")
    q1, q2 = me.dynamicsymbols("q1 q2")
    u1, u2 = me.dynamicsymbols("q1 q2", 1)
    m1, m2, l1, lc1, lc2, I1, I2, g = sp.symbols("m1 m2 l1 lc1 lc2 I1 I2 g", positive=True)
    N = me.ReferenceFrame("N")
    A = N.orientnew("A", "Axis", [q1, N.z])
    B = A.orientnew("B", "Axis", [q2, A.z])
    pivot = me.Point("O")
    pivot.set_vel(N, 0)
    P1 = pivot.locatenew("P1", lc1 * A.y)
    J = pivot.locatenew("J", l1 * A.y)
    P2 = J.locatenew("P2", lc2 * B.y)
    for pt in (P1, J, P2):
        pt.v2pt_theory(pivot if pt is not P2 else J, N, A if pt is not P2 else B)
    link1 = me.RigidBody("link1", P1, A, m1, (me.inertia(A, 0, 0, I1), P1))
    link2 = me.RigidBody("link2", P2, B, m2, (me.inertia(B, 0, 0, I2), P2))
    link1.potential_energy = m1 * g * P1.pos_from(pivot).dot(N.y)
    link2.potential_energy = m2 * g * P2.pos_from(pivot).dot(N.y)
    L = me.Lagrangian(N, link1, link2)
    lm = me.LagrangesMethod(L, [q1, q2])
    lm.form_lagranges_equations()
    x1, x2 = sp.symbols("q1 q2", real=True)
    to_plain = {q1: x1, q2: x2}
    M = lm.mass_matrix.subs({u1: 0, u2: 0}).subs(to_plain)
    # Generalised forces at rest are -grad V: recover V from the potential energies.
    V = (link1.potential_energy + link2.potential_energy).subs(to_plain)
    forcing_at_rest = lm.forcing.subs({u1: 0, u2: 0}).subs(to_plain)
    return (x1, x2), M, V, forcing_at_rest, (m1, m2, l1, lc1, lc2, I1, I2, g)


@pytest.mark.parametrize("make", [acrobot, pendubot])
def test_two_link_constants_match_lagrangian(make):
    (x1, x2), M_lag, V_lag, f_rest, phys = _two_link_lagrangian()
    s = make()
    consts = two_link_constants(*phys[:7])
    subs = {s.symbol(k): v for k, v in consts.items()} | {s.symbol("g"): phys[7]}
    ren = dict(zip(s.q, (x1, x2)))
    M = s.M.subs(subs).xreplace(ren)
    V = s.V.subs(subs).xreplace(ren)
    assert all(sp.simplify(e) == 0 for e in M - M_lag)
    assert sp.simplify(V - V_lag) == 0
    grad = sp.Matrix([sp.diff(V, x) for x in (x1, x2)])
    assert all(sp.simplify(e) == 0 for e in f_rest + grad)


def test_physical_constructors_give_the_constants(rng):
    vals = dict(zip(PHYS, rng.uniform(0.2, 2.0, 7)))
    vals["lc1"] = 0.4 * vals["l1"]
    expected = two_link_constants(*(vals[k] for k in PHYS))
    for make in (acrobot_from_physical, pendubot_from_physical):
        s = make(**vals, g=9.81)
        got = s.values()
        for k, v in expected.items():
            assert got[k] == pytest.approx(v, rel=1e-14)
        assert "computed from physical parameters" in s.parameter("c1").source
        assert s.parameter("c1").unit == "kg m^2"
    assert pendubot().G == sp.Matrix([1, 0]) and acrobot().G == sp.Matrix([0, 1])


def _capsule_inertia(mass: float, length: float, radius: float) -> float:
    """Transverse inertia about the centre of a capsule (cylinder + two hemispheres), uniform density.

    Cylinder m_c (L^2/12 + r^2/4); each hemisphere (mass m_s/2) 2/5 (m_s/2) r^2 about its base
    diameter, shifted from its centroid (3r/8 from the base) to the capsule centre.
    """
    vc, vs = np.pi * radius ** 2 * length, 4.0 / 3.0 * np.pi * radius ** 3
    mc, ms = mass * vc / (vc + vs), mass * vs / (vc + vs)
    cyl = mc * (length ** 2 / 12 + radius ** 2 / 4)
    hemis = ms * (2 * radius ** 2 / 5 + length ** 2 / 4 + 3 * length * radius / 8)
    return cyl + hemis


def test_dm_control_acrobot_constants():
    # Assumption (dm_control's acrobot.xml was not available here): unit-mass capsules of length 1,
    # radius 0.05 (upper arm) and 0.049 (lower arm), joints at the link ends.
    I1, I2 = _capsule_inertia(1.0, 1.0, 0.05), _capsule_inertia(1.0, 1.0, 0.049)
    s = acrobot_from_physical(1.0, 1.0, 1.0, 0.5, 0.5, I1, I2, g=9.81)
    v = s.values()
    assert round(v["c1"], 3) == 1.346 and round(v["c2"], 3) == 0.345
    assert (v["c3"], v["c4"], v["c5"]) == (0.5, 1.5, 0.5)
    # With equal radii 0.05 the lower arm would give c2 = 0.346, not the 0.345.
    assert round(0.25 + _capsule_inertia(1.0, 1.0, 0.05), 3) == 0.346


def test_acrobot_root_choice_is_symbolic():
    d = acrobot_design(acrobot(c1=2.0, c2=4.0))  # c1 < c2, not the paper's geometry
    c1, c2 = d.system.symbol("c1"), d.system.symbol("c2")
    m2 = d.parameters[0].symbol
    assert sp.simplify(d.constant("m1") - m2 * (1 - sp.sqrt(c1 / c2))) == 0
    report = d.verify()
    assert report.passed, report.format()
    other = acrobot_design(acrobot(c1=2.0, c2=4.0), root="other")
    assert sp.simplify(other.constant("m1") - m2 * (1 + sp.sqrt(c1 / c2))) == 0
    with pytest.raises(DesignError, match="root must be"):
        acrobot_design(root="plus")


def test_dm_control_acrobot_family_fails_for_the_right_reason():
    s = acrobot(c1=1.346, c2=0.345, c3=0.5, c4=1.5, c5=0.5, g=9.81)
    bad_md = acrobot_design(s).verify(symbolic=False)  # m1 = 1 - sqrt(c1/c2) < 0 since c1 > c2
    assert [c.name for c in bad_md.failures()] == ["Md positive definite"]
    saddle = acrobot_design(s, root="other", m3=10.0).verify(symbolic=False)
    assert [c.name for c in saddle.failures()] == ["Vd strict minimum at q_e"]


# ---------------------------------------------------------------- inertia-wheel pendulum
@pytest.fixture(scope="module")
def iwp():
    return inertia_wheel_design()


def test_inertia_wheel_design_verifies_exactly(iwp):
    report = iwp.verify()
    assert report.passed, report.format()
    for name in ("kinetic-energy matching", "potential-energy matching"):
        assert report.check(name).symbolic == "0 (exact)"


def test_inertia_wheel_constants_against_hand_derivation(iwp):
    s = iwp.system
    I1, I2, m3 = (s.symbol(n) for n in ("I1", "I2", "m3"))
    a1, a2 = iwp.parameters[0].symbol, iwp.parameters[1].symbol
    assert sp.simplify(iwp.constant("Vd_cos_coefficient") - m3 * (I1 - I2) / (a1 - a2)) == 0
    assert sp.simplify(iwp.constant("gamma") - I2 * (a1 - a2) / (I2 * a1 - I1 * a2)) == 0
    # Vd minimum condition: cos coefficient < 0 iff a2 > a1 (I1 > I2).
    assert iwp.constant_values()["Vd_cos_coefficient"] < 0
    with pytest.raises(DesignError, match="a2 > a1"):
        inertia_wheel_design(a1=2.0, a2=1.0, a3=5.0)
    with pytest.raises(DesignError, match="positive definite"):
        inertia_wheel_design(a1=1.0, a2=2.0, a3=3.0)


def test_inertia_wheel_stabilises_from_zoo_initial_condition(iwp):
    sol = simulate(iwp.system, IDAPBC(iwp), IWP_INFO["x0"], IWP_INFO["t1"], samples=401)
    assert sol.success, sol.message
    q1 = np.angle(np.exp(1j * sol.q[:, 0]))  # the pendulum angle modulo 2 pi
    assert abs(q1[-1]) < 1e-3 and np.abs(sol.p[-1]).max() < 1e-3
    # Storage non-increasing (no friction): Hd' = -kv |G^T Md^-1 p|^2.
    assert np.all(np.diff(sol.Hd) <= 1e-9 * max(1.0, abs(sol.Hd[0])))
    assert sol.Hd[-1] < 1e-3 * sol.Hd[0]


def test_inertia_wheel_accepts_prop1(iwp):
    ctrl = AdaptiveFriction(iwp)
    assert ctrl.certify(raise_on_failure=False).passed


# ---------------------------------------------------------------- Pendubot
def test_pendubot_admits_no_constant_md_design():
    """The Pendubot's M depends on its unactuated q2: with constant Md and J2 = 0 the kinetic-energy
    matching equation G_perp grad_q(p^T M^-1 p) = 0 cannot hold, whatever Md (docs/systems/pendubot.md)."""
    s = pendubot()
    a = sp.symbols("a1 a2 a3", real=True)
    from idapbc.model.systems.parameters import Parameter

    params = tuple(Parameter(x.name, v) for x, v in zip(a, (2.0, 0.5, 1.0)))
    Md = sp.Matrix([[params[0].symbol, params[1].symbol], [params[1].symbol, params[2].symbol]])
    d = IDAPBCDesign(s, Md, sp.S.Zero, sp.Matrix([[1]]), parameters=params)
    check = d.verify().check("kinetic-energy matching")
    assert not check.passed and check.symbolic_zero is False
    # The residual does not involve Md at all: it is d/dq2 of the open-loop kinetic energy.
    p = sp.Matrix(s.p)
    ke_q2 = sp.diff((p.T * s.Minv * p)[0, 0], s.q[1])
    assert not simplify_residual(ke_q2, s.q).zero


def test_plant_of_parameterised_system():
    s = pendubot(c1=0.04)
    plant = Plant.of(s, friction=0.1)
    assert plant.value("c1") == 0.04 and plant.value("friction") == 0.1


# ---------------------------------------------------------------- constant-Md synthesis
from idapbc.design.synthesis import diagnose, synthesise  # noqa: E402

DM_CONTROL = dict(c1=1.346, c2=0.345, c3=0.5, c4=1.5, c5=0.5, g=9.81)


def test_synthesis_for_an_acrobot_with_c1_below_c2_verifies():
    d = synthesise(acrobot(c1=2.0, c2=4.0))
    report = d.verify()
    assert report.passed, report.format()
    assert report.check("potential-energy matching").symbolic == "0 (exact)"


def test_synthesis_explains_the_dm_control_failure():
    with pytest.raises(DesignError) as info:
        synthesise(acrobot(**DM_CONTROL))
    msg = str(info.value)
    assert msg.count("Phi(z) is constant along w") == 2  # both roots: no minimum for any Phi
    assert "(sqrt c2 - sqrt c1)(c4 sqrt c2 - c5 sqrt c1) > 0" in msg


def test_acrobot_feasibility_condition_is_derived():
    s = acrobot()
    c1, c2, c3, c4, c5, g = (s.symbol(n) for n in ("c1", "c2", "c3", "c4", "c5", "g"))
    md12 = sp.Symbol("md12", real=True)
    by_root = {}
    for d in diagnose(s):
        key = "paper" if sp.simplify(d.m1 - md12 * (1 - sp.sqrt(c1 / c2))) == 0 else "other"
        by_root[key] = sp.simplify(d.kappa * sp.sqrt(c2) * md12 / g)
    assert set(by_root) == {"paper", "other"}
    expected = (sp.sqrt(c1 * c2) - c3) * (c4 * sp.sqrt(c2) - c5 * sp.sqrt(c1))
    assert sp.simplify(by_root["paper"] - expected) == 0
    # Other root: Md > 0 forces md12 > 0 and kappa sqrt(c2) md12 / g is minus a sum of positive terms.
    terms = sp.Add.make_args(sp.expand(-by_root["other"]))
    assert all(t.is_positive for t in terms)


def test_synthesis_c1_above_c2_can_be_feasible():
    # (sqrt c2 - sqrt c1)(c4 sqrt c2 - c5 sqrt c1) = (-1)(-1) > 0: feasible although c1 > c2.
    s = acrobot(c1=4.0, c2=1.0, c3=1.0, c4=1.0, c5=1.0)
    d = synthesise(s)
    assert d.verify(symbolic=False).passed
    sol = simulate(s, IDAPBC(d), [np.pi, 0.0, 0.0, 0.0], 30.0)
    assert sol.success
    q = np.angle(np.exp(1j * sol.q[-1]))
    assert np.abs(q).max() < 1e-2 and np.all(np.diff(sol.Hd) <= 1e-9 * max(1.0, sol.Hd[0]))


def test_synthesis_other_systems():
    from idapbc.design.disk_on_disk import uncertain_disk_on_disk

    assert synthesise(uncertain_disk_on_disk()).verify(symbolic=False).passed  # thin feasible wedge
    assert synthesise(inertia_wheel()).verify(symbolic=False).passed
    with pytest.raises(DesignError, match="needs Md\\(q\\)"):
        synthesise(pendubot())
    with pytest.raises(DesignError, match="cannot be an equilibrium"):
        synthesise(acrobot(), q_e=(0.5, 0.0))


# ---------------------------------------------------------------- cart-pole, Md(q1) and J2(q, p)
from idapbc.design.ball_and_beam import ball_and_beam_design  # noqa: E402
from idapbc.design.cart_pole import ZOO_INFO as CP_INFO  # noqa: E402
from idapbc.design.cart_pole import cart_pole_design  # noqa: E402
from idapbc.model.systems.cart_pole import cart_pole  # noqa: E402


@pytest.fixture(scope="module")
def cp():
    return cart_pole_design()


def test_cart_pole_inertia_is_the_lagrangian():
    me = pytest.importorskip("sympy.physics.mechanics")
    th, x = me.dynamicsymbols("q1 q2")
    mc, m, ell, g = sp.symbols("mc m l g", positive=True)
    N = me.ReferenceFrame("N")
    cart = me.Point("cart")
    cart.set_vel(N, x.diff() * N.x)
    arm = ell * (sp.sin(th) * N.x + sp.cos(th) * N.y)  # th = 0 upright, th > 0 leans towards +x
    bob = cart.locatenew("bob", arm)
    bob.set_vel(N, x.diff() * N.x + arm.dt(N))
    P1, P2 = me.Particle("c", cart, mc), me.Particle("b", bob, m)
    P2.potential_energy = m * g * bob.pos_from(cart).dot(N.y)
    lm = me.LagrangesMethod(me.Lagrangian(N, P1, P2), [th, x])
    lm.form_lagranges_equations()
    s = cart_pole()
    plain = {th: s.q[0], x: s.q[1]}
    assert all(sp.simplify(a - b) == 0 for a, b in zip(lm.mass_matrix.subs(plain), s.M))
    assert sp.simplify(P2.potential_energy.subs(plain) - s.V) == 0


def test_cart_pole_design_verifies_with_q_dependent_md_and_j2(cp):
    assert cp.Md.free_symbols & {cp.system.q[0]} and any(e != 0 for e in cp.J2)
    assert cp.J2.free_symbols & set(cp.system.p)  # J2 depends on p: the full KE matching is checked
    report = cp.verify()
    assert report.passed, report.format()
    for name in ("kinetic-energy matching", "potential-energy matching"):
        assert report.check(name).symbolic == "0 (exact)"
    # Without J2 the kinetic-energy matching fails: J2 is needed, not decoration.
    no_j2 = IDAPBCDesign(cp.system, cp.Md, cp.Vd, cp.Kv, None, parameters=cp.parameters)
    assert no_j2.verify(samples=20).check("kinetic-energy matching").symbolic_zero is False


def test_adaptive_controllers_refuse_q_dependent_md(cp):
    with pytest.raises(DesignError, match="constant Md"):
        AdaptiveFriction(cp)


@pytest.mark.parametrize("make", [cart_pole_design, "ball-and-beam"])
def test_md_of_q_closed_loops_certify(make):
    # The closed loop with u = u_es + u_di is (3) with Md(q) and J2(q, p), at sampled states.
    design = ball_and_beam_design() if make == "ball-and-beam" else make()
    assert IDAPBC(design).certify(raise_on_failure=False).passed


@pytest.mark.slow
def test_cart_pole_stabilises_from_zoo_initial_condition(cp):
    sol = simulate(cp.system, IDAPBC(cp), CP_INFO["x0"], CP_INFO["t1"], samples=301)
    assert sol.success, sol.message
    assert np.abs(sol.q[-1]).max() < 1e-6 and np.abs(sol.p[-1]).max() < 1e-6
    assert np.all(np.diff(sol.Hd) <= 1e-9 * max(1.0, sol.Hd[0]))
    assert np.abs(sol.q[:, 0]).max() < np.pi / 2  # stays where the design is defined


# ---------------------------------------------------------------- ball-and-beam, Md(q1) and J2(q, p)
from idapbc.design.ball_and_beam import ZOO_INFO as BB_INFO  # noqa: E402


@pytest.fixture(scope="module")
def bb():
    return ball_and_beam_design()


def test_ball_and_beam_design_verifies_with_q_dependent_md_and_j2(bb):
    assert bb.Md.free_symbols & {bb.system.q[0]} and bb.J2.free_symbols & set(bb.system.p)
    report = bb.verify()
    assert report.passed, report.format()
    for name in ("kinetic-energy matching", "potential-energy matching"):
        assert report.check(name).symbolic == "0 (exact)"
    no_j2 = IDAPBCDesign(bb.system, bb.Md, bb.Vd, bb.Kv, None, parameters=bb.parameters)
    assert no_j2.verify(samples=20).check("kinetic-energy matching").symbolic_zero is False
    with pytest.raises(DesignError, match="constant Md"):
        AdaptiveFriction(bb)


@pytest.mark.slow
def test_ball_and_beam_stabilises_from_zoo_initial_condition(bb):
    sol = simulate(bb.system, IDAPBC(bb), BB_INFO["x0"], BB_INFO["t1"], samples=301)
    assert sol.success, sol.message
    assert np.abs(sol.q[-1]).max() < 1e-6 and np.abs(sol.p[-1]).max() < 1e-6
    assert np.all(np.diff(sol.Hd) <= 1e-9 * max(1.0, sol.Hd[0]))


def test_zoo_info_of_every_design_module():
    for info, system in ((IWP_INFO, inertia_wheel()), (CP_INFO, cart_pole()), (BB_INFO, bb_system())):
        assert set(info) >= {"name", "title", "x0", "t1", "controllers", "source"}
        assert len(info["x0"]) == 2 * system.n and info["t1"] > 0 and "ida-pbc" in info["controllers"]
        assert info["name"] == system.name


def bb_system():
    from idapbc.model.systems.ball_and_beam import ball_and_beam

    return ball_and_beam()


# ---------------------------------------------------------------- zoo registrations (issue 11)
import json  # noqa: E402

from idapbc.runs import zoo  # noqa: E402


@pytest.mark.parametrize("info", [IWP_INFO, CP_INFO, BB_INFO], ids=lambda i: i["name"])
def test_registration_repeats_zoo_info(info):
    entry = zoo.get(info["name"])
    assert entry.x0 == tuple(info["x0"]) and entry.t1 == info["t1"] and entry.title == info["title"]
    assert entry.controllers == tuple(info["controllers"]) and entry.doc == info["source"]
    assert dict(entry.controller_defaults) == info.get("controller_defaults", {})
    assert entry.design().system.name == info["name"]


def test_verify_inertia_wheel_cli_exact(capsys):
    rc, out, _ = _cli(capsys, ["verify", "inertia-wheel", "--json", "--samples", "40"])
    report = json.loads(out)
    assert rc == 0 and report["passed"]
    for name in ("kinetic-energy matching", "potential-energy matching"):
        assert report["residuals"][name]["symbolic"] == "0 (exact)"


def test_pendubot_is_registered_with_its_md_of_q_design():
    # It has the Md(q2) design now (tests/test_pendubot.py); constant Md stays infeasible (above).
    entry = zoo.get("pendubot")
    assert entry.model().G == sp.Matrix([1, 0]) and entry.controllers == ("ida-pbc",)
    assert entry.design_factory == "idapbc.design.pendubot:pendubot_design"


def test_adaptive_friction_refused_for_md_of_q_through_the_cli(capsys):
    rc, _, err = _cli(capsys, ["simulate", "ball-and-beam", "--controller", "adaptive-friction", "--t1", "1"])
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "constant Md" in err


def _verdict(name, controller):
    from idapbc.analysis.outcome import outcome_for
    from idapbc.runs.scenario import Scenario

    r = Scenario(name, controller=controller).realise()
    sol = r.simulate()
    assert sol.success, sol.message
    return outcome_for(sol, r.controller, plant=r.plant).verdict, sol


@pytest.mark.parametrize("controller", ["ida-pbc", "adaptive-friction"])
def test_inertia_wheel_converges_from_registered_x0(controller):
    verdict, sol = _verdict("inertia-wheel", controller)
    assert verdict == "converged"


def test_inertia_wheel_from_2p5_rad_ends_at_another_minimum_of_vd(iwp):
    # Vd = c cos q1 + kp (q1 + gamma q2)^2 / 2 has minima at (2 pi k, -2 pi k / gamma): from 2.5 rad the
    # pendulum comes upright one turn away and the wheel ends 2 pi / gamma on (docs/systems/inertia-wheel.md).
    sol = simulate(iwp.system, IDAPBC(iwp), (2.5, 0.0, 0.0, 0.0), 20.0, samples=201)
    gamma = iwp.constant_values()["gamma"]
    k = round(sol.q[-1, 0] / (2 * np.pi))
    assert k != 0 and abs(sol.q[-1, 0] - 2 * np.pi * k) < 1e-6
    assert abs(sol.q[-1, 1] + 2 * np.pi * k / gamma) < 1e-3 * abs(2 * np.pi / gamma)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["cart-pole", "ball-and-beam"])
def test_md_of_q_systems_converge_from_registered_x0(name, capsys):
    rc, out, _ = _cli(capsys, ["simulate", name, "--controller", "ida-pbc", "--json"])
    assert rc == 0 and json.loads(out)["solver_status"] == "success"
    verdict, _ = _verdict(name, "ida-pbc")
    assert verdict == "converged"


@pytest.mark.slow
def test_cart_pole_design_for_other_parameters():
    # The Md(q1) route is derived symbolically in mc, m, l, g: other values need no new derivation.
    from idapbc.analysis.outcome import outcome_for

    s = cart_pole(mc=2.0, m=0.3, l=0.8)
    d = cart_pole_design(s)
    report = d.verify(samples=40)
    assert report.passed and report.check("kinetic-energy matching").symbolic == "0 (exact)"
    ctrl = IDAPBC(d)
    sol = simulate(s, ctrl, (0.5, 0.0, 0.0, 0.0), 30.0)
    assert sol.success and outcome_for(sol, ctrl).verdict == "converged"
