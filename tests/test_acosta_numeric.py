"""The numeric path of ``--method acosta2005`` (idapbc.design.acosta_numeric): the KE ODE integrated
numerically, Md and Vd carrying Chebyshev fits, the matching checked on a grid ("numeric, not a proof")."""

import re
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

import idapbc
from cli_helpers import main_json as _main_json
from idapbc.design.acosta import acosta_design
from idapbc.design.acosta_numeric import LABEL, TOLERANCE, NumericDesign, fit_integral
from idapbc.errors import DesignError, ModelFileError
from idapbc.model.systems.cart_pole import cart_pole

idapbc.configure()

ELLIPTIC = Path(__file__).parent / "data" / "cart-pole-elliptic.toml"
HEAVY = Path(__file__).parent / "data" / "cart-pole-heavy.toml"
GAINS = dict(kappa=0.1, m0=1.0, k_z=3.0, kv=10.0)


def test_fit_integral_differentiates_back_to_its_integrand():
    q = sp.Symbol("q", real=True)
    fit = fit_integral("F", lambda x: 1 / np.cos(x) ** 3, -1.2, 1.2, q, 0.0)
    x = np.linspace(-1.2, 1.2, 301)
    F = sp.lambdify(q, fit.expr, "numpy")
    dF = sp.lambdify(q, sp.diff(fit.expr, q), "numpy")
    exact = 0.5 * (np.sin(x) / np.cos(x) ** 2 + np.log((1 + np.sin(x)) / np.cos(x)))  # int sec^3
    assert fit.max_rel_error < 1e-10
    assert np.abs(dF(x) - 1 / np.cos(x) ** 3).max() <= 2 * fit.max_rel_error * np.abs(1 / np.cos(x) ** 3).max()
    assert np.abs(F(x) - exact).max() < 1e-9 and abs(F(0.0)) < 1e-13


@pytest.fixture(scope="module")
def both():
    """The zoo cart-pole by the symbolic and by the numeric path, the same gains."""
    sym, _ = acosta_design(cart_pole(), gains=GAINS, ode="symbolic")
    num, report = acosta_design(cart_pole(), gains=GAINS, ode="numeric")
    return sym, num, report


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_numeric_path_agrees_with_the_symbolic_one_on_the_zoo_cart_pole(both):
    """Md, J2 and grad Vd of the two paths agree on a grid over the box to well within the numeric
    design's declared tolerance (Vd up to a constant: grad compared)."""
    sym, num, report = both
    assert isinstance(num, NumericDesign) and not isinstance(sym, NumericDesign)
    assert report.numeric["why"].startswith("requested") and np.allclose(num.box, sym.box, rtol=2e-3)  # both: grid scans to the singularity
    s = sym.system
    q, p = s.q, s.p
    (lo, hi) = num.box[0]
    Q1, Q2 = np.meshgrid(np.linspace(lo, hi, 15)[1:-1], np.linspace(-2, 2, 5), indexing="ij")
    P1, P2 = np.random.default_rng(0).uniform(-2, 2, (2,) + Q1.shape)
    for name, a, b in (("Md", sym.Md, num.Md), ("J2", sym.J2[0, 1], num.J2[0, 1]),
                       ("grad Vd", sym.grad_Vd, num.grad_Vd)):
        fa = sp.lambdify((*q, *p), sp.Matrix([a]).subs(sym.subs()) if not isinstance(a, sp.MatrixBase)
                         else a.subs(sym.subs()), "numpy")
        fb = sp.lambdify((*q, *p), sp.Matrix([b]).subs(num.subs()) if not isinstance(b, sp.MatrixBase)
                         else b.subs(num.subs()), "numpy")
        A = np.array([np.asarray(fa(*v), dtype=float) for v in zip(Q1.ravel(), Q2.ravel(), P1.ravel(), P2.ravel())])
        B = np.array([np.asarray(fb(*v), dtype=float) for v in zip(Q1.ravel(), Q2.ravel(), P1.ravel(), P2.ravel())])
        gap = np.abs(A - B).max() / max(np.abs(A).max(), 1.0)
        assert gap < TOLERANCE / 10, (name, gap)
    # a 0.1 % perturbation of Md would be seen: the comparison can fail
    a = float(sp.lambdify(q[0], sym.Md[0, 0].subs(sym.subs()))(0.9))
    b = float(sp.lambdify(q[0], num.Md[0, 0].subs(num.subs()))(0.9))
    assert abs(b - a) / abs(a) < TOLERANCE / 10 < abs(1.001 * b - a) / abs(a)


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_numeric_design_verifies_numerically_and_says_so(both):
    _, num, report = both
    r = num.verify(samples=20)
    assert r.passed, r.format()
    assert LABEL in r.subject
    for name in ("kinetic-energy matching", "potential-energy matching"):
        c = r.check(name)
        assert c.symbolic_zero is None and LABEL in c.symbolic and LABEL in c.detail
        assert c.numeric_worst <= TOLERANCE * max(c.numeric_scale, 1.0)
    assert report.numeric["ke_ode_max_rel_residual"] < 1e-8
    assert all(f["max_rel_fit_error"] < 1e-9 for f in report.numeric["fits"])
    assert report.as_dict()["ke_ode_method"] == "numeric"
    # at other parameter values the fitted design does not match (documented: nominal values only)
    assert not num.verify(samples=10, overrides={"l": 0.6}).passed


def test_numeric_table_schema_refusals(tmp_path):
    from idapbc.design.modelfile import loads_model

    base = HEAVY.read_text() + (
        '\n[design]\nMd = [["1", "0"], ["0", "1"]]\nVd = "q2^2"\nKv = [["1"]]\n'
        'box = [[-1.0, 1.0], [-2.0, 2.0]]\n\n[design.numeric]\ntolerance = TOL\n')
    d = loads_model(base.replace("TOL", "1e-6"), source="ok.toml").design
    assert isinstance(d, NumericDesign) and d.tolerance == 1e-6
    with pytest.raises(ModelFileError, match=re.escape("tolerance must be in (0, 1)")):
        loads_model(base.replace("TOL", "2.0"), source="bad.toml")
    with pytest.raises(ModelFileError, match="needs design.box"):
        loads_model(base.replace("TOL", "1e-6").replace("box = [[-1.0, 1.0], [-2.0, 2.0]]\n", ""), source="b.toml")
    with pytest.raises(DesignError, match="ode must be one of"):
        acosta_design(cart_pole(), ode="maybe")


@pytest.mark.slow
def test_dsolve_really_fails_on_the_elliptic_model_and_auto_falls_back():
    """sp.dsolve leaves an integral in the KE ODE's solution (or runs past its budget): auto takes
    the numeric path and says why."""
    from idapbc.design.acosta import derive
    from idapbc.design.modelfile import load_model

    s = load_model(str(ELLIPTIC)).system
    d = derive(s, (0.0, 0.0), -3, "auto")
    assert d.numeric and "dsolve" in d.numeric["why"] and ("integral" in d.numeric["why"] or "past" in d.numeric["why"])
    assert d.numeric["fits"][0]["max_rel_fit_error"] < 1e-9


@pytest.mark.slow
def test_elliptic_model_designs_verifies_numerically_and_stabilises(tmp_path):
    from idapbc.analysis.outcome import outcome_for
    from idapbc.runs.scenario import Scenario

    out = tmp_path / "elliptic.toml"
    rc, summary = _main_json(["design", str(ELLIPTIC), "--method", "acosta2005", "--ode", "numeric", "--out",
                              str(out), "--json"])
    assert rc == 0 and summary["numeric_check_passed"], summary
    assert summary["acosta2005"]["ke_ode_method"] == "numeric"
    assert "[design.numeric]" in out.read_text()
    rc, report = _main_json(["verify", str(out), "--json", "--samples", "20", "--no-vd-analysis"])
    assert rc == 0 and report["passed"]
    assert LABEL in report["residuals"]["kinetic-energy matching"]["symbolic"]
    r = Scenario.from_model_file(str(out), x0=(0.5, 0.0, 0.0, 0.0), t1=30.0).realise()
    sol = r.simulate()
    assert sol.success and outcome_for(sol, r.controller, plant=r.plant).verdict == "converged"
    assert np.all(np.diff(sol.Hd) <= 1e-9 * max(1.0, sol.Hd[0]))  # no friction: Hd non-increasing
    lo, hi = r.controller.design.coordinate_box()
    assert np.all((sol.q[:, 0] > lo[0]) & (sol.q[:, 0] < hi[0]))
