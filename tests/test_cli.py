"""Command-line interface: JSON contracts, files, and one-line errors."""

import json

import numpy as np
import pytest

from idapbc.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_verify_acrobot_json(capsys):
    code, out, _ = run(capsys, "verify", "acrobot", "--json")
    assert code == 0
    data = json.loads(out)
    assert data["passed"] is True
    for name in ("m1", "mu", "b1", "b2", "b3", "b4"):
        assert name in data["constants"]
    assert round(data["constants"]["m1"], 4) == 0.3386 and round(data["constants"]["mu"], 4) == -0.6019
    for name in ("kinetic-energy matching", "potential-energy matching"):
        assert data["residuals"][name]["symbolic"] == "0 (exact)"
    assert "sin" in data["control_law"]["u_es"]


def test_verify_disk_json_and_text(capsys):
    code, out, _ = run(capsys, "verify", "disk-on-disk", "--json")
    assert code == 0
    data = json.loads(out)
    assert data["passed"] and "alpha4" in data["constants"]
    code, out, _ = run(capsys, "verify", "disk-on-disk", "--latex")
    assert code == 0 and "PASSED" in out and "LaTeX" in out


def test_simulate_acrobot_json_contract(capsys):
    code, out, _ = run(capsys, "simulate", "acrobot", "--controller", "ida-pbc", "--x0",
                       "3.141592653589793,0,0,0", "--t1", "20", "--json")
    assert code == 0
    data = json.loads(out)
    # the controller's verdict first; the solver's status under its own name
    assert list(data)[:2] == ["verdict", "solver_status"] and "status" not in data
    assert data["solver_status"] == "success" and data["verdict"] == data["outcome"]["verdict"]
    t = np.array(data["t"])
    assert t.shape == (201,) and t[0] == 0.0 and t[-1] == 20.0
    np.testing.assert_allclose(np.diff(t), 0.1, rtol=1e-12)
    x = np.array(data["x"])
    assert x.shape == (201, 4)
    assert np.linalg.norm(x[-1, :2]) < 0.05  # swung up
    hd = np.array(data["Hd"])
    assert np.all(np.diff(hd) <= 1e-7 * hd[0])
    assert np.array(data["u"]).shape == (201, 1)


def test_simulate_adaptive_friction_json(capsys):
    code, out, _ = run(capsys, "simulate", "acrobot", "--controller", "adaptive-friction", "--friction", "2",
                       "--t1", "5", "--samples", "51", "--json")
    assert code == 0
    data = json.loads(out)
    x = np.array(data["x"])
    assert x.shape == (51, 5) and data["columns"][-1] == "friction_hat"
    assert x[0, 4] == 0.0 and x[-1, 4] != 0.0
    assert data["storage_name"] == "H_z" and "Hd" not in data
    assert np.all(np.diff(data["storage"]) <= 1e-7 * abs(data["storage"][0]))


def test_simulate_disk_on_disk_adaptive_json(capsys):
    for ctrl in ("adaptive-potential", "adaptive-potential-st"):
        code, out, _ = run(capsys, "simulate", "disk-on-disk", "--controller", ctrl, "--theta-hat0", "0.02",
                           "--t1", "5", "--samples", "11", "--json")
        assert code == 0
        data = json.loads(out)
        assert np.array(data["x"]).shape == (11, 5) and data["x"][0][4] == 0.02


def test_simulate_writes_files(tmp_path, capsys):
    code, out, _ = run(capsys, "simulate", "acrobot", "--t1", "2", "--samples", "21", "--out", str(tmp_path))
    assert code == 0
    for name in ("trajectory.csv", "coordinates.png", "momenta.png", "input.png", "storage.png", "solution.json"):
        assert (tmp_path / name).stat().st_size > 0
    rows = (tmp_path / "trajectory.csv").read_text().strip().split("\n")
    assert rows[0].startswith("t,q1,q2,p1,p2,u1,H,Hd") and len(rows) == 22


@pytest.mark.parametrize("argv,needle", [
    (["--x0", "nan,0,0,0"], "--x0"),
    (["--friction", "-1"], "--friction"),
    (["--friction", "abc"], "--friction"),
    (["--x0", "1,2,3"], "--x0"),
    (["--t1", "0"], "--t1"),
    (["--samples", "1"], "--samples"),
    (["--controller", "pid"], "unknown controller"),
    (["--param", "c1=-3"], "c1"),
    (["--param", "zz=1"], "zz"),
    (["--controller", "ida-pbc", "--gamma", "2"], "gamma"),
    (["--controller", "adaptive-friction", "--gamma", "-1"], "gamma"),
    (["--solver", "rk4"], "solver"),
])
def test_simulate_errors_are_one_line(capsys, argv, needle):
    code, out, err = run(capsys, "simulate", "acrobot", "--t1", "1", *argv)
    assert code == 2
    lines = err.strip().split("\n")
    assert len(lines) == 1 and lines[0].startswith("idapbc: error:") and needle in lines[0]
    assert "Traceback" not in err


def test_unknown_system(capsys):
    code, _, err = run(capsys, "verify", "frobnicator")
    assert code == 2 and "unknown system" in err


# --------------------------------------------------------------------------- options: documented and honoured

def _subprocess_modules(argv):
    """Exit code, stderr and which heavy modules a CLI call imported (in a fresh process)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    code = (f"import sys\nfrom idapbc.cli import main\nrc = main({argv!r})\n"
            "print('MODULES', sorted(m for m in ('jax', 'sympy', 'matplotlib') if m in sys.modules))\n"
            "sys.exit(rc)\n")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    line = [x for x in r.stdout.splitlines() if x.startswith("MODULES")][-1]
    return r.returncode, r.stdout, r.stderr, line


@pytest.mark.parametrize("argv,code", [
    (["--help"], 0), (["--version"], 0), (["simulate", "--help"], 0), (["sweep", "--help"], 0),
    (["simulate", "acrobot", "--t1", "abc"], 2), (["frobnicate"], 2), ([], 2),
])
def test_help_version_and_argument_errors_import_no_numerics(argv, code):
    rc, out, err, modules = _subprocess_modules(argv)
    assert rc == code, err
    assert modules == "MODULES []", (argv, modules)
    if code == 2:  # one short line with a hint, not the usage block
        lines = err.strip().split("\n")
        assert len(lines) == 1 and lines[0].startswith("idapbc: error:") and "--help" in lines[0], err
    if argv == ["--version"]:
        import idapbc

        assert idapbc.__version__ in out


def test_error_messages_keep_every_line():
    from idapbc.cli.options import format_error
    from idapbc.errors import SimulationInputError

    msg = format_error(SimulationInputError("x0: first line\n  second line\nthird"))
    assert msg == "--x0: first line second line third"
    assert format_error(SimulationInputError("friction/joint_friction/params: bad")) == \
        "--friction/--joint-friction/--param: bad"
    assert format_error(SimulationInputError("gains.gamma: bad")) == "--gamma: bad"
    assert format_error(SimulationInputError("controller 'x' does not take a: b")).startswith("controller 'x'")


def _system_for(controller):
    from idapbc.core import registry

    return next(name for name, e in registry.systems().items() if controller in e.controllers)


def _base_args(option):
    """Arguments under which ``option`` applies (a controller taking the gain, states for xi0)."""
    from idapbc.core import registry

    if option.flag == "--believe":  # its example believes the disk-on-disk's theta
        return ["disk-on-disk"]
    if option.flag == "--est-q-momentum":  # needs a constant M, a p-free regression and filter order >= 2
        return ["disk-on-disk", "--controller", "adaptive-potential", "--estimator", "drem", "--est-filter-order", "2"]
    if option.field and option.field.startswith("estimator"):  # an estimator drives an adaptive controller
        est = [] if option.field == "estimator" else ["--estimator", next(
            k for k, e in registry.estimators().items() if any(g.name == option.field[16:] for g in e.gains))
            if option.field.startswith("estimator_gains.") else "drem"]
        return ["acrobot", "--controller", "adaptive-friction", *est]
    if option.field and option.field.startswith("gains."):
        key = next(k for k, e in registry.controllers().items() if any(g.name == option.field[6:] for g in e.gains))
        return [_system_for(key), "--controller", key]
    if option.field == "xi0":
        return ["acrobot", "--controller", "adaptive-friction"]
    return ["acrobot"]


def test_every_simulate_option_is_documented_and_honoured(tmp_path):
    """As python-control's kwargs tests: every option has help, and changing it changes the run."""
    from idapbc.cli import build_parser
    from idapbc.cli import simulate as cmd
    from idapbc.cli.scenario_args import scenario_from_args

    parser = build_parser()
    checked = set()
    # covered elsewhere: --scenario (test_scenario), --out and --json (the tests above), --strict
    # (tests/test_cli_outcome.py), --plant (test_machine_cli: it picks who steps the plant, not a scenario field),
    # --engine (tests/test_engine_c.py: it picks the integrator, and results agree to rounding)
    elsewhere = {"--scenario", "--out", "--json", "--strict", "--plant", "--engine"}
    for opt in cmd.options():
        assert opt.help.strip(), opt.flag
        if opt.flag in elsewhere:
            continue
        assert opt.field and opt.example, f"{opt.flag} is neither a scenario field nor tested elsewhere"
        base = ["simulate", *_base_args(opt)]
        if opt.flag == "--controller":
            base = ["simulate", "acrobot"]
        a = scenario_from_args(parser.parse_args(base)).realise().scenario
        b = scenario_from_args(parser.parse_args(base + [opt.flag, *opt.example])).realise().scenario
        assert a != b, f"{opt.flag} {opt.example} did not change the realised scenario"
        changed = {k for k, v in b.to_dict().items() if a.to_dict().get(k) != v}
        assert opt.field.split(".")[0] in changed, (opt.flag, changed)
        checked.add(opt.flag)
    assert {"--gamma", "--psi1", "--psi2", "--believe", "--rtol", "--x0", "--param"} <= checked


def test_every_sweep_option_is_documented_and_honoured():
    from idapbc.cli import build_parser
    from idapbc.cli import sweep as cmd

    parser = build_parser()
    base = ["sweep", "acrobot", "--out", "unused", "--x0-range", "q1=-1:1"]
    spec, _ = cmd.build_spec(parser.parse_args(base))
    shared = {o.flag for o in cmd.system_options(sweep=False)}
    elsewhere = {"--out", "--resume", "--no-progress", "--no-plots", "--no-cache", "--json", "--grid", "--param",
                 "--engine"}
    for opt in cmd.options():
        assert opt.help.strip(), opt.flag
        if opt.flag in shared or opt.flag in elsewhere:
            continue  # the scenario options are checked with simulate; the others by the sweep tests
        assert opt.example, opt.flag
        other, _ = cmd.build_spec(parser.parse_args(base + [opt.flag, *opt.example]))
        assert other.to_dict()[opt.field] != spec.to_dict()[opt.field], opt.flag
    grid, _ = cmd.build_spec(parser.parse_args(base + ["--grid"]))
    assert grid.grid and not spec.grid
    swept, _ = cmd.build_spec(parser.parse_args(base + ["--param", "friction=0:1"]))
    assert swept.params and not spec.params


def test_help_shows_defaults(capsys):
    from idapbc.core import defaults as D

    assert main(["simulate", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for needle in (f"(default: {D.RTOL})", f"(default: {D.SAMPLES})", "(default: ida-pbc)", "(default: 1.0)"):
        assert needle in text, needle
    assert main(["reproduce", "--help"]) == 0
    assert "(default: results)" in " ".join(capsys.readouterr().out.split())
