"""``--method acosta2005``: the generic Md(q_r), J2(q, p) synthesis (idapbc.design.acosta)."""

import re
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

import idapbc
from cli_helpers import main_json as _main_json
from idapbc.cli import main
from idapbc.core.symbolic import gradient
from idapbc.core.zerotest import simplify_residual
from idapbc.design.acosta import BoxedDesign, acosta_design, derive
from idapbc.errors import DesignError, ModelFileError
from idapbc.model.systems.cart_pole import cart_pole

idapbc.configure()

HEAVY = Path(__file__).parent / "data" / "cart-pole-heavy.toml"


@pytest.fixture(scope="module")
def zoo_derivation():
    return derive(cart_pole(), (0.0, 0.0), -3)


def test_generic_method_reproduces_the_hand_cart_pole_design(zoo_derivation):
    """On the zoo's cart-pole, lambda = -3 gives design/cart_pole.py's Md and J2 exactly, and its Vd
    and z up to additive constants (gradients of the differences are exactly zero)."""
    from idapbc.design.cart_pole import cart_pole_design

    d, s = zoo_derivation, cart_pole()
    hand = cart_pole_design(s)
    q = s.q
    hs = {p.name: p.symbol for p in hand.parameters}
    to_hand = {d.params[0].symbol: hs["kappa"], d.params[1].symbol: hs["m0"]}
    for e_mine, e_hand in zip(d.Md, hand.Md):
        assert simplify_residual(e_mine.xreplace(to_hand) - e_hand, q).zero
    assert simplify_residual(d.J2[0, 1].xreplace(to_hand) - hand.J2[0, 1], q).zero
    assert simplify_residual(d.n_a.xreplace(to_hand) - hs["kappa"] * sp.cos(q[0]) ** 2, q).zero  # n2 = kappa cos^2
    vd_hand = hand.Vd.subs(hs["kp"], 0)  # its particular part
    assert all(simplify_residual(e, q).zero for e in gradient(d.Vd_p.xreplace(to_hand) - vd_hand, q))
    ell = s.symbol("l")
    z_hand = q[1] + 3 * ell * sp.log((1 + sp.sin(q[0])) / sp.cos(q[0]))
    assert all(simplify_residual(e, q).zero for e in gradient(d.z - z_hand, q))
    # The KE ODE really is the pt_r^2 coefficient: n_r solves it and a perturbed n_r does not.
    f = d.ode.atoms(sp.Function)
    (fq,) = [a for a in f if a.func.__name__ == "n_r"]
    assert simplify_residual(d.ode.subs(fq, d.n_r).doit(), q).zero
    assert not simplify_residual(d.ode.subs(fq, d.n_r * sp.cos(q[0])).doit(), q).zero


def test_zoo_cart_pole_with_the_hand_gains_has_the_hand_linearisation(zoo_derivation):
    """acosta_design with kappa, m0, k_z, kv = the hand design's 0.1, 1, 3, 10 linearises to the
    hand design's closed loop (the eigenvalues docs/systems/cart-pole.md quotes)."""
    from idapbc.design.cart_pole import cart_pole_design
    from idapbc.design.synthesis import linearised_matrix

    design, report = acosta_design(cart_pole(), gains=dict(kappa=0.1, m0=1.0, k_z=3.0, kv=10.0))
    assert isinstance(design, BoxedDesign) and report.ratio == "-3"
    mine = np.sort_complex(np.linalg.eigvals(linearised_matrix(design)))
    hand = np.sort_complex(np.linalg.eigvals(linearised_matrix(cart_pole_design())))
    assert np.allclose(mine, hand, rtol=1e-9)
    assert np.allclose(np.sort_complex(np.array([complex(*e) for e in report.eigenvalues])), mine)
    assert all(r == "user (--gain)" for k, r in report.rules.items() if k != "k_lin")
    # The box is MARGIN times the distance to the singularity cos q1 = 0.
    assert np.isclose(design.box[0][1], 0.75 * np.pi / 2, rtol=1e-3) and design.box[1] == (-2.0, 2.0)


def test_synthesise_dispatches_to_acosta(zoo_derivation):
    from idapbc.design.synthesis import synthesise

    d = synthesise(cart_pole(), method="acosta2005", gains={"kappa": 0.1})
    assert isinstance(d, BoxedDesign) and d.values()["kappa"] == 0.1 and not d.Md_constant
    assert isinstance(synthesise(cart_pole(), method="auto"), BoxedDesign)  # constant Md infeasible


def test_class_assumptions_are_named():
    from idapbc.model.systems.acrobot import acrobot
    from idapbc.model.systems.mechanical import MechanicalSystem

    with pytest.raises(DesignError, match="depends on the actuated q2"):
        acosta_design(acrobot())
    s = cart_pole()
    skew = MechanicalSystem("skew", s.q, s.M, s.V, sp.Matrix([1, 1]), s.parameters, angles=s.angles)
    with pytest.raises(DesignError, match="multiple of a unit vector"):
        acosta_design(skew)
    with pytest.raises(DesignError, match="cannot be an equilibrium"):
        acosta_design(s, q_e=(0.5, 0.0))
    with pytest.raises(DesignError, match="unknown gain"):
        acosta_design(s, gains={"kp": 1.0})


# ------------------------------------------------------------------ the CLI on other parameters
@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    """The heavy cart-pole (mc = 2, m = 0.3, l = 0.8; not the zoo's values) through `idapbc design`."""
    out = tmp_path_factory.mktemp("acosta") / "designed.toml"
    rc, summary = _main_json(["design", str(HEAVY), "--out", str(out), "--json"])
    return rc, summary, out


def test_auto_falls_back_to_acosta_with_the_constant_md_diagnosis(designed):
    rc, summary, out = designed
    assert rc == 0 and summary["feasible"] and summary["numeric_check_passed"]
    assert summary["method_requested"] == "auto" and summary["method"] == "acosta2005"
    assert "needs Md(q)" in summary["constant_md"]["reason"]
    a = summary["acosta2005"]
    assert a["unactuated_coordinate"] == "q1" and a["attempts"][-1]["feasible"]
    assert all(re < 0 for re, _ in summary["linearised_eigenvalues"]) and summary["decay_rate"] > 0
    text = out.read_text()
    assert "J2 = [" in text and "box = [" in text


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_designed_cart_pole_verifies_exactly_and_stabilises(designed):
    from idapbc.analysis.outcome import outcome_for
    from idapbc.runs.scenario import Scenario

    _, _, out = designed
    rc, report = _main_json(["verify", str(out), "--json", "--samples", "40"])
    assert rc == 0 and report["passed"]
    for name in ("kinetic-energy matching", "potential-energy matching"):
        assert report["residuals"][name]["symbolic"] == "0 (exact)"
    # The global analysis of Vd searches the declared box only (outside it the design is undefined).
    vd = report["vd_analysis"]
    assert np.allclose(vd["box"], [list(b) for b in report_box(out)])
    assert vd["global_minimum_at_target"] and not vd["lower_minima"]
    r = Scenario.from_model_file(str(out), x0=(0.3, 0.0, 0.0, 0.0), t1=30.0).realise()
    sol = r.simulate()
    assert sol.success, sol.message
    assert outcome_for(sol, r.controller, plant=r.plant).verdict == "converged"
    assert np.all(np.diff(sol.Hd) <= 1e-9 * max(1.0, sol.Hd[0]))  # no friction: Hd non-increasing
    lo, hi = r.controller.design.coordinate_box()
    assert np.all((sol.q[:, 0] > lo[0]) & (sol.q[:, 0] < hi[0]))  # stayed where the design holds
    rc, run = _main_json(["simulate", str(out), "--x0", "0.1,0,0,0", "--t1", "30", "--json"])
    assert rc == 0 and run["outcome"]["verdict"] == "converged", run["outcome"]


def report_box(path):
    from idapbc.design.modelfile import load_model

    return load_model(str(path)).design.box


def test_box_schema_refusals_are_one_line(designed, tmp_path):
    from idapbc.design.modelfile import loads_model

    _, _, out = designed
    text = out.read_text()
    line = next(ln for ln in text.splitlines() if ln.startswith("box = "))
    for bad, why in (("box = [[1.0, -1.0], [-2.0, 2.0]]", "need lo < hi"),
                     ("box = [[-1.0, 1.0]]", "array of 2 [lo, hi] pairs"),
                     ("box = [[0.5, 1.0], [-2.0, 2.0]]", "must lie inside")):
        with pytest.raises(ModelFileError, match=re.escape(why)) as info:
            loads_model(text.replace(line, bad), source="bad.toml")
        assert "\n" not in str(info.value)


def test_method_constant_md_on_the_cart_pole_names_the_route(capsys):
    rc = main(["design", str(HEAVY), "--method", "constant-md"])
    err = capsys.readouterr().err
    assert rc == 2 and "needs Md(q)" in err and "acosta2005" in err and len(err.strip().splitlines()) == 1


def test_gain_names_are_checked_per_method(capsys):
    rc = main(["design", str(HEAVY), "--method", "acosta2005", "--gain", "kp=1"])
    err = capsys.readouterr().err
    assert rc == 2 and "unknown gain 'kp'" in err and "kappa, m0, k_z, kv" in err
    rc = main(["design", str(HEAVY), "--method", "constant-md", "--gain", "kappa=1"])
    assert rc == 2 and "unknown gain 'kappa'" in capsys.readouterr().err


def test_pendubot_is_in_the_class_but_its_potential_matching_is_refused():
    """The Pendubot (G = [1, 0]^T, M(q2)) passes the class check; its dV/dq2 depends on the actuated
    q1 and the characteristics are curved, which this implementation refuses in one line."""
    from idapbc.design.acosta import check_class
    from idapbc.model.systems.pendubot import pendubot

    assert check_class(pendubot()) == (1, 0)
    with pytest.raises(DesignError, match="characteristics .* are curved") as info:
        acosta_design(pendubot())
    assert "\n" not in str(info.value)
