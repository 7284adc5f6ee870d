"""Issue 10 through the CLI: verdicts in simulate, the global Vd analysis in verify, the
robustness command and verdict tallies in sweeps (the issue's Done-when commands)."""

import json
import math
import os

import numpy as np
import pytest
import sympy as sp

import cli_helpers
from idapbc.cli import main

PI4 = "0.7853981633974483"


def run(capsys, *argv):
    return cli_helpers.run(capsys, argv)


def run_json(capsys, *argv):
    return cli_helpers.run_json(capsys, [*argv, "--json"])


def running_rise(S):
    S = np.asarray(S, float)
    return float(np.max(S - np.minimum.accumulate(S)))


# --------------------------------------------------------------------------- simulate


def test_simulate_disk_ida_pbc_with_friction_diverges(capsys):
    """Friction 0.01 (above the critical 0.0075) destroys the classical loop: the verdict says
    so although the solver finished; text states the verdict first and flags the certificate."""
    argv = ("simulate", "disk-on-disk", "--controller", "ida-pbc", "--friction", "0.01", "--t1", "100")
    data = run_json(capsys, *argv)
    assert data["solver_status"] == "success" and "status" not in data
    assert data["verdict"] == data["outcome"]["verdict"] == "diverging"
    for key in ("final_error", "time_to_converge", "storage_max_increase"):
        assert key in data["outcome"]
    S = np.array(data["storage"])
    assert data["storage_name"] == "Hd" and data["Hd"] == data["storage"]  # deprecated alias kept
    assert S[-1] > 1e3 * S[0]  # the storage grew by orders of magnitude
    assert data["outcome"]["storage_max_increase"] == pytest.approx(running_rise(S), rel=1e-9)
    cert = data["certificate"]
    assert cert["certificate_holds"] is False and cert["message"].startswith("certificate violated from t =")
    assert any("no sign" in n for n in cert["notes"])
    # Without --strict a finished solve exits 0 (the verdict is in the output; the JSON run
    # above); --strict makes a verdict other than converged exit 4.
    code, out, _ = run(capsys, *argv, "--strict")
    assert code == 4
    lines = out.splitlines()
    assert lines[0].split(": ")[1] == "diverging" and lines[1].startswith("  solver: success")
    assert any("certificate violated from t =" in ln and "storage rose by" in ln for ln in lines)


def test_simulate_disk_adaptive_friction_does_not_diverge(capsys):
    """Prop. 1 with the same friction: converged or not_settled (with the horizon needed),
    and its storage H_z never rises (certificate holds)."""
    data = run_json(capsys, "simulate", "disk-on-disk", "--controller", "adaptive-friction", "--friction", "0.01",
                    "--t1", "100")
    out = data["outcome"]
    assert out["verdict"] in ("converged", "not_settled"), out
    if out["verdict"] == "not_settled":
        assert out["horizon_needed"] > 100 and out["slowest_time_constant"] > 0
    assert data["storage_name"] == "H_z" and "Hd" not in data
    S = np.array(data["storage"])
    assert running_rise(S) <= 1e-6 * np.abs(S).max()
    assert data["certificate"]["certificate_holds"] is True


@pytest.mark.slow
def test_simulate_acrobot_gamma20_settles_elsewhere(capsys):
    data = run_json(capsys, "simulate", "acrobot", "--controller", "adaptive-friction", "--friction", "2",
                    "--gamma", "20", "--t1", "60")
    out = data["outcome"]
    assert data["solver_status"] == "success" and data["verdict"] == out["verdict"] == "settled_elsewhere"
    assert np.allclose(np.abs(out["point"]), [5.955, 9.601], atol=0.01)
    assert out["critical_kind"] == "minimum" and out["Vd_minus_Vd_qe"] < 0
    assert min(out["hessian_eigenvalues"]) > 0


def test_simulate_prop3_flags_the_storage_increase(capsys):
    """Prop. 3 from (pi/4, -pi/4): H_z rises (the claimed dissipation is positive where Psi4 is
    indefinite); the JSON carries the monitor and flags it."""
    data = run_json(capsys, "simulate", "disk-on-disk", "--controller", "adaptive-potential-st", "--x0",
                    f"{PI4},-{PI4},0,0")
    cert = data["certificate"]
    assert data["storage_name"] == "H_z"
    for key in ("dHdt_measured_max", "dHdt_claimed_max", "claim_mismatch", "R_sym_min_eigenvalue", "R_blocks"):
        assert key in cert
    assert cert["certificate_holds"] is False and cert["violated_from"] is not None
    assert cert["message"].startswith("certificate violated from t =")
    rise = running_rise(data["storage"])
    assert rise > 0.1 * (max(data["storage"]) - min(data["storage"]))
    assert cert["storage_max_rise"] == pytest.approx(rise, rel=1e-6)
    assert cert["dHdt_measured_max"] > 0 and cert["claim_mismatch"] < 1e-6  # the claim itself is positive
    assert data["outcome"]["storage_max_increase"] == pytest.approx(rise, rel=1e-6)


# --------------------------------------------------------------------------- verify


def _independent_vd(design):
    """Vd, grad, Hessian at nominal values, differentiated here with SymPy."""
    q = list(design.system.q)
    Vd = design.numeric(design.Vd)
    grad = [sp.diff(Vd, v) for v in q]
    hess = [[sp.diff(g, v) for v in q] for g in grad]
    return (sp.lambdify(q, Vd, "numpy"), sp.lambdify(q, grad, "numpy"), sp.lambdify(q, hess, "numpy"))


def test_verify_acrobot_lists_the_lower_minimum_and_warns(capsys):
    """The Done-when of issue 10 (with 256 Sobol starts plus the 17 x 17 grid, to stay cheap;
    the default 1024 in the slow test below)."""
    from idapbc.runs import zoo

    data = run_json(capsys, "verify", "acrobot", "--starts", "256")
    va = data["vd_analysis"]
    lower = [p for p in va["lower_minima"] if np.allclose(p["q"], [-5.955, 9.601], atol=0.01)]
    assert len(lower) == 1 and data["warnings"]
    f, g, h = _independent_vd(zoo.get("acrobot").design())
    qm = lower[0]["q"]
    assert np.linalg.norm(g(*qm)) < 1e-6 and np.linalg.eigvalsh(np.array(h(*qm), float)).min() > 0
    assert f(*qm) - f(0.0, 0.0) == pytest.approx(lower[0]["Vd_minus_Vd_qe"], rel=1e-9) and f(*qm) < f(0.0, 0.0)
    check = next(c for c in data["checks"] if c["name"] == "Vd strict minimum at q_e")
    assert check["passed"] and "ONLY A LOCAL MINIMUM" in check["detail"]


@pytest.mark.slow
def test_verify_acrobot_text_says_the_minimum_is_only_local(capsys):
    code, out, _ = run(capsys, "verify", "acrobot")
    line = next(ln for ln in out.splitlines() if "Vd strict minimum at q_e" in ln)
    assert code == 0 and "ONLY A LOCAL MINIMUM" in line and "-5.9551, 9.6012" in line
    assert "WARNING: another minimum of Vd" in out


def test_verify_disk_box_options(capsys):
    """--box-scale scales the documented default box, --box sets one coordinate's interval;
    every reported critical point is one (independent SymPy gradient)."""
    from idapbc.runs import zoo

    data = run_json(capsys, "verify", "disk-on-disk", "--starts", "64", "--box-scale", "0.5",
                    "--box", "q1=-3:3", "--samples", "20")
    va = data["vd_analysis"]
    assert va["box"][0] == [-3.0, 3.0] and va["box"][1] == pytest.approx([-2 * math.pi, 2 * math.pi])
    assert va["starts"] >= 64 and any(p["is_target"] for p in va["critical_points"])
    _f, g, _h = _independent_vd(zoo.get("disk-on-disk").design())
    for p in va["critical_points"]:
        assert np.linalg.norm(g(*p["q"])) < 1e-6
    code, _out, err = run(capsys, "verify", "disk-on-disk", "--box", "q9=0:1")
    assert code == 2 and "--box" in err and "q1, q2" in err and len(err.strip().splitlines()) == 1
    code, _out, err = run(capsys, "verify", "disk-on-disk", "--box", "q1=2:1")
    assert code == 2 and "LO < HI" in err


# --------------------------------------------------------------------------- robustness


def _independent_disk_field():
    """The disk-on-disk's classical IDA-PBC closed loop with friction r, assembled here from
    the model (M, V, G) and the design (Md, Vd, Kv, J2) by eqs. 8, 10, 12, 13, as a NumPy
    function f(x, r); returns it and the equilibrium (q_e, 0)."""
    from idapbc.runs import zoo

    design = zoo.get("disk-on-disk").design()
    s = design.system
    p = sp.Matrix(s.p)
    r = sp.Symbol("r_friction")
    M, G, V = design.numeric(s.M), design.numeric(s.G), design.numeric(s.V)
    Md, Kv, J2, Vd = design.numeric(design.Md), design.numeric(design.Kv), design.numeric(design.J2), \
        design.numeric(design.Vd)
    M, G, Md, Kv, J2 = (sp.Matrix(a) for a in (M, G, Md, Kv, J2))
    Minv, Mdinv = M.inv(), Md.inv()
    H = (p.T * Minv * p)[0] / 2 + V
    Hd = (p.T * Mdinv * p)[0] / 2 + Vd
    dHq = sp.Matrix([sp.diff(H, v) for v in s.q])
    dHdq = sp.Matrix([sp.diff(Hd, v) for v in s.q])
    dHdp = Mdinv * p
    u = (G.T * G).inv() * G.T * (dHq - Md * Minv * dHdq + J2 * dHdp) - Kv * G.T * dHdp
    field = sp.Matrix.vstack(Minv * p, -dHq - G * r * G.T * Minv * p + G * u)
    f = sp.lambdify([list(s.q) + list(s.p), r], list(field), "numpy")
    x_e = np.concatenate([np.asarray(design.q_e, float), np.zeros(s.n)])
    return (lambda x, rv: np.asarray(f(list(x), rv), dtype=float)), x_e


def test_robustness_critical_friction_agrees_with_independent_linearisation(capsys, tmp_path):
    from scipy.optimize import approx_fprime, brentq

    data = run_json(capsys, "robustness", "disk-on-disk", "--controller", "ida-pbc", "--param", "friction",
                    "--out", str(tmp_path))
    crit = data["critical"]
    assert data["stable_at_nominal"] and crit is not None and data["crossing"]["kind"].startswith("complex")
    assert data["confirm"]["agrees"]
    assert os.path.getsize(tmp_path / "eigenvalues.png") > 0
    assert json.load(open(tmp_path / "robustness.json"))["critical"] == crit

    f, x_e = _independent_disk_field()

    def abscissa(rv):
        A = approx_fprime(x_e, lambda x: f(x, rv), 1e-7)
        return float(np.linalg.eigvals(A).real.max())

    assert abscissa(0.001) < 0 < abscissa(0.02)
    indep = brentq(abscissa, 0.001, 0.02, xtol=1e-9)
    assert crit == pytest.approx(indep, rel=0.02)
    code, out, _ = run(capsys, "robustness", "disk-on-disk", "--param", "friction", "--range", "0:0.02",
                       "--points", "11", "--no-confirm")
    assert code == 0 and out.startswith("stability lost at friction = ")


def test_robustness_bad_input(capsys):
    code, _out, err = run(capsys, "robustness", "disk-on-disk", "--param", "nope")
    assert code == 2 and "nope" in err and "friction" in err
    code, _out, err = run(capsys, "robustness", "disk-on-disk", "--param", "friction", "--range", "1:0")
    assert code == 2 and "--range" in err


# --------------------------------------------------------------------------- sweep


def test_sweep_tallies_verdicts(tmp_path, capsys):
    """Friction 0, 0.005 (below the critical 0.0075) and 0.01, 0.015, 0.02 (above): the chunk
    arrays hold one verdict per sample, the summary tallies them, and exactly the samples above
    the critical friction diverge."""
    from idapbc.analysis.outcome import VERDICTS

    out = str(tmp_path / "fr")
    code = main(["sweep", "disk-on-disk", "--controller", "ida-pbc", "--param", "friction=0:0.02", "--grid",
                 "--n", "5", "--t1", "100", "--chunk-size", "3", "--no-progress", "--no-cache", "--out", out])
    text = capsys.readouterr().out
    assert code == 0
    summary = json.load(open(os.path.join(out, "summary.json")))
    with np.load(os.path.join(out, "results.npz")) as z:
        verdicts = [VERDICTS[i] for i in z["verdict"]]
        friction = z["swept_friction"]
    assert sum(summary["verdicts"].values()) == 5
    assert summary["verdicts"] == {v: verdicts.count(v) for v in set(verdicts)}
    for fr, v in zip(friction, verdicts):
        assert (v == "diverging") == (fr > 0.0075), (fr, v)
    assert "verdicts: " in text and f"diverging {summary['verdicts']['diverging']}" in text
    with np.load(os.path.join(out, "chunks", sorted(os.listdir(os.path.join(out, "chunks")))[0])) as z:
        assert z["verdict"].shape == z["sample"].shape


def test_plot_sweep_colours_basin_maps_by_verdict(tmp_path, monkeypatch):
    """With verdicts in the results, plot_sweep's basin map is the verdict map of every sample."""
    import idapbc.runs.sweep_report as sw
    from idapbc.analysis.outcome import VERDICTS
    from idapbc.runs.scenario import Scenario
    from idapbc.runs.sweep_spec import SweepSpec, parse_range

    spec = SweepSpec(Scenario("acrobot"), n=9, grid=True,
                     x0_ranges=(parse_range("q1=-1:1", "x"), parse_range("q2=-1:1", "x")))
    vals = spec.sample()
    codes = np.array([VERDICTS.index(v) for v in ["converged"] * 5 + ["diverging"] * 3 + ["settled_elsewhere"]])
    results = {"swept_q1": vals["q1"], "swept_q2": vals["q2"], "verdict": codes, "metric_converged": codes == 0}
    seen = {}
    real = sw.plot_verdict_map

    def spy(x, y, c, path, **kw):
        seen["codes"] = np.asarray(c)
        return real(x, y, c, path, **kw)

    monkeypatch.setattr(sw, "plot_verdict_map", spy)
    files = sw.plot_sweep(str(tmp_path), results, spec, None)
    assert str(tmp_path / "basin_q1_q2.png") in files and os.path.getsize(tmp_path / "basin_q1_q2.png") > 0
    np.testing.assert_array_equal(seen["codes"], codes)


@pytest.mark.slow
def test_basin_sweep_colours_by_verdict(tmp_path, capsys):
    out = str(tmp_path / "basin")
    code = main(["sweep", "acrobot", "--controller", "ida-pbc", "--x0-range", "q1=-0.3:0.3", "--x0-range",
                 "q2=-0.3:0.3", "--grid", "--n", "4", "--t1", "3", "--samples", "31", "--no-progress",
                 "--no-cache", "--out", out, "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert code == 0 and sum(summary["verdicts"].values()) == 4
    assert os.path.getsize(os.path.join(out, "basin_q1_q2.png")) > 0
