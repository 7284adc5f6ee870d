"""idapbc sweep: specs and sampling, outputs, resume after SIGKILL, refused resumes."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from idapbc import Plant
from idapbc.cli import main
from idapbc.errors import SweepError
from idapbc.runs import zoo
from idapbc.runs.scenario import Scenario
from idapbc.runs.sweep_spec import SweepSpec, parse_range
from idapbc.runs.sweep_store import prepare_directory

BASE = ["sweep", "acrobot", "--controller", "ida-pbc", "--t1", "5", "--no-progress", "--no-cache"]


def test_parse_range():
    assert parse_range("friction=0:4", "--param").swept
    r = parse_range("c1=2.5", "--param")
    assert (r.name, r.lo, r.hi, r.swept) == ("c1", 2.5, 2.5, False)
    for bad in ("friction", "friction=a:b", "friction=3:1", "friction=0:1:2", "=1"):
        with pytest.raises(SweepError):
            parse_range(bad, "--param")


def test_sampling_is_seeded_and_grids_are_full():
    spec = SweepSpec(Scenario("acrobot"), n=50, seed=3, params=(parse_range("friction=0:4", "p"),))
    a, b = spec.sample()["friction"], spec.sample()["friction"]
    np.testing.assert_array_equal(a, b)
    assert a.min() >= 0 and a.max() <= 4 and a.size == 50
    other = SweepSpec(Scenario("acrobot"), n=50, seed=4, params=(parse_range("friction=0:4", "p"),))
    assert not np.array_equal(a, other.sample()["friction"])
    grid = SweepSpec(Scenario("acrobot"), n=30, grid=True, chunk_size=7,
                     x0_ranges=(parse_range("q1=-1:1", "x"), parse_range("q2=-2:2", "x")))
    vals = grid.sample()
    assert grid.total == 25 and grid.n_chunks == 4  # round(sqrt(30)) = 5 points per axis
    assert sorted(set(np.round(vals["q1"], 12))) == pytest.approx(np.linspace(-1, 1, 5))
    with pytest.raises(SweepError, match="repeated"):
        SweepSpec(Scenario("acrobot"), n=5, params=(parse_range("friction=0:1", "p"),) * 2)


def test_sweep_outputs_and_refused_resume(tmp_path, capsys):
    out = str(tmp_path / "grid")
    args = BASE + ["--x0-range", "q1=-0.6:0.6", "--x0-range", "q2=-0.4:0.4", "--param", "friction=0:2",
                   "--grid", "--n", "27", "--chunk-size", "10", "--out", out]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "success rate" in text and "settling time" in text
    summary = json.load(open(os.path.join(out, "summary.json")))
    assert summary["samples"] == 27 and summary["swept"] == ["friction", "q1", "q2"]
    assert set(summary["status_counts"]) <= {"success", "max_steps", "diverged", "nonfinite"}
    assert 0.0 <= summary["success_rate"] <= summary["integration_success_rate"] <= 1.0
    assert summary["settling_time"]["count"] > 0
    for name in ("outcome_vs_friction.png", "outcome_vs_q1.png", "basin_q1_q2.png", "results.npz"):
        assert os.path.getsize(os.path.join(out, name)) > 0
    res = np.load(os.path.join(out, "results.npz"))
    assert res["codes"].shape == (27,) and res["x0"].shape == (27, 4)
    np.testing.assert_array_equal(res["x0"][:, 0], res["swept_q1"])  # samples really start where sampled
    col = Plant.of(zoo.get("acrobot").model()).parameter_names.index("friction")
    np.testing.assert_array_equal(res["params"][:, col], res["swept_friction"])  # and the plant varies
    manifest = json.load(open(os.path.join(out, "manifest.json")))
    assert manifest["seed"] == 0 and manifest["idapbc_version"] and manifest["n_chunks"] == 3
    # a second run without --resume, and a resume with another spec, are refused with exit status 2
    assert main(args) == 2
    assert "--resume" in capsys.readouterr().err
    changed = [a if a != "friction=0:2" else "friction=0:3" for a in args] + ["--resume"]
    assert main(changed) == 2
    err = capsys.readouterr().err
    assert "cannot resume" in err and "params" in err and "friction" in err


def test_no_plots_writes_the_same_results_without_figures_or_matplotlib(tmp_path):
    """``--no-plots``: results.npz equal to a plotted sweep's, no figure files, matplotlib never imported."""
    args = ["sweep", "acrobot", "--controller", "ida-pbc", "--t1", "2", "--samples", "11", "--no-progress",
            "--param", "friction=0:2", "--n", "6", "--chunk-size", "3", "--engine", "auto"]
    code = ("import sys; from idapbc.cli import main; rc = main(sys.argv[1:]); "
            "sys.exit(rc or (3 if 'matplotlib' in sys.modules else 0))")
    runs = {}
    for name, extra in (("plain", ["--no-plots"]), ("plotted", [])):
        out = tmp_path / name
        r = subprocess.run([sys.executable, "-c", code, *args, *extra, "--out", str(out)], capture_output=True,
                           text=True, timeout=600)
        runs[name] = (r.returncode, out)
        assert r.returncode in (0, 3), r.stderr[-2000:]
    assert runs["plain"][0] == 0  # no matplotlib
    assert runs["plotted"][0] == 3  # the figures did import it: the check above can fail
    plain, plotted = runs["plain"][1], runs["plotted"][1]
    assert not [f for f in os.listdir(plain) if f.endswith((".png", ".pdf"))]
    assert json.load(open(plain / "summary.json"))["files"] == []
    assert os.path.getsize(plotted / "outcome_vs_friction.png") > 0
    a, b = np.load(plain / "results.npz"), np.load(plotted / "results.npz")
    assert set(a.files) == set(b.files)
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_resume_with_other_version_is_refused(tmp_path):
    spec = SweepSpec(Scenario("acrobot"), n=5)
    prepare_directory(str(tmp_path), spec, resume=False)
    path = tmp_path / "manifest.json"
    m = json.loads(path.read_text())
    m["idapbc_version"] = "0.0.0-other"
    path.write_text(json.dumps(m))
    with pytest.raises(SweepError, match="idapbc_version"):
        prepare_directory(str(tmp_path), spec, resume=True)


def _cli(args):
    return [sys.executable, "-m", "idapbc"] + args


def test_kill_and_resume_is_bit_identical(tmp_path):
    """SIGKILL after the first chunk file; --resume recomputes no finished chunk; results equal."""
    common = ["sweep", "acrobot", "--param", "friction=0:3", "--x0-range", "q1=2.5:3.5", "--n", "40",
              "--chunk-size", "10", "--seed", "7", "--t1", "5", "--no-progress", "--no-cache"]
    killed, clean = str(tmp_path / "killed"), str(tmp_path / "clean")
    env = dict(os.environ, IDAPBC_SWEEP_CHUNK_DELAY="3")
    proc = subprocess.Popen(_cli(common + ["--out", killed]), env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    first = os.path.join(killed, "chunks", "chunk_00000.npz")
    deadline = time.time() + 120
    while not os.path.exists(first):
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline, "no chunk file appeared"
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    chunk_dir = os.path.join(killed, "chunks")
    before = {f: (os.stat(os.path.join(chunk_dir, f)).st_ino, os.stat(os.path.join(chunk_dir, f)).st_mtime_ns)
              for f in os.listdir(chunk_dir) if f.endswith(".npz")}
    assert 1 <= len(before) < 4 and not os.path.exists(os.path.join(killed, "summary.json"))
    log_before = open(os.path.join(killed, "chunks.log")).read().splitlines()

    resumed = subprocess.run(_cli(common + ["--out", killed, "--resume"]), capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{4 - len(before)} chunk(s) computed, {len(before)} reused" in resumed.stdout
    for f, ident in before.items():  # finished chunks were neither rewritten nor replaced
        st = os.stat(os.path.join(chunk_dir, f))
        assert (st.st_ino, st.st_mtime_ns) == ident
    log = open(os.path.join(killed, "chunks.log")).read().splitlines()
    computed = [int(line.split()[2]) for line in log]
    assert sorted(computed) == [0, 1, 2, 3] and log[:len(log_before)] == log_before  # each chunk once

    ref = subprocess.run(_cli(common + ["--out", clean]), capture_output=True, text=True)
    assert ref.returncode == 0, ref.stderr
    a, b = np.load(os.path.join(killed, "results.npz")), np.load(os.path.join(clean, "results.npz"))
    assert sorted(a.files) == sorted(b.files)
    for key in a.files:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)  # bit-identical
    sa = json.load(open(os.path.join(killed, "summary.json")))
    sb = json.load(open(os.path.join(clean, "summary.json")))
    for key in ("success_rate", "status_counts", "settling_time", "final_error"):
        assert sa[key] == sb[key]


def test_resume_compares_the_controller_that_runs(tmp_path):
    """The manifest stores the full scenario: a resume with other gains is refused."""
    spec = SweepSpec(Scenario("acrobot", controller="adaptive-friction", gains={"gamma": 2.0}), n=5)
    prepare_directory(str(tmp_path), spec, resume=False)
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["spec"]["scenario"]["gains"] == {"gamma": 2.0}
    prepare_directory(str(tmp_path), spec, resume=True)  # the same spec resumes
    other = SweepSpec(Scenario("acrobot", controller="adaptive-friction", gains={"gamma": 3.0}), n=5)
    with pytest.raises(SweepError, match=r"scenario\.gains\.gamma: stored 2\.0, now 3\.0"):
        prepare_directory(str(tmp_path), other, resume=True)
    with pytest.raises(SweepError, match="scenario.rtol"):
        prepare_directory(str(tmp_path), SweepSpec(spec.scenario | {"rtol": 1e-6}, n=5), resume=True)


def test_cli_sweep_spec_holds_the_realised_scenario():
    from idapbc.cli import build_parser
    from idapbc.cli.sweep import build_spec

    args = build_parser().parse_args(["sweep", "disk-on-disk", "--controller", "adaptive-potential-st",
                                      "--param", "theta=0.02:0.03", "--out", "unused"])
    spec, ctx = build_spec(args)
    sc = Scenario.from_dict(spec.scenario)
    assert sc.t1 == 100.0 and sc.x0 == (0.0, 0.1, 0.0, 0.0) and len(sc.xi0) == 1
    assert sc.gains["psi1_gain"] > 0 and list(sc.gains["uncertain"]) == ["theta"]  # registered defaults, resolved
    assert spec.tol == 1e-2 and ctx.controller.key == "adaptive-potential-st"


def test_sweep_figure_cells_are_exact_on_a_grid_and_mix_by_count():
    """The per-cell image of a large sweep: on a grid every sample has its own cell, in its
    verdict's colour at full opacity; a shared cell mixes the colours by count."""
    from matplotlib.colors import to_rgb

    from idapbc.analysis.plotting import category_image, cell_edges

    colours = ["tab:green", "tab:orange", "tab:red"]
    a = np.linspace(-3, 3, 41)
    X, Y = (m.ravel() for m in np.meshgrid(a, np.linspace(-1, 2, 37), indexing="ij"))
    codes = (np.hypot(X, Y) > 1.5).astype(int) + (np.hypot(X, Y) > 2.5)
    xe, ye = cell_edges(X), cell_edges(Y)
    img = category_image(X, Y, codes, colours, xe, ye)
    assert img.shape == (37, 41, 4) and np.all(img[..., 3] == 1.0)
    ix, iy = np.searchsorted(xe, X) - 1, np.searchsorted(ye, Y) - 1
    want = np.array([to_rgb(colours[c]) for c in codes])
    np.testing.assert_allclose(img[iy, ix, :3], want, atol=1e-12)
    # four samples in one cell (3 green, 1 red) and one alone: mixed by count, opacity by count
    mix = category_image([0.1, 0.2, 0.3, 0.4, 5.0], [0.1, 0.2, 0.3, 0.4, 5.0], [0, 0, 0, 2, 1], colours,
                         np.array([0.0, 1.0, 10.0]), np.array([0.0, 1.0, 10.0]))
    np.testing.assert_allclose(mix[0, 0, :3], 0.75 * np.array(to_rgb(colours[0])) + 0.25 * np.array(to_rgb(colours[2])))
    assert mix[0, 0, 3] == 1.0 and 0.3 < mix[1, 1, 3] < 1.0 and mix[0, 1, 3] == mix[1, 0, 3] == 0.0


def test_large_sweep_figure_is_written_as_png_and_pdf(tmp_path):
    from idapbc.analysis import plotting
    from idapbc.analysis.outcome import VERDICTS
    from idapbc.runs.sweep_report import plot_outcome_vs

    rng = np.random.default_rng(1)
    n = plotting.DENSITY_MIN + 500
    x = rng.uniform(0, 4, n)
    res = {"metric_final_error": 10 ** rng.uniform(-6, 0, n), "metric_settling_time": np.where(x < 3, 5 + x, np.nan),
           "verdict": np.where(x < 3, VERDICTS.index("converged"), VERDICTS.index("not_settled"))}
    path = plot_outcome_vs(x, res, str(tmp_path / "outcome_vs_friction.png"), xlabel="friction [N m s/rad]",
                           title="acrobot / ida-pbc", tol=1e-2, band=0.05)
    assert open(path, "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "outcome_vs_friction.pdf").read_bytes()[:5] == b"%PDF-"
