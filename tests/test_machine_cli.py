"""Issue 13 from the command line and the scenario: torque limits (--u-max), sampled data and
noise (--sample-period, --noise-std), ``idapbc export``, MJCF systems, and the refusal of
controllers built for values where the design fails."""

import json
import os
import shutil
import subprocess

import numpy as np
import pytest

import idapbc
from idapbc.cli import main
from idapbc.errors import DesignError, DimensionError, ParameterError, SimulationInputError
from idapbc.model.systems.plant import Plant
from idapbc.runs.scenario import Scenario

CC = shutil.which("cc")


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def acrobot():
    return Scenario("acrobot").realise()


# --------------------------------------------------------------------------- torque limits

@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_cli_u_max_is_honoured(capsys):
    """Done-when: ``idapbc simulate acrobot --controller ida-pbc --u-max U --json`` keeps |u| <= U."""
    U = 150.0
    code, out, _ = run(capsys, "simulate", "acrobot", "--controller", "ida-pbc", "--u-max", str(U), "--json")
    d = json.loads(out)
    u = np.asarray(d["u"], dtype=float)
    assert np.all(np.isfinite(u))
    assert np.abs(u).max() <= U and d["inputs"]["peak_abs_u"] <= U
    # The limit was active (the unsaturated swing-up needs about 235 N m): some samples sit on it.
    assert d["inputs"]["saturated_fraction"] > 0 and np.isclose(np.abs(u).max(), U)
    assert d["inputs"]["u_max"] == [U] and d["scenario"]["u_max"] == [U]
    rms = np.sqrt(np.trapezoid(np.sum(u ** 2, axis=1), d["t"]) / (d["t"][-1] - d["t"][0]))
    assert np.isclose(d["inputs"]["rms_u"], rms)


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_inactive_limit_leaves_the_loop_unchanged_and_active_one_changes_it(acrobot):
    r = acrobot
    free = idapbc.simulate(r.plant, r.controller, r.x0, 3.0, samples=61)
    big = idapbc.simulate(r.plant.with_u_max(1e6), r.controller, r.x0, 3.0, samples=61)
    assert free.input_metrics()["peak_abs_u"] < 1e6
    assert np.allclose(big.y, free.y, rtol=0, atol=1e-9) and np.allclose(big.u, free.u, rtol=0, atol=1e-7)
    assert big.input_metrics()["saturated_fraction"] == 0.0
    peak = free.input_metrics()["peak_abs_u"]
    low = idapbc.simulate(r.plant.with_u_max(0.5 * peak), r.controller, r.x0, 3.0, samples=61)
    assert np.abs(low.u).max() <= 0.5 * peak and not np.allclose(low.y, free.y, atol=1e-3)
    # before the first time the unsaturated input exceeds the limit, both runs agree
    first = int(np.argmax(np.abs(free.u[:, 0]) > 0.5 * peak))
    assert first > 0 and np.allclose(low.y[:first], free.y[:first], atol=1e-9)


def test_u_max_input_errors(capsys, acrobot):
    with pytest.raises(ParameterError, match="u_max must be > 0"):
        Plant.of(acrobot.plant.system, u_max=-1.0)
    with pytest.raises(DimensionError, match="u_max must be one number or 1"):
        Plant.of(acrobot.plant.system, u_max=[1.0, 2.0])
    code, _, err = run(capsys, "simulate", "acrobot", "--u-max", "-3")
    assert code == 2 and err.count("\n") == 1 and "--u-max" in err and "> 0" in err


def test_scenario_machine_fields_round_trip(acrobot):
    s = Scenario("acrobot", u_max=120, sample_period=0.01, noise_std=1e-3, noise_seed=7)
    back = Scenario.from_dict(json.loads(s.to_json()))
    assert back == s and back.u_max == (120.0,)
    r = back.realise()
    assert r.plant.u_max == (120.0,) and r.scenario.u_max == (120.0,)
    assert r.options["sample_period"] == 0.01 and r.options["noise"] == {"std": 1e-3, "seed": 7}
    assert Scenario.from_dict(json.loads(r.scenario.to_json())) == r.scenario
    for bad in ({"sample_period": 0.0}, {"noise_std": -1.0}, {"u_max": [0.0]}, {"noise_seed": -2}):
        with pytest.raises(SimulationInputError, match=list(bad)[0]):
            Scenario("acrobot", **bad)


# --------------------------------------------------------------------------- sampled data and noise

def test_sampled_loop_tends_to_the_continuous_one(acrobot):
    """Zero-order hold: the distance to the continuous loop at t = 2 s shrinks like T (measured:
    0.88, 0.42, 0.21 for T = 8, 4, 2 ms, the momenta being the largest components)."""
    r = acrobot
    t1 = 2.0
    ref = idapbc.simulate(r.plant, r.controller, r.x0, t1)
    errs = []
    for T in (0.008, 0.004, 0.002):
        sol = idapbc.simulate(r.plant, r.controller, r.x0, t1, sample_period=T)
        assert sol.success and np.allclose(np.diff(sol.t), T)
        # the held input is the controller's law at the sampled state
        k = sol.t.size // 2
        u_law = np.asarray(r.controller.numeric()(sol.q[k], sol.p[k])[0])
        assert np.allclose(sol.u[k], u_law, rtol=1e-9, atol=1e-9)
        errs.append(np.abs(sol.y[-1] - ref.y[-1]).max())
    # first order, to zero: halving T halves the distance (a loop tending to another limit
    # would show a ratio towards 1)
    assert 0.4 < errs[1] / errs[0] < 0.6 and 0.4 < errs[2] / errs[1] < 0.6, errs


def test_noise_is_seeded_and_needs_a_sample_period(acrobot):
    r = acrobot
    kw = dict(sample_period=0.01)
    a = idapbc.simulate(r.plant, r.controller, r.x0, 1.0, noise=dict(std=0.01, seed=3), **kw)
    b = idapbc.simulate(r.plant, r.controller, r.x0, 1.0, noise=dict(std=0.01, seed=3), **kw)
    c = idapbc.simulate(r.plant, r.controller, r.x0, 1.0, noise=dict(std=0.01, seed=4), **kw)
    clean = idapbc.simulate(r.plant, r.controller, r.x0, 1.0, **kw)
    assert np.array_equal(a.y, b.y) and not np.allclose(a.y, c.y) and not np.allclose(a.u, clean.u)
    assert a.to_dict()["sampling"] == {"sample_period": 0.01, "noise_std": 0.01, "noise_seed": 3}
    with pytest.raises(SimulationInputError, match="needs a sampled-data loop"):
        idapbc.simulate(r.plant, r.controller, r.x0, 1.0, noise=dict(std=0.01, seed=3))
    with pytest.raises(SimulationInputError, match="sample_period must be"):
        idapbc.simulate(r.plant, r.controller, r.x0, 1.0, sample_period=-1.0)


def test_cli_sample_period_and_noise(capsys):
    code, out, _ = run(capsys, "simulate", "acrobot", "--t1", "1", "--sample-period", "0.01", "--noise-std",
                       "0.001", "--noise-seed", "5", "--json")
    d = json.loads(out)
    assert code == 0 and d["sampling"] == {"sample_period": 0.01, "noise_std": 0.001, "noise_seed": 5}
    assert d["scenario"]["sample_period"] == 0.01 and d["scenario"]["noise_std"] == 0.001
    assert len(d["t"]) == 101


@pytest.mark.slow
def test_small_sample_period_converges(acrobot):
    from idapbc.analysis.outcome import outcome_for

    r = acrobot
    sol = idapbc.simulate(r.plant, r.controller, r.x0, 40.0, sample_period=0.01)
    assert outcome_for(sol, r.controller, plant=r.plant, linearise=False).verdict == "converged"


# --------------------------------------------------------------------------- refused bypasses

def test_scenario_believing_failing_values_is_refused():
    with pytest.raises(DesignError, match="fails verification"):
        Scenario("acrobot", gains={"model_values": {"k0": 350.0}}).realise()


def test_cli_believe_failing_values_exits_2_one_line(capsys):
    code, out, err = run(capsys, "simulate", "acrobot", "--believe", "k0=350")
    assert code == 2 and out == "" and err.count("\n") == 1
    assert err.startswith("idapbc: error:") and "fails verification" in err and "k0" in err


# --------------------------------------------------------------------------- export

@pytest.mark.skipif(CC is None, reason="no system C compiler (cc)")
def test_cli_export_writes_c_that_compiles(tmp_path, capsys):
    from test_codegen import HARNESS

    out_dir = tmp_path / "ctrl"
    code, out, _ = run(capsys, "export", "acrobot", "--controller", "adaptive-friction", "--lang", "c",
                       "--out", str(out_dir), "--json")
    d = json.loads(out)
    assert code == 0 and sorted(os.path.basename(f) for f in d["files"]) == ["controller.c", "controller.h"]
    src = (out_dir / "controller.c").read_text()
    assert json.dumps(d["scenario"], sort_keys=True, allow_nan=False).replace(" ", "") in src.replace(" ", "")
    (out_dir / "harness.c").write_text(HARNESS)
    lib = out_dir / "lib.so"
    res = subprocess.run([CC, "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-fPIC", "-shared",
                          "-o", str(lib), str(out_dir / "controller.c"), str(out_dir / "harness.c"), "-lm"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    code, _, err = run(capsys, "export", "acrobot", "--lang", "fortran", "--out", str(out_dir))
    assert code == 2 and "--lang" in err


# --------------------------------------------------------------------------- MJCF systems

def _robot(tmp_path):
    pytest.importorskip("mujoco")
    pytest.importorskip("dm_control")
    from test_mujoco import edited_acrobot

    path = tmp_path / "robot.xml"
    path.write_text(edited_acrobot(timestep=0.002))
    return path


def test_verify_mjcf(tmp_path, capsys):
    path = _robot(tmp_path)
    code, out, _ = run(capsys, "verify", str(path), "--json")
    d = json.loads(out)
    assert code == 0 and d["passed"] and d["scenario"]["system"] == str(path)
    assert d["scenario"]["system_hash"] is not None


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_simulate_mjcf_on_mujoco(tmp_path, capsys, monkeypatch):
    _robot(tmp_path)
    monkeypatch.chdir(tmp_path)
    code, out, _ = run(capsys, "simulate", "robot.xml", "--plant", "mujoco", "--t1", "3", "--json")
    d = json.loads(out)
    assert code == 0 and d["solver_status"] == "success" and d["plant"] == "mujoco"
    assert list(d)[0] == "verdict" and d["verdict"] == d["outcome"]["verdict"] and "status" not in d
    assert d["outcome"]["verdict"] in ("not_settled", "converged", "oscillating")
    assert np.isclose(d["sample_period"], 0.002) and np.isclose(d["t"][-1], 3.0)
    u = np.asarray(d["u"])
    assert d["inputs"]["peak_abs_u"] == np.abs(u).max() <= d["scenario"]["u_max"][0]
    # the same scenario on the library's plant agrees to 1% (issue 13; measured 0.7% at t = 1 s
    # with the controller at the 2 ms MuJoCo timestep)
    code, out2, _ = run(capsys, "simulate", "robot.xml", "--t1", "3", "--samples", "4", "--json")
    ref = json.loads(out2)
    x_mj = np.asarray(d["x"])
    i1 = int(np.argmin(np.abs(np.asarray(d["t"]) - 1.0)))
    q_ref = np.asarray(ref["x"])[1][:2]
    assert code == 0 and np.abs(x_mj[i1, :2] - q_ref).max() < 0.01 * np.abs(q_ref).max()
    code, _, err = run(capsys, "simulate", "acrobot", "--plant", "mujoco")
    assert code == 2 and "MJCF" in err


def test_mujoco_plant_refuses_a_torque_limit_it_does_not_apply_and_writes_out(tmp_path, capsys, monkeypatch):
    _robot(tmp_path)
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, "simulate", "robot.xml", "--plant", "mujoco", "--t1", "0.2", "--u-max", "2")
    assert code == 2 and "--u-max" in err and "ctrlrange" in err and len(err.strip().splitlines()) == 1
    code, out, _ = run(capsys, "simulate", "robot.xml", "--plant", "mujoco", "--t1", "0.2", "--out", "mj_run",
                       "--json")
    d = json.loads(out)
    assert code == 0 and sorted(os.path.basename(f) for f in d["files"]) == ["solution.json", "trajectory.csv"]
    rows = (tmp_path / "mj_run" / "trajectory.csv").read_text().splitlines()
    assert rows[0].startswith("t,") and len(rows) == len(d["t"]) + 1
    saved = json.loads((tmp_path / "mj_run" / "solution.json").read_text())
    assert saved["verdict"] == d["verdict"] and saved["inputs"] == d["inputs"]
