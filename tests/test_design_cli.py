"""``idapbc design``: synthesis from a model file with only [system] and [parameters]."""

import json
from pathlib import Path

import numpy as np
import pytest

import idapbc
from cli_helpers import ACROBOT_TOML, model_only
from idapbc.cli import main

idapbc.configure()


DM_CONTROL = dict(g=9.81, c1=1.346, c2=0.345, c3=0.5, c4=1.5, c5=0.5)


def run_json(capsys, argv):
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, (json.loads(out) if out.strip() else None), err


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    """An Acrobot with c1 < c2 other than the paper's (c1 = 2, c2 = 4), designed by the CLI."""
    tmp = tmp_path_factory.mktemp("design")
    src = model_only(tmp, "acrobot-2-4.toml", c1=2.0, c2=4.0)
    out = tmp / "designed.toml"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["design", str(src), "--out", str(out), "--json"])
    return rc, json.loads(buf.getvalue()), out


def test_design_reports_every_root_and_writes_a_model(designed):
    rc, summary, out = designed
    assert rc == 0 and summary["feasible"] and summary["numeric_check_passed"]
    assert summary["method_requested"] == "auto" and summary["method"] == "constant-md"  # feasible: no fallback
    assert len(summary["roots"]) == 2 and [r["feasible"] for r in summary["roots"]] == [True, False]
    assert "Phi(z) is constant along w" in summary["roots"][1]["reason"]
    assert summary["chosen_root"] == 0 and out.exists()
    # The default kv is the grid value with the largest linearised decay rate; every eigenvalue is stable.
    assert summary["decay_rate"] > 0 and all(re < 0 for re, _ in summary["linearised_eigenvalues"])
    assert "linearised" in summary["rules"]["kv"]


def test_designed_model_verifies_exactly(designed, capsys):
    _, _, out = designed
    rc, report, _ = run_json(capsys, ["verify", str(out), "--json", "--samples", "40"])
    assert rc == 0 and report["passed"]
    for name in ("kinetic-energy matching", "potential-energy matching"):
        assert report["residuals"][name]["symbolic"] == "0 (exact)"


def test_designed_model_stabilises(designed):
    from idapbc.analysis.outcome import outcome_for
    from idapbc.runs.scenario import Scenario

    _, _, out = designed
    # From a 0.3 rad offset (from (pi, 0) the default Phi lets the arm wander: docs/tutorials/own-system.md).
    r = Scenario.from_model_file(str(out), x0=(0.3, 0.0, 0.0, 0.0), t1=30.0).realise()
    sol = r.simulate()
    assert sol.success, sol.message
    assert outcome_for(sol, r.controller, plant=r.plant).verdict == "converged"
    assert np.all(np.diff(sol.Hd) <= 1e-9 * max(1.0, sol.Hd[0]))  # no friction: Hd non-increasing


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_gain_override_and_its_bounds(tmp_path, capsys):
    src = model_only(tmp_path, "a.toml", c1=2.0, c2=4.0)
    rc, summary, _ = run_json(capsys, ["design", str(src), "--json", "--gain", "kv=3", "--gain", "k_z=500"])
    assert rc == 0 and summary["parameters"]["kv"] == 3.0 and summary["parameters"]["k_z"] == 500.0
    assert summary["rules"]["kv"] == "user (--gain)"
    k_min = summary["constants"]["k_z_min"]
    rc, _, err = run_json(capsys, ["design", str(src), "--json", "--gain", f"k_z={0.5 * k_min}"])
    assert rc == 2 and "no strict minimum" in err and len(err.strip().splitlines()) == 1
    rc, _, err = run_json(capsys, ["design", str(src), "--gain", "kp=1"])
    assert rc == 2 and "unknown gain 'kp'" in err


def test_dm_control_geometry_exits_2_with_the_reason(tmp_path, capsys):
    src = model_only(tmp_path, "dm.toml", **DM_CONTROL)
    rc, summary, err = run_json(capsys, ["design", str(src), "--json"])
    lines = err.strip().splitlines()  # a headline, one reason per line, what to try last
    assert rc == 2 and lines[0].startswith("idapbc: error: no IDA-PBC") and lines[-1].startswith("  try:")
    assert "(sqrt c2 - sqrt c1)(c4 sqrt c2 - c5 sqrt c1) > 0" in err
    assert err.count("Phi(z) is constant along w") == 2  # both roots, each with its reason
    assert summary["feasible"] is False and not any(r["feasible"] for r in summary["roots"])


def test_refusals_are_one_line(tmp_path, capsys):
    src = model_only(tmp_path, "a.toml", c1=2.0, c2=4.0)
    rc, _, err = run_json(capsys, ["design", str(src), "--method", "acosta2005"])
    assert rc == 2 and "depends on the actuated q2" in err and len(err.strip().splitlines()) == 1
    rc, _, err = run_json(capsys, ["design", str(ACROBOT_TOML)])
    assert rc == 2 and "already has a [design]" in err
    rc, _, err = run_json(capsys, ["design", str(src), "--qe", "0.5,0"])
    assert rc == 2 and "cannot be an equilibrium" in err


def test_design_help_imports_no_numerics():
    import os
    import subprocess
    import sys

    code = ("import sys\nfrom idapbc.cli import main\nrc = main(['design', '--help'])\n"
            "print('MODULES', sorted(m for m in ('jax', 'sympy', 'matplotlib') if m in sys.modules))\n")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0 and "--gain" in r.stdout and "MODULES []" in r.stdout, r.stderr
