"""Pendubot IDA-PBC with Md(q2) and J2(q, p) (idapbc.design.pendubot, docs/systems/pendubot.md)."""

import json

import numpy as np
import pytest
import sympy as sp

import idapbc
from idapbc import DesignError, simulate
from idapbc.control.controllers.classical import IDAPBC
from idapbc.core import defaults as D
from idapbc.core.symbolic import hessian
from idapbc.core.zerotest import simplify_residual
from idapbc.design import pendubot as P
from idapbc.model.systems.pendubot import pendubot

if hasattr(idapbc, "configure"):
    idapbc.configure()


@pytest.fixture(scope="module")
def design():
    return P.pendubot_design()


@pytest.fixture
def patient(monkeypatch):
    """A symbolic budget that does not depend on how loaded the machine is: the claim tested is that
    the residual is exactly zero, not how fast (the 10 s default is wall-clock time)."""
    monkeypatch.setattr(D, "SYMBOLIC_TIMEOUT_S", 120.0)


def _zero(expr, s):
    return simplify_residual(expr, s.q, timeout_s=120.0).zero


# ---------------------------------------------------------------- derivation steps
def test_ke_ode_is_the_pt2_squared_coefficient():
    s = pendubot()
    q22, closed = P.ke_ode(s)
    assert sp.simplify((q22 - closed).doit()) == 0


def test_sigma_ode_solution_and_dsolve_root():
    s = pendubot()
    q2 = s.q[1]
    ode = P.sigma_ode(s)
    yf = sp.Function("y")(q2)
    y = P.solve_y(s)
    assert _zero((ode.lhs - ode.rhs).subs(yf, y).doit(), s)
    # y(0) = -4 - 2 sqrt2: the root with n2(0) < 0 that Md > 0 and a minimum of Vd need.
    assert abs(float(y.subs(q2, 0)) - (-4 - 2 * np.sqrt(2))) < 1e-12
    # The constant C1 = 0 of the same family is y = -2 (constant N): it also solves the ODE.
    assert _zero((ode.lhs - ode.rhs).subs(yf, sp.Integer(-2)).doit(), s)


def test_characteristic_and_particular_solution():
    s = pendubot()
    q1, q2 = s.q
    gam = sp.Symbol("gamma", positive=True)
    y = P.solve_y(s)
    n1, n2 = -gam - gam * y, gam * y
    z = P.characteristic(s)
    assert _zero(n1 * sp.diff(z, q1) + n2 * sp.diff(z, q2), s)
    vp = P.particular_vd(s, gam)
    assert _zero(n1 * sp.diff(vp, q1) + n2 * sp.diff(vp, q2) - sp.diff(s.V, q2), s)


# ---------------------------------------------------------------- the design
@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_design_verifies_symbolically(design, patient):
    report = design.verify(samples=40)
    assert report.passed, report.format()
    for name in ("kinetic-energy matching", "potential-energy matching", "J2 skew-symmetric", "Md symmetric"):
        assert report.check(name).symbolic == "0 (exact)", report.check(name).format()


def test_j2_is_needed(design):
    s = design.system
    no_j2 = P.PendubotDesign(s, design.Md, design.Vd, design.Kv, None, (0.0, 0.0), design.parameters)
    check = no_j2.verify(samples=40, symbolic=False).check("kinetic-energy matching")
    assert not check.passed and check.numeric_worst > 1e-3


def test_md_structure_and_definiteness_on_the_box(design):
    s = design.system
    sub = design.subs()
    q2 = s.q[1]
    m0 = design.values()["m0"]
    Mdn = sp.lambdify([q2], design.Md.subs(sub), "numpy")
    lo, hi = design.coordinate_box()
    assert hi[1] == P.Q2_LIMIT and lo[1] == -P.Q2_LIMIT
    qs = np.linspace(lo[1], hi[1], 241)
    dets, eigs = [], []
    for x in qs:
        A = np.array(Mdn(x), dtype=float)
        dets.append(np.linalg.det(A))
        eigs.append(np.linalg.eigvalsh(A).min())
    assert min(eigs) > 0
    # det Md = m0 md22 (md11 = md21^2 / md22 + m0)
    md22 = np.array([float(design.Md[1, 1].subs(sub).subs(q2, x)) for x in qs])
    np.testing.assert_allclose(dets, m0 * md22, rtol=1e-9)
    # Md depends on q2 only, and Md M^-1 has the second row [n1, n2] with n1 + n2 = -gamma.
    assert not design.Md.has(s.q[0])
    N = (design.Md * s.Minv)[1, :]
    assert _zero(N[0] + N[1] + design.parameter_symbols[0], s)


def test_vd_strict_minimum_at_upright(design):
    s = design.system
    at0 = dict(zip(s.q, (0, 0)))
    sub = design.subs()
    grad = [float(sp.diff(design.Vd, q).subs(at0).subs(sub)) for q in s.q]
    H = np.array(hessian(design.Vd, s.q).subs(at0).subs(sub), dtype=float)
    assert np.allclose(grad, 0) and np.linalg.eigvalsh(H).min() > 0
    # Vd > Vd(0) on a grid of the box (its only zero there is q = 0: docs/systems/pendubot.md).
    f = sp.lambdify(s.q, design.Vd_shifted.subs(sub), "numpy")
    g1, g2 = np.meshgrid(np.linspace(-np.pi, np.pi, 121), np.linspace(-P.Q2_LIMIT, P.Q2_LIMIT, 81))
    v = f(g1, g2)
    mask = (np.abs(g1) + np.abs(g2)) > 1e-9
    assert v[mask].min() > 0


def test_infeasible_geometry_is_a_one_line_error():
    with pytest.raises(DesignError, match="c3 \\(sqrt2 cos\\(q2/2\\) \\+ 1\\)\\^2 > c2"):
        P.pendubot_design(pendubot(c2=0.1, c3=0.01))


def test_adaptive_friction_refuses_md_of_q(design):
    from idapbc.control.controllers.adaptive_friction import AdaptiveFriction

    with pytest.raises(DesignError, match="constant Md"):
        AdaptiveFriction(design)


def test_registration_repeats_zoo_info():
    from idapbc.runs import zoo

    entry = zoo.get("pendubot")
    info = P.ZOO_INFO
    assert entry.x0 == tuple(info["x0"]) and entry.t1 == info["t1"] and entry.title == info["title"]
    assert entry.controllers == tuple(info["controllers"]) and entry.doc == info["source"]
    assert entry.design_factory == "idapbc.design.pendubot:pendubot_design"


# ---------------------------------------------------------------- closed loop
def _scipy_closed_loop(design, x0, t_eval):
    """The plant (eq. 1) with the IDA-PBC law u(q, p) of the design, integrated by SciPy."""
    from scipy.integrate import solve_ivp

    s = design.system
    u = sp.Symbol("u1", real=True)
    field = sp.lambdify([*s.x, u], list(s.vector_field([u]).subs(s.nominal_subs())), "math", cse=True)
    law = sp.lambdify([*s.x], design.u[0].subs(design.subs()), "math", cse=True)
    return solve_ivp(lambda t, x: field(*x, law(*x)), (0.0, t_eval[-1]), x0, t_eval=t_eval,
                     method="DOP853", rtol=1e-10, atol=1e-12)


@pytest.mark.slow
def test_closed_loop_converges_and_agrees_with_scipy(design):
    info = P.ZOO_INFO
    ctrl = IDAPBC(design)
    sol = simulate(design.system, ctrl, info["x0"], info["t1"], samples=201)
    assert sol.success, sol.message
    assert np.abs(sol.x[-1]).max() < 1e-6
    assert np.all(np.diff(sol.Hd) <= 1e-9 * max(1.0, sol.Hd[0]))
    assert np.abs(sol.q[:, 1]).max() < P.Q2_LIMIT  # stays where the design is defined
    ref = _scipy_closed_loop(design, np.array(info["x0"], float), sol.t[:61])  # first 6 s
    assert ref.success
    np.testing.assert_allclose(sol.x[:61], ref.y.T, atol=1e-6)


@pytest.mark.slow
def test_cli_done_when(capsys, patient):
    from idapbc.cli import main

    rc = main(["verify", "pendubot", "--json"])
    report = json.loads(capsys.readouterr().out)
    assert rc == 0 and report["passed"]
    for name in ("kinetic-energy matching", "potential-energy matching"):
        assert report["residuals"][name]["symbolic"] == "0 (exact)"
    rc = main(["simulate", "pendubot", "--controller", "ida-pbc", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["outcome"]["verdict"] == "converged"
