"""Issue 12 through the registry, Scenario and CLI: ``--estimator``, its gains, ``--json`` outputs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cli_helpers import run_json as _run_json
from idapbc.cli import main
from idapbc.runs.scenario import Scenario

PI = "3.141592653589793"
THETA = 0.0476766  # the disk-on-disk's nominal theta (the plant's true value)


def _error(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.startswith("idapbc: error: ") and "\n" not in err, err
    return err


def _final_state_error(out):
    """|q(t1) - q_e| with the Acrobot's angles wrapped (q_e = 0), and |p(t1)|."""
    x = np.asarray(out["x"][-1], dtype=float)
    q, p = x[:2], x[2:4]
    q = (q + np.pi) % (2 * np.pi) - np.pi
    return float(np.linalg.norm(q)), float(np.linalg.norm(p))


def test_registered_estimators_own_their_schema():
    """Each registered estimator names its class and documents its command-line gains (--est-*)."""
    from idapbc.control.estimation.estimators import ESTIMATORS, Estimator
    from idapbc.core import registry

    entries = registry.estimators()
    assert {"gradient", "drem", "concurrent"} <= set(entries)
    assert ESTIMATORS == {k: e.cls for k, e in entries.items()}
    for key, entry in entries.items():
        assert issubclass(entry.cls, Estimator), key
        for g in entry.gains:
            assert g.doc and (not g.cli or g.cli_flag.startswith("--est-")), g


def test_acrobot_drem_done_when(capsys):
    """Issue 12's first done-when: the friction estimate within 1% of r = 2 by t1 = 20 s."""
    out = _run_json(capsys, ["simulate", "acrobot", "--controller", "adaptive-friction", "--estimator", "drem",
                             "--friction", "2", "--x0", f"{PI},0,0,0", "--t1", "20", "--json"])
    est = out["estimation"]
    assert out["solver_status"] == "success" and est["estimator"] == "drem" and est["mode"] == "ce"
    assert est["finite_time"] is True  # the CE + DREM default, recorded in the scenario as well
    assert out["scenario"]["estimator_gains"]["finite_time"] is True
    assert abs(est["estimate_final"][0] - 2.0) <= 0.01 * 2.0
    assert est["true"] == [2.0] and est["within_1pct_from"][0] is not None and est["within_1pct_from"][0] < 20
    assert est["estimate_initial"] == [0.0] and est["excitation"] == "Delta" and est["excitation_max_abs"] > 0.1
    # the estimate's own verdict: within 1% from 0.7 s on
    assert est["estimate_verdict"] == "converged" and est["estimate_tol"] == 0.01
    assert est["estimate_within_from"] == est["within_1pct_from"][0]
    # the states: within the experiments' tolerance 0.05, and the outcome module's verdict is reported,
    # named as the states' (at t1 = 20 s it is not_settled: 0.037 > its tol 0.01; see
    # test_acrobot_drem_outcome_converges_later)
    eq, ep = _final_state_error(out)
    assert eq < 0.05 and ep < 0.05
    assert "outcome" not in est and est["state_verdict"] == out["verdict"] == "not_settled"


def test_disk_on_disk_drem_done_when(capsys):
    """Issue 12's second done-when: theta_hat(0) = theta/2, the estimate within 1% of theta by t1 = 60 s."""
    out = _run_json(capsys, ["simulate", "disk-on-disk", "--controller", "adaptive-potential", "--estimator",
                             "drem", "--theta-hat0", "0.02385", "--t1", "60", "--json"])
    est = out["estimation"]
    assert est["unknowns"] == ["theta"] and est["estimate_initial"] == [0.02385]
    assert math.isclose(est["true"][0], THETA, rel_tol=1e-12)
    assert abs(est["estimate_final"][0] - THETA) <= 0.01 * THETA
    assert est["estimate_verdict"] == "converged"
    # --theta-hat0 gave the estimate only; the realised xi0 is the whole estimator state
    assert len(out["scenario"]["xi0"]) == len(out["columns"]) - 4 > 1


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_estimate_follows_the_plant_not_the_controller(capsys):
    """The estimator never sees the true value: a plant with r = 3 gives an estimate of 3."""
    base = ["simulate", "acrobot", "--controller", "adaptive-friction", "--estimator", "drem",
            "--x0", f"{PI},0,0,0", "--t1", "6", "--samples", "61", "--json"]
    finals = {}
    for r in (2.0, 3.0):
        out = _run_json(capsys, base + ["--friction", str(r)])
        finals[r] = out["estimation"]["estimate_final"][0]
        assert out["estimation"]["true"] == [r]
    for r, v in finals.items():
        assert abs(v - r) <= 0.01 * r, finals


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_scenario_round_trip_and_rerun(tmp_path, capsys):
    sc = Scenario("acrobot", controller="adaptive-friction", friction=2.0, estimator="gradient",
                  estimator_mode="composite", estimator_gains={"lam": 4.0})
    d = sc.to_dict()
    assert json.loads(json.dumps(d)) == d and Scenario.from_dict(d) == sc
    assert d["estimator"] == "gradient" and d["estimator_gains"] == {"lam": 4.0}
    # scenarios without an estimator keep the JSON they had (no new keys)
    assert "estimator" not in Scenario("acrobot").to_dict()
    with pytest.raises(ValueError, match="estimator"):
        Scenario("acrobot", estimator_gains={"lam": 4.0})
    full = sc.realise().scenario
    assert full.estimator_gains["lam"] == 4.0 and full.estimator_gains["gamma"] == 1.0
    assert Scenario.from_dict(json.loads(full.to_json())).realise().scenario == full  # a fixed point

    argv = ["simulate", "acrobot", "--controller", "adaptive-friction", "--estimator", "drem", "--friction", "2",
            "--est-lambda", "4", "--x0", "3,0.2,0,0", "--t1", "1", "--samples", "11", "--json"]
    first = _run_json(capsys, argv)
    path = tmp_path / "first.json"
    path.write_text(json.dumps(first))
    second = _run_json(capsys, ["simulate", "--scenario", str(path), "--json"])
    assert second["scenario"] == first["scenario"]
    assert np.asarray(first["x"]).tobytes() == np.asarray(second["x"]).tobytes()  # bit for bit
    assert second["estimation"] == first["estimation"]
    # p(0) != 0: the realised filters start at p(0), so the filter residual starts at zero
    assert first["scenario"]["xi0"][:2] == first["scenario"]["x0"][2:]


@pytest.mark.parametrize("argv,needle", [
    (["simulate", "acrobot", "--estimator", "drem"], "--estimator: an estimator drives an adaptive controller"),
    (["simulate", "acrobot", "--controller", "adaptive-friction", "--estimator", "kalman"], "unknown estimator"),
    (["simulate", "acrobot", "--controller", "adaptive-friction", "--estimator", "gradient", "--est-a", "2"],
     "does not take a (--est-a)"),
    (["simulate", "acrobot", "--controller", "adaptive-friction", "--est-lambda", "2"], "give --estimator too"),
    (["simulate", "acrobot", "--controller", "adaptive-friction", "--estimator", "drem", "--est-lambda", "-1"],
     "lam"),
    (["simulate", "acrobot", "--controller", "adaptive-friction", "--estimator", "drem", "--est-finite-time",
      "maybe"], "finite_time"),
    (["sweep", "acrobot", "--controller", "adaptive-friction", "--estimator", "concurrent", "--out", "unused"],
     "sweep cannot run the concurrent estimator"),
    (["simulate", "acrobot", "--controller", "adaptive-friction", "--estimator", "drem", "--est-noise-q", "1e-3",
      "--est-noise-seed", "0.5"], "noise_seed"),
    (["simulate", "acrobot", "--controller", "adaptive-friction", "--estimator", "drem", "--est-filter-order", "0"],
     "filter_order"),
    (["simulate", "acrobot", "--controller", "adaptive-friction", "--estimator", "drem", "--est-filter-order", "2",
      "--est-q-momentum", "on"], "constant inertia"),
])
def test_bad_estimator_input_is_one_line(capsys, argv, needle):
    assert needle in _error(capsys, argv)


def test_help_lists_the_estimators_and_their_gains(capsys):
    assert main(["simulate", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for needle in ("--estimator {gradient,drem,concurrent}", "--estimator-mode", "--est-lambda", "(default: 5.0)",
                   "--est-stack-size", "--est-finite-time", "--est-noise-q", "--est-noise-p", "--est-noise-seed",
                   "--est-filter-order", "--est-q-momentum"):
        assert needle in text, needle


@pytest.mark.slow
def test_concurrent_through_the_cli_uses_the_stack(capsys):
    out = _run_json(capsys, ["simulate", "acrobot", "--controller", "adaptive-friction", "--estimator",
                             "concurrent", "--friction", "2", "--x0", f"{PI},0,0,0", "--t1", "3", "--json"])
    est = out["estimation"]
    # a filled stack: lambda_min(S) > 0 (a plain simulate() would keep it empty, S = 0)
    assert est["excitation"] == "lambda_min(S)" and est["excitation_final"][0] > 0
    assert abs(est["estimate_final"][0] - 2.0) <= 0.01 * 2.0


@pytest.mark.slow
def test_acrobot_drem_outcome_converges_later(capsys):
    out = _run_json(capsys, ["simulate", "acrobot", "--controller", "adaptive-friction", "--estimator", "drem",
                             "--friction", "2", "--x0", f"{PI},0,0,0", "--t1", "30", "--json"])
    assert out["estimation"]["state_verdict"] == out["verdict"] == "converged"
    assert out["estimation"]["estimate_verdict"] == "converged"


@pytest.mark.slow
def test_sweep_with_drem(tmp_path, capsys):
    out = _run_json(capsys, ["sweep", "acrobot", "--controller", "adaptive-friction", "--estimator", "drem",
                             "--x0", f"{PI},0,0,0", "--param", "friction=1:3", "--n", "3", "--t1", "10",
                             "--out", str(tmp_path / "sw"), "--no-progress", "--json"])
    assert out["status_counts"] == {"success": 3}
    z = np.load(tmp_path / "sw" / "results.npz", allow_pickle=True)
    col = 4 + Scenario.from_dict(out["scenario"]).realise().controller.state_names.index("friction_hat")
    # each sample's DREM estimate follows its own (swept) plant friction
    assert np.all(np.abs(z["y_t1"][:, col] - z["swept_friction"]) <= 0.01 * z["swept_friction"])
    # the summary's estimate statistics compare each run with its own plant (estimation.summary)
    np.testing.assert_allclose(z["estimate_true"][:, 0], z["swept_friction"])
    assert np.all(z["estimate_rel_error"][:, 0] <= 0.01)
    est = out["estimation"]["unknowns"]["friction"]
    assert est["count"] == 3 and est["fraction_within_tol"] == 1.0 and est["max_rel_error"] <= 0.01
