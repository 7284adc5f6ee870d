"""The C engine (idapbc.sim.engine_c) against the JAX engine: same steps, statuses, outputs and verdicts.

The C loop prints the same SymPy closed loop the JAX engine integrates and reproduces diffrax's
step control, so every trajectory must take the same number of steps and agree to rounding
(1e-9 here, relative to the largest value; measured ~1e-11): with identical steps the two are the
same discretisation, and 1e-9, a tenth of the default rtol 1e-8, is far above rounding and below
what a different step sequence would give.  ``simulate``'s default engine is ``auto`` (C where a
compiler is found, as in this module), so every JAX reference names ``engine="jax"``.  The warm
CLI path must not import JAX or SymPy.
"""

import contextlib
import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from cli_helpers import cache_dir_env
from idapbc.core import cache
from idapbc.native import toolchain
from idapbc.runs import c_plan, c_sweep
from idapbc.sim import engine_c

pytestmark = pytest.mark.skipif(toolchain.compiler() is None, reason="no C compiler")

SRC = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "src")
CMD = ["simulate", "acrobot", "--controller", "ida-pbc", "--x0", "3.14159,0,0,0", "--t1", "20", "--json"]


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    with cache_dir_env(tmp_path_factory.mktemp("ccache")) as d:
        yield d


@pytest.fixture(scope="module")
def acrobot(cache_dir):
    from idapbc.runs.scenario import Scenario

    return Scenario(system="acrobot", controller="ida-pbc", t1=20.0).realise()


def _close(a, b, tol=1e-9):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape
    assert np.array_equal(np.isnan(a), np.isnan(b))
    scale = max(1.0, float(np.nanmax(np.abs(a))) if np.any(np.isfinite(a)) else 1.0)
    assert np.nanmax(np.abs(a - b), initial=0.0) <= tol * scale


def test_simulate_matches_jax(acrobot):
    from idapbc.sim.runner import simulate

    r = acrobot
    x0 = (3.14159, 0.0, 0.0, 0.0)
    a = simulate(r.plant, r.controller, x0, 20.0, engine="jax")  # the reference: diffrax (the default is auto: C)
    b = simulate(r.plant, r.controller, x0, 20.0, engine="c")
    assert a.engine == "jax" and b.engine in ("c", "c-simd4", "c-simd8")
    assert a.status == b.status and a.steps == b.steps and a.t_final == b.t_final
    for name in ("t", "y", "u", "H", "Hd"):
        _close(getattr(a, name), getattr(b, name))
    assert a.to_dict().keys() == b.to_dict().keys()


def test_batch_matches_jax_adaptive_and_statuses(cache_dir):
    """An adaptive controller (xi states, theta) with swept friction, plus trajectories stopped by
    the divergence bound: statuses, steps, end states and outputs as the JAX engine (vmapped diffrax)."""
    from idapbc.runs.scenario import Scenario
    from idapbc.sim.batch import simulate_batch

    r = Scenario(system="acrobot", controller="adaptive-friction", t1=5.0).realise()
    rng = np.random.default_rng(3)
    N = 12
    x0 = np.zeros((N, 4))
    x0[:, 0] = rng.uniform(-2, 2, N)
    kw = dict(param_values={"friction": rng.uniform(0, 3, N)}, solver="dopri5", samples=21, divergence=3.0)
    a = simulate_batch(r.plant, r.controller, x0, 5.0, engine="jax", **kw)
    b = simulate_batch(r.plant, r.controller, x0, 5.0, engine="c", **kw)
    assert a.engine == "jax" and b.engine in ("c", "c-simd4", "c-simd8")
    assert len(set(a.codes.tolist())) > 1  # some diverged (|y| > 3), some did not
    np.testing.assert_array_equal(a.codes, b.codes)
    np.testing.assert_array_equal(a.steps, b.steps)
    for name in ("t_final", "y_end", "y", "u", "H", "Hd", "theta"):
        _close(getattr(a, name), getattr(b, name))
    ma, mb = a.metrics(), b.metrics()
    for k in ma:
        _close(ma[k].astype(float), mb[k].astype(float))
    # the sweep's vectorised verdicts are classify()'s, trajectory by trajectory
    from idapbc.analysis.outcome import classify, verdicts_batch

    labels = [s.label for s in b.status]
    fast = verdicts_batch(b.t, b.y, b.Hd, b.q_e, b.angles, statuses=labels, design=r.controller.design)
    slow = [classify(b.t, b.y[i], b.Hd[i], b.q_e, b.angles, status=labels[i], design=r.controller.design).verdict
            for i in range(N)]
    assert fast.tolist() == slow and len(set(slow)) > 1


def test_max_steps_status(acrobot):
    from idapbc.sim.results import Status
    from idapbc.sim.runner import simulate

    sol = simulate(acrobot.plant, acrobot.controller, (1.0, 0, 0, 0), 20.0, max_steps=40, engine="c")
    assert sol.status is Status.MAX_STEPS and sol.steps == 40 and sol.t_final < 20.0
    assert np.isnan(sol.y[-1]).all() and np.isfinite(sol.y[0]).all()


def test_unsupported_is_one_line_error(acrobot):
    from idapbc.cli import main
    from idapbc.sim.runner import simulate

    with pytest.raises(engine_c.CEngineUnsupported, match="--engine c supports"):
        simulate(acrobot.plant, acrobot.controller, (1.0, 0, 0, 0), 1.0, solver="kvaerno5", engine="c")
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main([*CMD, "--engine", "c", "--sample-period", "0.01"]) == 2
    line = err.getvalue().strip()
    assert "\n" not in line and "--engine c supports" in line and "--engine jax" in line


def test_no_compiler_falls_back_with_a_note(acrobot, monkeypatch, capsys):
    """Without a compiler ``engine="c"`` runs JAX after a one-line note, ``auto`` (the default) quietly."""
    from idapbc.core._memo import Memo
    from idapbc.sim.runner import simulate

    monkeypatch.setenv("CC", "/nonexistent/cc")  # toolchain.compiler() finds none
    monkeypatch.setattr(engine_c, "_loops", Memo())  # no library loaded earlier in this process
    a = simulate(acrobot.plant, acrobot.controller, (3.14159, 0, 0, 0), 20.0, engine="jax")
    auto = simulate(acrobot.plant, acrobot.controller, (3.14159, 0, 0, 0), 20.0)
    assert "note:" not in capsys.readouterr().err
    b = simulate(acrobot.plant, acrobot.controller, (3.14159, 0, 0, 0), 20.0, engine="c")
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "C engine unavailable" in err
    assert a.engine == auto.engine == b.engine == "jax"
    np.testing.assert_array_equal(a.y, b.y)  # the JAX engine ran
    np.testing.assert_array_equal(a.y, auto.y)


def test_damaged_library_is_rebuilt(acrobot, monkeypatch):
    monkeypatch.setenv("IDAPBC_C_SIMD", "0")  # the scalar library's index (the SIMD one's: the same code)
    loop = engine_c.generate(acrobot.plant, acrobot.controller)
    toolchain._LIBS.clear()
    loop.library()
    index = cache.load("clib-index", cache.key_of(
        "clib-index", engine_c.hashlib.sha256(loop.source.encode()).hexdigest()))
    assert index[0]
    path = index[1]["path"]
    data = bytearray(open(path, "rb").read())
    data[len(data) // 2:len(data) // 2 + 64] = b"\xff" * 64  # damaged bytes in the middle of the library
    with open(path + ".new", "wb") as fh:  # a new file: this process keeps its mapped copy intact
        fh.write(data)
    os.replace(path + ".new", path)
    assert cache.file_sha256(path) != index[1]["sha256"]
    toolchain._LIBS.clear()
    fresh = engine_c.CLoop(**{k: v for k, v in loop.__dict__.items() if k != "_lib"})
    out = fresh.rhs(np.array([[0.3, 0.1, 0.0, 0.0]]))
    assert np.all(np.isfinite(out))
    index2 = cache.load("clib-index", cache.key_of(
        "clib-index", engine_c.hashlib.sha256(loop.source.encode()).hexdigest()))
    assert cache.file_sha256(index2[1]["path"]) == index2[1]["sha256"]


def _cli(cache_dir, args):
    code = ("import sys, json; from idapbc.cli import main; rc = main(sys.argv[1:]); "
            "print(json.dumps({'rc': rc, 'jax': 'jax' in sys.modules, 'sympy': 'sympy' in sys.modules}), "
            "file=sys.stderr)")
    env = dict(os.environ, IDAPBC_CACHE_DIR=str(cache_dir), PYTHONPATH=os.pathsep.join(
        [SRC] + [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]))
    res = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, timeout=300)
    info = json.loads(res.stderr.strip().splitlines()[-1])
    return info, res.stdout


def test_warm_cli_imports_no_jax_and_matches_jax_engine(cache_dir):
    from idapbc.cli import main

    cold, out_cold = _cli(cache_dir, [*CMD, "--engine", "c"])
    warm, out_warm = _cli(cache_dir, [*CMD, "--engine", "c"])
    assert cold["rc"] == warm["rc"] == 0
    assert not warm["jax"] and not warm["sympy"], warm
    assert out_cold == out_warm
    # another initial state, horizon and tolerance: the same plan, still no JAX
    other = ["--x0", "2.5,0.3,0,0", "--t1", "12", "--rtol", "1e-9"]
    warm2, out_warm = _cli(cache_dir, [*CMD, *other, "--engine", "c"])
    assert warm2["rc"] == 0 and not warm2["jax"] and not warm2["sympy"], warm2
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main([*CMD, *other, "--engine", "jax"]) == 0
    a, b = json.loads(buf.getvalue()), json.loads(out_warm)
    label = c_plan.cli_plan(__import__("idapbc.runs.scenario").runs.scenario.Scenario("acrobot", controller="ida-pbc")).loop.engine_label
    assert label in ("c", "c-simd4", "c-simd8")
    assert (a.pop("engine"), b.pop("engine")) == ("jax", label)  # the engine that ran is recorded (c-simdW: SIMD)
    assert "engine_fallback" not in a and "engine_fallback" not in b

    def same(x, y, path="$"):
        if isinstance(x, dict):
            assert x.keys() == y.keys(), path
            for k in x:
                same(x[k], y[k], f"{path}.{k}")
        elif isinstance(x, list) and x and not isinstance(x[0], (int, float, list)) or isinstance(x, str):
            assert x == y, path
        elif isinstance(x, (list, float, int)) and not isinstance(x, bool):
            _close(np.array(x, dtype=float), np.array(y, dtype=float))
        else:
            assert x == y, path

    same(a, b)
    assert a["outcome"]["verdict"] == b["outcome"]["verdict"]


def test_sweep_engine_c_matches_jax(cache_dir, tmp_path):
    """``idapbc sweep --engine c``: the same chunk arrays as the JAX sweep (statuses and steps equal)."""
    from idapbc.cli import main

    base = ["sweep", "acrobot", "--controller", "ida-pbc", "--param", "friction=0:4", "--n", "16",
            "--chunk-size", "8", "--no-progress", "--samples", "41", "--t1", "8"]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main([*base, "--out", str(tmp_path / "jax"), "--engine", "jax"]) == 0
        assert main([*base, "--out", str(tmp_path / "c"), "--engine", "c"]) == 0
    a, b = np.load(tmp_path / "jax" / "results.npz"), np.load(tmp_path / "c" / "results.npz")
    assert set(a.files) == set(b.files)
    for k in ("codes", "steps", "verdict", "sample"):
        np.testing.assert_array_equal(a[k], b[k])
    for k in a.files:
        if a[k].dtype.kind == "f":
            _close(a[k], b[k])
    sa = json.loads((tmp_path / "jax" / "summary.json").read_text())
    sb = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert sa["verdicts"] == sb["verdicts"] and sa["status_counts"] == sb["status_counts"]
    assert sa.keys() == sb.keys()
    warm, _ = _cli(cache_dir, [*base, "--out", str(tmp_path / "warm"), "--engine", "c"])  # a fresh process
    assert warm["rc"] == 0 and not warm["jax"] and not warm["sympy"], warm
    c = np.load(tmp_path / "warm" / "results.npz")
    for k in b.files:
        np.testing.assert_array_equal(b[k], c[k])


def test_vectorised_verdicts_equal_classify(acrobot):
    """verdicts_batch (used by the C sweep) against classify() on converging, slow and stopped runs."""
    from idapbc.analysis.outcome import classify, verdicts_batch
    from idapbc.sim.batch import simulate_batch

    rng = np.random.default_rng(1)
    x0 = np.asarray(acrobot.x0) + rng.normal(0.0, 1.5, (40, 4))
    d = acrobot.controller.design
    seen = set()
    for t1, max_steps in ((20.0, 200_000), (6.0, 200_000), (20.0, 300)):
        b = simulate_batch(acrobot.plant, acrobot.controller, x0, t1, engine="c", samples=61, max_steps=max_steps,
                           divergence=50.0)
        labels = [s.label for s in b.status]
        fast = verdicts_batch(b.t, b.y, b.Hd, b.q_e, b.angles, statuses=labels, design=d)
        slow = [classify(b.t, b.y[i], b.Hd[i], b.q_e, b.angles, status=labels[i], design=d).verdict
                for i in range(len(x0))]
        assert fast.tolist() == slow
        seen |= set(slow)
    assert {"converged", "not_settled", "oscillating", "diverging", "failed"} <= seen, seen


def test_rest_point_check_without_sympy(acrobot):
    """The C plan's Vd, gradient and Hessian equal the design's vd_functions (the Hessian's kind
    comes from idapbc.design.rest_points, which both paths use)."""
    from idapbc.design import critical_points as cp

    loop = engine_c.generate(acrobot.plant, acrobot.controller)
    f, g, h = cp.vd_functions(acrobot.controller.design)[:3]
    rng = np.random.default_rng(0)
    for q in rng.uniform(-3, 3, (5, 2)):
        v, gr, he = loop.vd(q)
        _close(v, f(q))
        _close(gr, g(q))
        _close(he, h(q))


@pytest.mark.parametrize("block_rows", [None, 3])
def test_pipelined_chunks_equal_one_at_a_time(cache_dir, block_rows):
    """The sweep's pipeline (next block of rows integrating in a thread; 3: chunks of 7 rows in
    blocks of 3, 3 and 1, finished apart and joined) gives each chunk's arrays bit for bit as
    compute_chunk alone does."""
    from idapbc.runs.scenario import Scenario
    from idapbc.runs.sweep_spec import SweepSpec, parse_range, sample_inputs

    plan = c_plan.cli_plan(Scenario("acrobot", controller="ida-pbc", t1=4.0, samples=21), varying=["friction"])
    spec = SweepSpec(plan.scenario, n=20, chunk_size=7, params=(parse_range("friction=0:4", "p"),), engine="c")
    ctx = c_sweep.sweep_context(plan)
    inputs = sample_inputs(spec, ctx)
    piped = dict(c_sweep.iterate_chunks(plan, spec, ctx, [2, 0, 1], *inputs, block_rows=block_rows))
    assert sorted(piped) == [0, 1, 2]
    for i in range(3):
        alone = c_sweep.compute_chunk(plan, spec, ctx, i, *inputs)
        assert piped[i].keys() == alone.keys()
        for k in alone:
            assert piped[i][k].dtype == alone[k].dtype and piped[i][k].shape == alone[k].shape, k
            np.testing.assert_array_equal(piped[i][k], alone[k])


def test_sweep_records_engine_and_never_mixes_engines(cache_dir, tmp_path, capsys):
    """manifest/summary record the engine; a C sweep's digest includes it, so resuming it with
    --engine jax is refused, and a resume with --engine c recomputes only the missing chunk."""
    from idapbc.cli import main

    out = str(tmp_path / "c")
    base = ["sweep", "acrobot", "--controller", "ida-pbc", "--param", "friction=0:4", "--n", "12", "--chunk-size",
            "5", "--no-progress", "--samples", "21", "--t1", "4", "--out", out]
    import gc

    frozen = gc.get_freeze_count()
    assert main([*base, "--engine", "c"]) == 0
    printed = capsys.readouterr().out
    # the in-process C sweep only registers gc.freeze for interpreter exit: nothing changes now
    from idapbc.cli import sweep as cli_sweep

    assert cli_sweep._FAST_EXIT and gc.isenabled() and gc.get_freeze_count() == frozen
    manifest = json.load(open(os.path.join(out, "manifest.json")))
    summary = json.load(open(os.path.join(out, "summary.json")))
    label = manifest["engine"]  # c, or c-simdW where the SIMD integrator ran
    assert label in ("c", "c-simd4", "c-simd8") and f"(engine {label})" in printed
    assert manifest["engine"] == summary["engine"] == manifest["spec"]["engine"] == label
    first = dict(np.load(os.path.join(out, "results.npz")))
    os.remove(os.path.join(out, "chunks", "chunk_00001.npz"))
    assert main([*base, "--engine", "jax", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "cannot resume" in err and f"engine: stored '{label}', now 'jax'" in err
    if label != "c":  # the scalar C engine must not resume a SIMD sweep either (their results differ in rounding)
        os.environ["IDAPBC_C_SIMD"] = "0"
        try:
            toolchain._LIBS.clear()
            assert main([*base, "--engine", "c", "--resume"]) == 2
        finally:
            del os.environ["IDAPBC_C_SIMD"]
        assert f"engine: stored '{label}', now 'c'" in capsys.readouterr().err
    assert main([*base, "--engine", "c", "--resume"]) == 0
    assert "1 chunk(s) computed, 2 reused" in capsys.readouterr().out
    again = np.load(os.path.join(out, "results.npz"))
    assert set(again.files) == set(first)
    for k in first:
        np.testing.assert_array_equal(again[k], first[k])


def test_auto_records_the_fallback(cache_dir, capsys):
    """--engine auto on a run the C engine does not implement: JAX runs, and the JSON says so and why."""
    from idapbc.cli import main

    assert main(["simulate", "acrobot", "--controller", "ida-pbc", "--x0", "0.3,0,0,0", "--t1", "1", "--samples",
                 "11", "--solver", "dopri8", "--engine", "auto", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["engine"] == "jax" and "dopri8" in out["engine_fallback"]


def test_c_error_norm_is_numpy_error_norm_bit_for_bit(acrobot):
    """The C sweep's |q - q_e| (idapbc_qerr, angles wrapped as numpy.remainder does) equals
    metrics.error_norm exactly, edge values included, for 1 to 4 coordinates; the metrics and
    verdicts given it equal those computed without it."""
    from idapbc.analysis.outcome import verdicts_batch
    from idapbc.sim import metrics

    loop = engine_c.generate(acrobot.plant, acrobot.controller)
    lib, P = loop.library(), engine_c._ptr
    rng = np.random.default_rng(3)
    tp = 2 * np.pi
    edge = np.array([0.0, -0.0, np.pi, -np.pi, tp, -tp, 3 * np.pi, -3 * np.pi, np.nextafter(np.pi, 0),
                     np.nextafter(-np.pi, 0), 1e-300, -5e-324, 1e300, -1e17, np.inf, -np.inf, np.nan, 7.0, -7.0,
                     np.nextafter(tp, 0) - np.pi, -np.pi - 1e-16])
    for nq in (1, 2, 3, 4):
        for trial in range(3):
            y = rng.normal(size=(20_000, nq + 3)) * rng.choice([1e-3, 1.0, 3.0, 10.0, 1e3, 1e8], size=(20_000, 1))
            y[:edge.size * nq, :nq] = rng.choice(edge, size=(edge.size * nq, nq))
            qe = (np.full(nq, np.pi), rng.normal(size=nq), np.zeros(nq))[trial]
            ang = np.ones(nq, bool) if trial == 0 else rng.random(nq) < 0.6
            with np.errstate(all="ignore"):
                ref = metrics.error_norm(y.reshape(200, 100, -1)[..., :nq], qe, ang).ravel()
            out = np.empty(y.shape[0])
            lib.idapbc_qerr(y.shape[0], nq + 3, nq, P(np.ascontiguousarray(y)), P(np.ascontiguousarray(qe, float)),
                            P(np.ascontiguousarray(ang, float)), P(out))
            np.testing.assert_array_equal(out, ref)  # NaN where NaN, else the same bits
    # through the loop, on real trajectories (stopped ones NaN-masked), into metrics and verdicts
    x0 = np.asarray(acrobot.x0) + rng.normal(0.0, 1.5, (30, 4))
    from idapbc.sim.batch import simulate_batch

    b = simulate_batch(acrobot.plant, acrobot.controller, x0, 20.0, engine="c", samples=61, max_steps=400,
                       divergence=50.0)
    d = acrobot.controller.design
    err = loop.error_norm(b.y, b.q_e, b.angles)
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(err, metrics.error_norm(b.q, b.q_e, b.angles))
    assert np.isnan(err).any() and np.isfinite(err).any()
    m0, m1 = b.metrics(), b.metrics(error_norm=err)
    for k in m0:
        np.testing.assert_array_equal(m0[k], m1[k])
    labels = [s.label for s in b.status]
    assert verdicts_batch(b.t, b.y, b.Hd, b.q_e, b.angles, statuses=labels, design=d).tolist() == \
        verdicts_batch(b.t, b.y, b.Hd, b.q_e, b.angles, statuses=labels, design=d, error_norm=err).tolist()
