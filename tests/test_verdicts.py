"""Run verdicts that must not say more than the run shows (audit of the verdicts):

* ``converged`` at an unstable equilibrium: growth is measured from the initial error (a start
  inside the tolerance that grows 200-fold is not converged), the linearisation vetoes an unstable
  equilibrium, tiny storages are no longer settled by an absolute floor, and sweeps count the
  verdict, not the end-point test;
* the estimation block has a verdict of its own (``estimate_verdict``) beside the state's
  (``state_verdict``);
* ``simulate --json`` leads with the controller's ``verdict``; the solver's status is ``solver_status``.
"""

import contextlib
import io
import json

import numpy as np
import pytest

import idapbc

idapbc.configure()

from cli_helpers import main_json  # noqa: E402
from idapbc import Plant, simulate  # noqa: E402
from idapbc.analysis.outcome import (  # noqa: E402
    GROWTH_FACTOR,
    VERDICTS,
    classify,
    classify_batch,
    outcome_for,
    verdicts_batch,
)
from idapbc.cli import main  # noqa: E402
from idapbc.control.controllers import make_controller  # noqa: E402
from idapbc.control.estimation.summary import estimate_verdict, estimation_block  # noqa: E402
from idapbc.core.defaults import CONVERGENCE_TOL as TOL  # noqa: E402
from idapbc.runs import zoo  # noqa: E402
from idapbc.sim import metrics  # noqa: E402

QE, ANGLES = (0.0, 0.0), (True, True)


def _error(sol, q_e, angles):
    """max(|q - q_e|, |p|) along a run (classify's error)."""
    return np.maximum(metrics.error_norm(sol.q, q_e, angles), np.linalg.norm(sol.p, axis=-1))


# --------------------------------------------------------------------------- synthetic trajectories

def _inside_growing(t, factor, s_factor):
    """q grows from 1e-6 by ``factor`` over the run (inside tol throughout), p = 0; the storage, tiny
    (6e-14, as the disk-on-disk's), grows ``s_factor``-fold (below GROWTH_FACTOR: not diverging by it)."""
    q = np.column_stack([1e-6 * (1 + (factor - 1) * t / t[-1]), np.zeros_like(t)])
    return np.column_stack([q, np.zeros_like(q)]), 6e-14 * (1 + (s_factor - 1) * t / t[-1])


def test_growth_from_inside_the_tolerance_is_not_converged():
    t = np.linspace(0, 20, 201)
    x, S = _inside_growing(t, 200.0, 7.0)  # the disk-on-disk reproducer's numbers: 1e-6 -> 2e-4, S 7-fold
    out = classify(t, x, S, QE, ANGLES)
    assert out.verdict == "diverging" and "grew from 1e-06" in out.format()
    assert out.detail["error_growth"] == pytest.approx(200.0)
    assert set(out.detail["not_converged_because"]) >= {"error_grew"}
    # the batch verdicts (the sweeps') agree
    assert verdicts_batch(t, x[None], S[None], QE, ANGLES, statuses=["success"])[0] == "diverging"


def test_tiny_storage_still_rising_is_not_settled():
    """The storage guard's old floor 1e-12 max(1, |S0|) called any storage below 1e-12 settled."""
    t = np.linspace(0, 20, 201)
    x, S = _inside_growing(t, 5.0, 5.0)  # the error grows 5-fold only (below GROWTH_FACTOR): the storage decides
    out = classify(t, x, S, QE, ANGLES)
    assert out.verdict == "not_settled" and out.detail["storage_settled"] is False
    assert out.detail["not_converged_because"] == ["storage_not_settled"]
    assert "the storage is still changing" in out.format()
    assert verdicts_batch(t, x[None], S[None], QE, ANGLES, statuses=["success"])[0] == "not_settled"


def test_unstable_linearisation_vetoes_converged():
    t = np.linspace(0, 20, 201)
    q = np.column_stack([1e-4 * np.exp(-t), np.zeros_like(t)])
    x = np.column_stack([q, np.zeros_like(q)])
    S = np.sum(q ** 2, axis=1)
    stable = [-0.5 + 2j, -0.5 - 2j, -1.0, -3.0]
    unstable = [0.09 + 0.2j, 0.09 - 0.2j, -1.0, -3.0]
    assert classify(t, x, S, QE, ANGLES).verdict == "converged"
    assert classify(t, x, S, QE, ANGLES, jacobian_eigs=stable).verdict == "converged"
    out = classify(t, x, S, QE, ANGLES, jacobian_eigs=unstable)
    assert out.verdict == "not_settled" and out.detail["not_converged_because"] == ["unstable_equilibrium"]
    assert "linearly unstable (spectral abscissa +0.09)" in out.format()
    # structural zeros (a continuum of equilibria) are no instability
    assert classify(t, x, S, QE, ANGLES, jacobian_eigs=[0.0, -1.0, -2.0, -3.0]).verdict == "converged"
    assert classify_batch(t, x[None], S[None], QE, ANGLES, jacobian_eigs=unstable)["verdicts"][0] == "not_settled"


# --------------------------------------------------------------------------- property: random small starts

def _loop(name, friction):
    e = zoo.get(name)
    design = e.design()
    return design, make_controller("ida-pbc", design), Plant.of(e.model(), friction=friction)


def _small_starts(q_e, rng, count=5):
    """``count`` starts at |x0 - x_e| log-uniform in [1e-7, 1e-3], random directions (q and p)."""
    x_e = np.r_[np.asarray(q_e, float), np.zeros(len(q_e))]
    for _ in range(count):
        u = rng.normal(size=x_e.size)
        yield x_e + 10 ** rng.uniform(-7, -3) * u / np.linalg.norm(u)


@pytest.mark.parametrize("name,friction,t1,stable", [
    ("acrobot", 0.0, 30.0, True),
    ("disk-on-disk", 0.0, 60.0, True),
    ("disk-on-disk", 0.01, 20.0, False),  # linearly unstable: spectral abscissa +0.092
])
def test_small_starts_never_converge_when_the_error_grew(name, friction, t1, stable):
    from idapbc.analysis.outcome_evidence import equilibrium_eigs, slowest_mode, unstable_mode

    design, ctrl, plant = _loop(name, friction)
    assert unstable_mode(slowest_mode(equilibrium_eigs(ctrl, plant))) is (not stable)
    rng = np.random.default_rng(20240 + int(1000 * friction) + len(name))
    runs, verdicts = [], []
    for x0 in _small_starts(design.q_e, rng):
        sol = simulate(plant, ctrl, x0, t1)
        out = outcome_for(sol, ctrl, plant=plant)
        err = _error(sol, design.q_e, design.system.angles)
        growth = float(err[-1] / err[0])
        assert not (out.verdict == "converged" and growth > GROWTH_FACTOR), (x0, growth, out.format())
        if stable:
            # the stable equilibrium still converges when the run settles (error within tol and not
            # grown, storage settled by t1), and only then
            settles = bool(err[-1] <= TOL and growth <= GROWTH_FACTOR and out.detail["storage_settled"])
            assert (out.verdict == "converged") is settles, (x0, growth, out.format())
        else:
            assert out.verdict != "converged", (x0, out.format())
            assert out.verdict == ("diverging" if growth > GROWTH_FACTOR else "not_settled"), (x0, growth, out.format())
        runs.append(sol)
        verdicts.append(out.verdict)
    if stable:  # not vacuous: most of these random starts do settle within t1
        assert verdicts.count("converged") >= 4, verdicts
    # the sweeps' batch verdicts (no linearisation there) follow the same growth rule
    y = np.stack([s.y for s in runs])
    S = np.stack([s.Hd for s in runs])
    batch = verdicts_batch(runs[0].t, y, S, design.q_e, design.system.angles, statuses=["success"] * len(runs))
    for v, b in zip(verdicts, batch):
        assert b == v or (v == "not_settled" and b == "converged" and not stable)


def test_unstable_equilibrium_with_little_growth_is_not_converged():
    """Friction 0.0085 (above the critical 0.0075), a start in q1: the error grows only 1.2-fold in
    20 s and the storage is below 1e-14: only the linearisation tells; the traced path and the
    warm CLI path (its plan's cached linearisation) say the same."""
    design, ctrl, plant = _loop("disk-on-disk", 0.0085)
    sol = simulate(plant, ctrl, (1e-5, 0.0, 0.0, 0.0), 20.0)
    out = outcome_for(sol, ctrl, plant=plant)
    assert out.verdict == "not_settled" and out.detail["not_converged_because"] == ["unstable_equilibrium"]
    assert out.detail["linearisation"]["max_real_part"] == pytest.approx(0.03725, rel=1e-3)
    # without the linearisation the trajectory alone looks converged
    assert outcome_for(sol, ctrl, plant=plant, linearise=False).verdict == "converged"
    rc, data = main_json(["simulate", "disk-on-disk", "--controller", "ida-pbc", "--friction", "0.0085",
                          "--x0", "1e-5,0,0,0", "--t1", "20", "--json"])
    assert rc == 0 and data["verdict"] == "not_settled"
    assert data["outcome"]["not_converged_because"] == ["unstable_equilibrium"]


# --------------------------------------------------------------------------- the audit's reproducers (CLI)

@pytest.mark.parametrize("friction,q2,t1", [("0.01", "1e-6", "20"), ("0.0085", "1e-5", "20"), ("0.0085", "1e-5", "60")])
def test_cli_reproducers_are_diverging_whatever_the_horizon(friction, q2, t1):
    rc, data = main_json(["simulate", "disk-on-disk", "--controller", "ida-pbc", "--friction", friction,
                          "--x0", f"0,{q2},0,0", "--t1", t1, "--json"])
    assert rc == 0 and data["solver_status"] == "success"
    assert data["verdict"] == data["outcome"]["verdict"] == "diverging"
    assert data["outcome"]["distance_growth"] > GROWTH_FACTOR and data["outcome"]["final_error"] < TOL


def test_sweep_success_rate_is_the_converged_verdict(tmp_path):
    """Three starts that stay inside the tolerance while the error grows 200-fold: the end-point test
    accepts all three, the success rate none."""
    rc, summary = main_json(["sweep", "disk-on-disk", "--controller", "ida-pbc", "--friction", "0.01",
                             "--x0", "0,1e-6,0,0", "--x0-range", "q2=1e-6:2e-6", "--n", "3", "--t1", "20",
                             "--out", str(tmp_path / "sw"), "--no-progress", "--no-plots", "--no-cache", "--json"])
    assert rc == 0 and summary["verdicts"] == {"diverging": 3}
    assert summary["success_rate"] == 0.0 and summary["endpoint_within_tol_rate"] == 1.0
    assert summary["convergence"].startswith("verdict converged")
    z = np.load(tmp_path / "sw" / "results.npz")
    assert np.all(z["verdict"] == VERDICTS.index("diverging")) and np.all(z["metric_converged"])


# --------------------------------------------------------------------------- the estimate's own verdict

def test_estimate_verdict_rules():
    t = np.linspace(0.0, 20.0, 201)
    good = {"true": [2.0], "relative_error": [1e-6], "within_1pct_from": [0.7]}
    assert estimate_verdict(good, t) == {"estimate_verdict": "converged", "estimate_tol": 0.01,
                                         "estimate_within_from": 0.7}
    # within at t1 but only since the final window began: not shown to stay there
    late = dict(good, within_1pct_from=[19.5], relative_error=[0.005])
    assert estimate_verdict(late, t)["estimate_verdict"] == "not_converged"
    off = {"true": [0.0477], "relative_error": [0.114], "within_1pct_from": [None]}
    assert estimate_verdict(off, t)["estimate_verdict"] == "not_converged"
    # two unknowns: both must be within; the later time counts
    two = {"true": [1.0, 2.0], "relative_error": [1e-3, 2e-3], "within_1pct_from": [1.0, 3.0]}
    assert estimate_verdict(two, t)["estimate_within_from"] == 3.0
    assert estimate_verdict(dict(two, within_1pct_from=[1.0, None]), t)["estimate_verdict"] == "not_converged"
    # another tolerance's key; no true value at all
    assert estimate_verdict({"true": [1.0], "relative_error": [0.03], "within_0.05_from": [2.0]}, t)[
        "estimate_tol"] == 0.05
    assert estimate_verdict({"estimator": "drem"}, t)["estimate_verdict"] == "unknown"
    block = estimation_block(dict(off, outcome="converged"), t)
    assert "outcome" not in block and block["state_verdict"] == "converged"
    assert block["estimate_verdict"] == "not_converged"


def test_cli_estimation_block_has_the_estimates_verdict():
    """The audit's run: DREM without the finite-time estimate on the disk-on-disk; the states
    converge but the estimate ends 11 % off."""
    rc, data = main_json(["simulate", "disk-on-disk", "--controller", "adaptive-potential", "--estimator", "drem",
                          "--est-finite-time", "off", "--json"])
    assert rc == 0
    est = data["estimation"]
    assert est["relative_error"][0] > 0.1 and est["within_1pct_from"] == [None]
    assert est["estimate_verdict"] == "not_converged" and est["estimate_tol"] == 0.01
    assert "outcome" not in est and est["state_verdict"] == data["verdict"] == "converged"


# --------------------------------------------------------------------------- the top-level JSON fields

def test_json_leads_with_the_verdict_and_names_the_solver_status(tmp_path):
    rc, data = main_json(["simulate", "disk-on-disk", "--controller", "ida-pbc", "--friction", "0.01", "--t1", "100",
                          "--json"])
    assert rc == 0
    assert list(data)[:2] == ["verdict", "solver_status"] and "status" not in data
    assert data["verdict"] == "diverging" and data["solver_status"] == "success"
    # an earlier --json output with the old field name still re-runs with --scenario
    old = {"status": data["solver_status"], **{k: v for k, v in data.items() if k not in ("verdict", "solver_status")}}
    path = tmp_path / "old.json"
    path.write_text(json.dumps(old))
    rc, again = main_json(["simulate", "--scenario", str(path), "--t1", "20", "--json"])
    assert rc == 0 and again["scenario"]["friction"] == data["scenario"]["friction"]
    assert list(again)[:2] == ["verdict", "solver_status"]
    # --out's solution.json has the same fields
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(["simulate", "--scenario", str(path), "--t1", "5", "--samples", "21", "--out",
                     str(tmp_path / "o")]) == 0
    sol = json.loads((tmp_path / "o" / "solution.json").read_text())
    assert list(sol)[:2] == ["verdict", "solver_status"] and sol["verdict"] == sol["outcome"]["verdict"]
