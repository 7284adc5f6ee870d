"""``idapbc design`` next steps: the written [simulation], the at-rest warning of ``simulate``, the
Phi families (``--potential``), ``synthesise()`` with the command's defaults, MJCF input and the
multi-line refusal, ``verify``'s note on an MJCF, the docs' Sphinx roles, and the zoo and estimation
figures (units, one quantity per axis, legends off the data)."""

import contextlib
import io
import json
import os
import re
import tomllib
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import idapbc
from cli_helpers import model_only
from idapbc.cli import main

idapbc.configure()

ROOT = Path(__file__).resolve().parents[1]

#: A two-link arm in MJCF with a long lower link (c1 < c2): a constant-Md design exists.
LONG_ARM_XML = """<mujoco model="long-arm">
  <default><joint damping=".05"/><geom type="capsule" mass="1"/></default>
  <option timestep="0.01" integrator="RK4"><flag constraint="disable"/></option>
  <worldbody>
    <body name="upper_arm" pos="0 0 2">
      <joint name="shoulder" type="hinge" axis="0 1 0"/>
      <geom name="upper_arm" fromto="0 0 0 0 0 1" size="0.05"/>
      <body name="lower_arm" pos="0 0 1">
        <joint name="elbow" type="hinge" axis="0 1 0"/>
        <geom name="lower_arm" fromto="0 0 0 0 0 3" size="0.049"/>
      </body>
    </body>
  </worldbody>
  <actuator><motor name="elbow" joint="elbow" gear="2" ctrllimited="true" ctrlrange="-1 1"/></actuator>
</mujoco>
"""


def run_cli(argv):
    """(exit status, stdout, stderr) of one command."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def designed(tmp_path_factory):
    """An Acrobot with c1 = 2, c2 = 4 designed by the CLI: (summary, written file, its model-only source)."""
    tmp = tmp_path_factory.mktemp("next-steps")
    src = model_only(tmp, "arm.toml", c1=2.0, c2=4.0)
    out = tmp / "designed.toml"
    rc, stdout, _ = run_cli(["design", str(src), "--out", str(out), "--json"])
    assert rc == 0
    return json.loads(stdout), out, src


# ---------------------------------------------------------------- A1: the written [simulation]

@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_designed_file_has_a_simulation_table_with_its_reasons(designed):
    summary, out, _ = designed
    text = out.read_text()
    sim = tomllib.loads(text)["simulation"]
    q_e = summary["q_e"]
    assert sim["x0"][0] > q_e[0] and sim["x0"][1:] == [q_e[1], 0.0, 0.0]  # displaced on q1, at rest
    assert sim["x0"] == summary["simulation"]["x0"] and sim["t1"] == summary["simulation"]["t1"]
    # ten time constants of the slowest linearised mode, rounded up to 5 s
    assert sim["t1"] >= 10.0 / summary["decay_rate"] and sim["t1"] % 5 == 0
    head = text[:text.index("[simulation]")].rstrip().splitlines()
    comment = " ".join(line[2:] for line in head[-8:] if line.startswith("# "))
    assert "Chosen by `idapbc design`" in comment and "time constants" in comment
    assert "critical value of Vd" in comment  # why the start is inside the region the loop cannot leave


def test_designed_file_converges_from_its_own_start_within_its_own_horizon(designed):
    _, out, _ = designed
    rc, stdout, err = run_cli(["simulate", str(out), "--json"])
    res = json.loads(stdout)
    assert rc == 0 and res["outcome"]["verdict"] == "converged", res["outcome"]
    assert res["outcome"]["time_to_converge"] > 0  # not "converged from t = 0"
    assert res["outcome"]["time_to_converge"] < 0.9 * res["scenario"]["t1"]  # settled well before t1
    assert "idapbc: warning" not in err


def test_an_existing_simulation_table_is_kept(tmp_path):
    src = model_only(tmp_path, "a.toml", c1=2.0, c2=4.0)
    src.write_text(src.read_text() + "\n[simulation]\nx0 = [0.2, 0, 0, 0]\nt1 = 12.0\n")
    rc, stdout, _ = run_cli(["design", str(src), "--json"])
    summary = json.loads(stdout)
    assert rc == 0 and summary["simulation"]["x0_rule"] == "kept from the model file"
    sim = tomllib.loads(summary["model_file"])["simulation"]
    assert sim == {"x0": [0.2, 0, 0, 0], "t1": 12.0}


# ---------------------------------------------------------------- A2: simulate warns at rest at q_e

def test_warning_helper():
    from idapbc.cli.simulate import warn_at_rest_at_target

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert warn_at_rest_at_target((0.0, 0.0, 0.0, 0.0), (0.0, 0.0))
        assert not warn_at_rest_at_target((0.0, 0.0, 0.1, 0.0), (0.0, 0.0))  # moving
        assert not warn_at_rest_at_target((0.3, 0.0, 0.0, 0.0), (0.0, 0.0))  # elsewhere
    lines = err.getvalue().splitlines()
    assert len(lines) == 1 and lines[0].startswith("idapbc: warning:") and "--x0" in lines[0]


def test_simulate_warns_when_x0_is_q_e_at_rest(designed):
    _, out, _ = designed
    rc, stdout, err = run_cli(["simulate", str(out), "--x0", "0,0,0,0", "--t1", "1"])
    warnings = [line for line in err.splitlines() if line.startswith("idapbc: warning:")]
    assert rc == 0 and len(warnings) == 1 and "--x0" in warnings[0] and "converged from t = 0" in warnings[0]
    assert "converged" in stdout


# ---------------------------------------------------------------- A3: --potential

@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_swing_up_family_is_the_papers_and_swings_up(tmp_path):
    src = model_only(tmp_path, "paper.toml")  # the paper's own arm
    out = tmp_path / "swing.toml"
    rc, stdout, _ = run_cli(["design", str(src), "--potential", "swing-up", "--json", "--out", str(out)])
    s = json.loads(stdout)
    assert rc == 0 and s["numeric_check_passed"] and s["potential"] == "swing-up"
    k0, ku, k_min = s["parameters"]["k0"], s["parameters"]["ku"], s["constants"]["k_z_min"]
    assert "k_z" not in s["parameters"] and k0 < 0 < ku
    assert ku - k0 == pytest.approx(2 * k_min) and ku / (ku - k0) == pytest.approx(10 / 360)  # the paper's ratio
    assert "k0*cos(" in s["Vd"] and "ku*(" in s["Vd"] and "paper" in s["rules"]["k0"]
    # from hanging at rest to the upright (the quadratic family does not: docs/tutorials/own-system.md)
    rc, stdout, _ = run_cli(["simulate", str(out), "--x0", f"{np.pi},0,0,0", "--t1", "40", "--json"])
    assert rc == 0 and json.loads(stdout)["outcome"]["verdict"] == "converged"


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_swing_up_gains_from_flags_and_their_bound(tmp_path):
    src = model_only(tmp_path, "paper.toml")
    rc, stdout, _ = run_cli(["design", str(src), "--potential", "swing-up", "--gain", "k0=-350",
                             "--gain", "ku=10", "--gain", "kv=12", "--json"])
    s = json.loads(stdout)
    assert rc == 0 and (s["parameters"]["k0"], s["parameters"]["ku"], s["parameters"]["kv"]) == (-350, 10, 12)
    assert s["rules"]["k0"] == "user (--gain)"
    rc, _, err = run_cli(["design", str(src), "--potential", "swing-up", "--gain", "k0=-1", "--gain", "ku=1"])
    assert rc == 2 and "no strict minimum" in err and len(err.strip().splitlines()) == 1
    rc, _, err = run_cli(["design", str(src), "--potential", "swing-up", "--gain", "k_z=3"])
    assert rc == 2 and "another Phi family" in err


def test_unknown_family_is_a_one_line_refusal_listing_the_families(tmp_path):
    src = model_only(tmp_path, "a.toml", c1=2.0, c2=4.0)
    rc, _, err = run_cli(["design", str(src), "--potential", "cubic"])
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert "unknown family 'cubic'" in err and "quadratic" in err and "swing-up" in err


def test_the_cli_families_are_the_synthesis_families():
    from idapbc.cli.design import POTENTIAL_GAINS
    from idapbc.design.synthesis import POTENTIAL_GAINS as SYNTH
    from idapbc.design.synthesis import POTENTIALS

    assert POTENTIAL_GAINS == SYNTH and set(POTENTIALS) == set(SYNTH)


def test_design_help_documents_the_families(capsys):
    assert main(["design", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--potential" in text and "swing-up" in text and "k0 cos(z - z_e)" in text and "k0, ku" in text


# ---------------------------------------------------------------- A4: synthesise() == idapbc design

def test_synthesise_has_the_commands_defaults(designed):
    import inspect

    from idapbc.design.modelfile import load_model
    from idapbc.design.synthesis import synthesise

    summary, _, src = designed
    design = synthesise(load_model(str(src)).system)
    assert design.values() == summary["parameters"]  # kv tuned as the command tunes it, not 1.0
    assert str(design.Vd) == summary["Vd"]
    doc = inspect.getdoc(synthesise)
    for name in inspect.signature(synthesise).parameters:
        assert f"{name}:" in doc, f"synthesise's docstring does not describe {name!r}"


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_synthesise_swing_up_matches_the_command(tmp_path):
    from idapbc.design.modelfile import load_model
    from idapbc.design.synthesis import synthesise

    src = model_only(tmp_path, "paper.toml")
    rc, stdout, _ = run_cli(["design", str(src), "--potential", "swing-up", "--json"])
    assert rc == 0
    design = synthesise(load_model(str(src)).system, potential="swing-up")
    assert design.values() == json.loads(stdout)["parameters"]


# ---------------------------------------------------------------- A5: MJCF input, refusal, verify's note

def _dm_control_acrobot() -> str:
    pytest.importorskip("mujoco")
    dm_control = pytest.importorskip("dm_control")
    return os.path.join(os.path.dirname(dm_control.__file__), "suite", "acrobot.xml")


def test_dm_control_refusal_is_a_headline_and_one_reason_per_line():
    rc, _, err = run_cli(["design", _dm_control_acrobot()])
    lines = err.rstrip("\n").splitlines()
    assert rc == 2 and "not valid TOML" not in err
    assert lines[0].startswith("idapbc: error: no IDA-PBC for ") and len(lines[0]) < 160
    assert all(line.startswith("  ") for line in lines[1:]) and len(lines) >= 5
    body = [line.strip() for line in lines[1:]]
    assert sum(line.startswith("constant Md, root md11 = ") for line in body) == 2
    assert sum("Phi(z) is constant along w" in line for line in body) == 2  # each root's own reason
    assert any("(sqrt c2 - sqrt c1)(c4 sqrt c2 - c5 sqrt c1) > 0; here the factors are" in line for line in body)
    assert any(line.startswith("Md(q) (acosta2005): ") and "unactuated coordinate" in line for line in body)
    assert body[-1].startswith("try: ") and "c1 < c2" in body[-1]


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_design_accepts_an_mjcf_and_writes_a_model_file(tmp_path):
    pytest.importorskip("mujoco")
    xml = tmp_path / "long-arm.xml"
    xml.write_text(LONG_ARM_XML)
    out = tmp_path / "long-arm.toml"
    rc, stdout, _ = run_cli(["design", str(xml), "--out", str(out), "--json"])
    s = json.loads(stdout)
    assert rc == 0 and s["feasible"] and s["numeric_check_passed"] and "Acrobot form" in s["mjcf"]
    data = tomllib.loads(out.read_text())
    assert data["system"]["coordinates"] == ["shoulder", "elbow"] and "simulation" in data
    assert "--joint-friction 0.05,0.05" in out.read_text()  # the MJCF's damping, named
    rc, stdout, _ = run_cli(["verify", str(out), "--json", "--samples", "16", "--no-vd-analysis"])
    assert rc == 0 and json.loads(stdout)["passed"]


def test_verify_of_an_mjcf_says_which_design_it_applied_and_why():
    path = _dm_control_acrobot()
    rc, stdout, _ = run_cli(["verify", path, "--samples", "16", "--no-vd-analysis"])
    head = stdout.splitlines()[:2]
    assert head[0].startswith("design: Acrobot IDA-PBC") and "§6.2 gains" in head[0] and "kv = 12" in head[0]
    assert "fitted to the MJCF" in head[0] and f"idapbc design {path}" in head[1]


# ---------------------------------------------------------------- B: the docs render Sphinx roles

ROLE = re.compile(r":(attr|meth|class|func):")


def test_hook_renders_roles_as_optional_cross_references():
    import importlib.util

    spec = importlib.util.spec_from_file_location("sphinx_roles", ROOT / "docs" / "hooks" / "sphinx_roles.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.render_roles("see :class:<code>~idapbc.a.B</code> and :func:<code>f</code>.")
    assert out == ('see <autoref identifier="idapbc.a.B" optional><code>B</code></autoref> and '
                   '<autoref identifier="f" optional><code>f</code></autoref>.')


def test_docs_build_strict_without_raw_roles(tmp_path):
    import subprocess
    import sys

    pytest.importorskip("mkdocstrings")
    site = tmp_path / "site"
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q", "-d", str(site)], cwd=ROOT,
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    api = (site / "api" / "index.html").read_text()
    assert not ROLE.search(api), ROLE.search(api)
    assert "idapbc.design.synthesis.synthesise" in api and not (site / "hooks").exists()


def test_readme_development_section_says_how_to_build_docs_and_run_everything():
    text = (ROOT / "README.md").read_text()
    dev = text[text.rindex("## Development"):]
    for needle in ('python -m pip install ".[docs]" && python -m mkdocs serve', "mkdocs build --strict",
                   "bash .ci/run", "python -m pytest -q", "ruff check"):
        assert needle in dev, needle


# ---------------------------------------------------------------- C: figures fit for a paper

def _fake_runs():
    """Two runs of the cart-pole (an angle and a length), shaped as ``zoo.system_runs`` returns them."""
    from idapbc.model.systems.cart_pole import cart_pole

    s = cart_pole()
    t = np.linspace(0, 5, 50)
    decay = np.exp(-t)[:, None]
    runs = []
    for key, ctrl, fr, role, storage in (("ida-pbc", "ida-pbc", 0.0, "nominal", "Hd"),
                                         ("prop1-friction", "adaptive-friction-ce", 0.5, "adaptive", "H_z")):
        sol = SimpleNamespace(t=t, q=0.5 * decay * [1, -1], p=decay * [0.1, 0.2], u=decay * [3.0], Hd=decay[:, 0],
                              storage_name=storage)
        m = dict(key=key, controller=ctrl, friction=fr, role=role, verdict="converged", final_error=1e-6,
                 x0=[0.5, 0, 0, 0], t1=5.0, label=key)
        runs.append({"metrics": m, "solution": sol, "system": s, "q_e": (0.0, 0.0)})
    return runs


def _visible(fig):
    return [ax for ax in fig.axes if ax.get_visible()]


def test_zoo_figure_units_one_quantity_per_axis_and_legend_below():
    from idapbc.experiments import zoo

    fig = zoo.draw("cart-pole", _fake_runs())
    labels = [ax.get_ylabel() for ax in _visible(fig)]
    assert labels == ["$q_{1}$ [rad]", "$p_{1}$ [kg m$^2$/s]", "$q_{2}$ [m]", "$p_{2}$ [kg m/s]", "$u_{1}$ [N]",
                      "$H_d$ [J]", "$H_z$ [J]"]  # row by row: each q_i beside its p_i
    assert all(not ax.get_legend() for ax in fig.axes) and len(fig.legends) == 1  # one legend, off the axes
    entries = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("$r$ = 0.5 N s/m" in e for e in entries) and any("no friction" in e for e in entries)
    assert "H_d or H_z" not in " ".join(labels + entries)
    # each storage panel holds its own storage only
    hd, hz = _visible(fig)[-2:]
    assert len(hd.get_lines()) == 1 and len(hz.get_lines()) == 1


def test_estimation_figure_units_and_mathtext(tmp_path, monkeypatch):
    import idapbc.analysis.plotting as plotting
    from idapbc.design.acrobot import acrobot_design
    from idapbc.experiments import estimation_figures as estimation

    t = np.linspace(0, 1, 20)
    curves = [("drem (CE)", t, 2 * (1 - np.exp(-t)), t, "Delta"),
              ("gradient (CE)", t, 1 - np.exp(-t), t ** 2, "det(Phi_f^T Phi_f)")]
    symbol, unit = estimation._estimate_axis(acrobot_design(), "adaptive-friction", "friction")
    assert (symbol, unit) == (r"$\hat r$", "N m s/rad")
    files = estimation._figure("acrobot", curves, 2.0, str(tmp_path / "estimation_acrobot"), symbol=symbol, unit=unit)
    assert [os.path.basename(f) for f in files] == ["estimation_acrobot.png", "estimation_acrobot.pdf"]
    assert all(os.path.exists(f) for f in files)

    drawn = []
    monkeypatch.setattr(plotting, "save_figure", lambda fig, path: drawn.append(fig) or path)
    estimation._figure("acrobot", curves, 2.0, str(tmp_path / "again"), symbol=symbol, unit=unit)
    fig = drawn[0]
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert len(labels) == 3  # the estimate, then one panel per kind of excitation
    assert labels[0] == r"$\hat r$ [N m s/rad]"
    assert labels[1] == r"DREM $|\Delta|$ [s]" and labels[2].endswith("[1]")
    assert all(not ax.get_legend() for ax in fig.axes) and len(fig.legends) == 1


def test_math_labels():
    from idapbc.analysis.plotting import math_label, storage_label

    assert [math_label(n) for n in ("q1", "r_hat", "theta", "p_theta", "x", "p_x", "theta_hat")] == [
        "$q_{1}$", "$\\hat{r}$", "$\\theta$", "$p_{\\theta}$", "$x$", "$p_{x}$", "$\\hat{\\theta}$"]
    assert storage_label("Hd (eq. 4)") == "$H_d$" and storage_label("H_z") == "$H_z$"
