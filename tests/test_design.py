"""IDA-PBC designs: matching equations, derived constants, and the paper's printed values."""

import numpy as np
import pytest
import sympy as sp

from idapbc import DesignError, IDAPBCDesign, MatchingError
from idapbc.core.zerotest import simplify_residual
from idapbc.design.acrobot import PRINTED as ACRO_PRINTED
from idapbc.design.acrobot import acrobot_design, printed_control_law, printed_grad_Vd
from idapbc.design.disk_on_disk import printed_control_law as disk_printed_law
from idapbc.design.matching import solve_direction_conditions, solve_potential_matching
from idapbc.model.systems.acrobot import acrobot


@pytest.mark.parametrize("which", ["acrobot", "disk"])
def test_zoo_designs_verify_with_exact_residuals(which, acrobot_design, disk_design):
    design = acrobot_design if which == "acrobot" else disk_design
    report = design.verify()
    assert report.passed, report.format()
    for name in ("kinetic-energy matching", "potential-energy matching"):
        check = report.check(name)
        assert check.symbolic == "0 (exact)"
        assert check.numeric_worst <= 1e-9 * max(1.0, check.numeric_scale)


def test_acrobot_constants_follow_from_matching(acrobot_design):
    d = acrobot_design
    c1, c2 = (d.system.symbol(n) for n in ("c1", "c2"))
    m2 = d.parameters[0].symbol
    assert sp.simplify(d.constant("m1") - m2 * (1 - sp.sqrt(c1 / c2))) == 0
    vals = d.constant_values()
    # The printed values are these quantities rounded to four digits.
    assert round(vals["m1"], 4) == ACRO_PRINTED["m1"]
    assert round(vals["mu"], 4) == ACRO_PRINTED["mu"]
    # mu is the slope of the characteristic: mu = m2 / (m1 - 2 m2) = 1 / lambda.
    assert vals["mu"] == pytest.approx(1.0 / (vals["m1"] - 2.0), rel=1e-12)
    # m3 = 5.9073 is free in the matching equations; it makes det Md = 1 to printed precision.
    assert vals["det_Md"] == pytest.approx(1.0, abs=1e-5)
    for name in ("b1", "b2", "b3", "b4"):
        assert np.isfinite(vals[name])


def test_acrobot_printed_gradient_and_law_are_reproduced(acrobot_design):
    d = acrobot_design
    for a, b in zip(printed_grad_Vd(d), d.grad_Vd):
        assert simplify_residual(a - b, d.system.q).exact
    assert simplify_residual(printed_control_law(d) - d.u[0], d.system.q).exact


def test_acrobot_printed_rounded_constants_break_matching():
    report = acrobot_design(constants="printed").verify(symbolic=False)
    check = report.check("potential-energy matching")
    assert not check.passed
    # Rounding m1 and mu to four digits leaves a relative residual ~1e-4, far above 1e-9.
    assert 1e-5 < check.numeric_worst / check.numeric_scale < 1e-2


def test_printed_acrobot_inertia_admits_no_printed_design():
    s = acrobot(inertia="printed")
    m1, m2, m3 = sp.symbols("m1 m2 m3", real=True)
    sols = solve_direction_conditions(s, sp.Matrix([[m1, m2], [m2, m3]]), [m1])
    sub = s.nominal_subs() | {m2: 1.0}
    roots = sorted(float(sol[m1].subs(sub)) for sol in sols)
    assert all(abs(r - ACRO_PRINTED["m1"]) > 0.5 for r in roots)
    for sol in sols:
        lam = [v for k, v in sol.items() if k.name.startswith("lambda")][0]
        assert abs(1.0 / float(lam.subs(sub)) - ACRO_PRINTED["mu"]) > 0.1
    with pytest.raises(DesignError, match="not constant"):
        solve_potential_matching(s, sp.Matrix([[0.3386, 1.0], [1.0, 5.9073]]))


def test_disk_constants_against_printed_formulas(disk_design):
    d = disk_design
    q = d.system.q
    for i in (1, 2, 3):
        assert simplify_residual(d.constant(f"alpha{i}") - d.constant(f"alpha{i}_printed"), q).zero
    # The printed alpha4 is the reciprocal of the consistent one, with the opposite sign.
    assert simplify_residual(d.constant("alpha4") * d.constant("alpha4_printed") + 1, q).zero
    assert simplify_residual(disk_printed_law(d) - d.u[0], q).exact


def test_disk_printed_vd_breaks_matching(disk_design):
    d = disk_design
    s = d.system
    q1, q2 = s.q
    theta = s.symbol("theta")
    kp = d.parameters[3].symbol
    a3 = d.constant("alpha3")
    Vd_printed = -d.constant("alpha4_printed") * theta * sp.cos(q2) + kp / 2 * (q1 - a3 * q2) ** 2
    printed = IDAPBCDesign(s, d.Md, Vd_printed, d.Kv, parameters=d.parameters, name="printed (63)")
    report = printed.verify(symbolic=True)
    assert not report.check("potential-energy matching").passed
    assert report.check("potential-energy matching").symbolic_zero is False


def test_design_rejects_bad_inputs(acrobot_design):
    d = acrobot_design
    s = d.system
    bad_md = IDAPBCDesign(s, sp.Matrix([[1, 2], [2, 1]]), d.Vd, d.Kv, parameters=d.parameters)
    assert not bad_md.verify(symbolic=False).check("Md positive definite").passed
    bad_kv = IDAPBCDesign(s, d.Md, d.Vd, sp.Matrix([[-1.0]]), parameters=d.parameters)
    assert not bad_kv.verify(symbolic=False).check("Kv positive definite").passed
    with pytest.raises(DesignError, match="undeclared"):
        IDAPBCDesign(s, d.Md, d.Vd + sp.Symbol("zz"), d.Kv, parameters=d.parameters)
    shifted = IDAPBCDesign(s, d.Md, d.Vd, d.Kv, q_e=(0.3, 0.0), parameters=d.parameters)
    assert not shifted.verify(symbolic=False).check("grad Vd(q_e) = 0").passed
    wrong = IDAPBCDesign(s, d.Md, d.Vd + s.q[1] ** 2, d.Kv, parameters=d.parameters)
    with pytest.raises(MatchingError) as info:
        wrong.assert_valid()
    assert info.value.worst_state is not None and info.value.residual


def test_matching_solver_scope(disk_design):
    q1, q2, q3 = sp.symbols("q1 q2 q3", real=True)
    from idapbc import MechanicalSystem

    s3 = MechanicalSystem("three", (q1, q2, q3), sp.eye(3), sp.cos(q1) + sp.cos(q2), sp.Matrix([0, 0, 1]))
    with pytest.raises(DesignError, match="underactuation degree one"):
        solve_potential_matching(s3, sp.eye(3))
    sol = solve_potential_matching(disk_design.system, disk_design.Md)
    assert sol.method == "trigonometric ansatz"
    assert sp.diff(sol.homogeneous[0], disk_design.system.q[0]) == 1
