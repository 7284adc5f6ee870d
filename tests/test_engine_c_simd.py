"""The C engine's SIMD-across-lanes integrator (``_c/erk_simd.c``, engine ``c-simdW``).

Properties checked: (1) no operation mixes lanes, so a trajectory's result is bit for bit the
same whatever lane, thread or batch it runs in (alone, in a mixed batch of 37 with diverging and
step-budget-stopped runs, permuted, on 1 or 2 threads), with per-lane varying parameters; (2) the
hot loop really is vector code calling libmvec (objdump); (3) against the scalar engine and JAX
it agrees to the integration tolerance: the vector sin/cos/... (libmvec, ~4 ulp) differ from
libm's in the last bits, so a rounding-sensitive error estimate may accept a step differently and
the two runs become two different rtol-controlled discretisations (as the scalar C engine against
diffrax, benchmarks/README.md); each is within a small multiple of rtol of the exact solution, so
|x_simd(t1) - x_scalar(t1)| <= 10 rtol max(1, |x|) (measured: <= 1.1e-9 with rtol 1e-8 over
the zoo); the statuses must be equal.  (4) ``IDAPBC_C_SIMD=0`` gives the scalar engine, whose
results are those of the scalar library bit for bit; the cache keys the SIMD library by target.
"""

import shutil
import subprocess

import numpy as np
import pytest

from cli_helpers import cache_dir_env
from idapbc.core import cache
from idapbc.native import toolchain
from idapbc.sim import c_source, engine_c

pytestmark = pytest.mark.skipif(toolchain.compiler() is None, reason="no C compiler")


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    with cache_dir_env(tmp_path_factory.mktemp("csimd")) as d:
        yield d


def _simd_or_skip(loop):
    if not loop.lanes:
        pytest.skip(f"no SIMD C engine on this machine ({loop.simd_note})")
    return loop


def _scalar(loop):
    s = engine_c.CLoop(**{k: v for k, v in loop.__dict__.items() if not k.startswith("_")})
    s.use("c")
    return s


def _opts(t1, **kw):
    from idapbc.sim.solution import solver_options

    base = dict(solver="tsit5", rtol=1e-8, atol=1e-10, max_steps=100_000, divergence=1e6, samples=41)
    base.update(kw)
    return solver_options(0.0, t1, **base)


@pytest.fixture(scope="module")
def friction_loop(cache_dir):
    """Acrobot IDA-PBC with friction a varying parameter (per lane: prm[NP][W])."""
    from idapbc.runs.scenario import Scenario

    r = Scenario(system="acrobot", controller="ida-pbc", t1=20.0).realise()
    return r, engine_c.generate(r.plant, r.controller, "tsit5", varying=("friction",))


def _mixed_batch(n=37):
    m, n = n, max(n, 12)
    rng = np.random.default_rng(7)
    x0 = np.zeros((n, 4))
    x0[:, 0] = rng.uniform(-1.5, 1.5, n)
    x0[:, 2] = rng.normal(0.0, 0.5, n)
    x0[5] = (0.3, 0.0, 40.0, 0.0)  # a large momentum: leaves |y| <= 45 (divergence) at once
    x0[11] = (3.0, -2.0, 6.0, -6.0)  # another diverging one; the slowest of the rest exceed 500 steps
    fr = rng.uniform(0.0, 3.0, n)
    return x0[:m], fr[:m, None]


def test_lane_thread_and_batch_independence_bit_for_bit(friction_loop):
    _, loop = friction_loop
    _simd_or_skip(loop)
    x0, fr = _mixed_batch()
    opts = _opts(10.0, max_steps=500, divergence=45.0)
    full = loop.run(x0, fr, 0.0, 10.0, opts, threads=1)
    assert {0, 1, 2} <= set(full["code"].tolist()), full["code"]  # success, max steps, diverged
    two = loop.run(x0, fr, 0.0, 10.0, opts, threads=2)
    perm = np.random.default_rng(1).permutation(len(x0))
    shuffled = loop.run(x0[perm], fr[perm], 0.0, 10.0, opts, threads=2)
    for k in full:
        np.testing.assert_array_equal(full[k], two[k])
        np.testing.assert_array_equal(full[k][perm], shuffled[k])
    for i in range(len(x0)):  # alone: lane 0 of a batch of one, the other lanes idle
        alone = loop.run(x0[i:i + 1], fr[i:i + 1], 0.0, 10.0, opts, threads=1)
        for k in full:
            np.testing.assert_array_equal(full[k][i:i + 1], alone[k], err_msg=f"trajectory {i}, {k}")


def test_agrees_with_scalar_engine_to_the_tolerance(friction_loop):
    _, loop = friction_loop
    _simd_or_skip(loop)
    x0, fr = _mixed_batch()
    opts = _opts(10.0, max_steps=500, divergence=45.0)
    a = loop.run(x0, fr, 0.0, 10.0, opts, threads=2)
    b = _scalar(loop).run(x0, fr, 0.0, 10.0, opts, threads=2)
    np.testing.assert_array_equal(a["code"], b["code"])
    ok = b["code"] == 0
    scale = np.maximum(1.0, np.abs(b["y_end"][ok]))
    assert np.all(np.abs(a["y_end"][ok] - b["y_end"][ok]) <= 10 * opts.rtol * scale)
    assert np.array_equal(np.isfinite(a["ys"]), np.isfinite(b["ys"]))
    fin = np.isfinite(b["ys"]) & ok[:, None, None]
    assert np.all(np.abs(a["ys"][fin] - b["ys"][fin]) <= 10 * opts.rtol * np.maximum(1.0, np.abs(b["ys"][fin])))
    # most trajectories take the same steps: the error estimates differ only by rounding
    assert np.mean(a["steps"][ok] == b["steps"][ok]) >= 0.5


def _asm(loop, name):
    w = loop.lanes
    source, target = f"{loop.source}\n#define W {w}\n{loop.simd_tail}", toolchain._SIMD_TARGETS[w][0]
    index = cache.load("clib-index", toolchain.index_key(source, target))
    # the library may have been loaded in this process under another cache directory (an earlier
    # test's): then build it here, with the same source and flags
    path = index[1]["path"] if index[0] else toolchain.build(source, target)
    asm = subprocess.run(["objdump", "-d", path], capture_output=True, text=True).stdout
    import re

    # the function's code, from its label to the next label (possibly a .constprop clone)
    m = re.search(rf"^[0-9a-f]+ <{name}[.\w]*>:\n(.*?)(?=^[0-9a-f]+ <)", asm, re.S | re.M)
    assert m, name
    return m.group(1)


@pytest.mark.parametrize("u_max", [None, 2.0])
def test_hot_loop_is_vector_code_calling_libmvec(friction_loop, u_max):
    """rhs_v calls libmvec's vector sin/cos on zmm (ymm) registers, no scalar libm call, also with
    a torque limit (fmin/fmax in the field); the step factor's pow is libmvec's too."""
    if u_max is None:
        _, loop = friction_loop
    else:
        from idapbc.runs.scenario import Scenario

        r = Scenario(system="acrobot", controller="ida-pbc", t1=20.0, u_max=u_max).realise()
        loop = engine_c.generate(r.plant, r.controller, "tsit5")
    _simd_or_skip(loop)
    if shutil.which("objdump") is None:
        pytest.skip("no objdump")
    w = loop.lanes
    body = _asm(loop, "rhs_v")
    reg = "zmm" if w == 8 else "ymm"
    prefix = "_ZGVeN8v" if w == 8 else "_ZGVdN4v"
    assert f"{prefix}_sin" in body and f"{prefix}_cos" in body  # the acrobot field's sin/cos, as vectors
    for scalar in ("sin", "cos", "sincos", "pow", "fmin", "fmax"):
        assert f"<{scalar}@plt>" not in body, scalar
    assert body.count(reg) > 20
    if u_max is not None:
        assert f"{prefix}v_idapbc_vmin" in body and f"{prefix}v_idapbc_vmax" in body
    worker = _asm(loop, "lanes_worker")
    assert f"{prefix}v_pow" in worker and "<pow@plt>" not in worker and "<fmax@plt>" not in worker


def test_scalar_switch_and_labels(friction_loop, monkeypatch):
    r, loop = friction_loop
    _simd_or_skip(loop)
    assert loop.engine_label == f"c-simd{loop.lanes}" and loop.lanes in (4, 8)
    monkeypatch.setenv("IDAPBC_C_SIMD", "0")
    off = engine_c.CLoop(**{k: v for k, v in loop.__dict__.items() if not k.startswith("_")})
    assert off.engine_label == "c" and "IDAPBC_C_SIMD=0" in off.simd_note
    # the scalar variant is the scalar library (no SIMD code, no ISA flags): the ABI-3 results
    x0, fr = _mixed_batch(9)
    opts = _opts(5.0)
    a = off.run(x0, fr, 0.0, 5.0, opts, threads=1)
    b = _scalar(loop).run(x0, fr, 0.0, 5.0, opts, threads=1)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not hasattr(off.library(), "idapbc_run_simd")
    # a pickled loop (a Dask task, a cached plan) resolves its variant again where it is loaded
    import pickle

    monkeypatch.delenv("IDAPBC_C_SIMD")
    back = pickle.loads(pickle.dumps(loop))
    assert back._lib is None and back.engine_label == loop.engine_label
    with pytest.raises(engine_c.CEngineUnavailable, match="variant"):
        back.use("c-simd3")


def test_no_vector_form_falls_back_to_scalar():
    import sympy as sp

    x = sp.IndexedBase("y", shape=(1,))[0]  # the generator's state array: any other name is refused
    tail, reason = c_source._simd_tail("tsit5", [], [sp.gamma(x) + sp.sin(x)])  # tgamma: not in libmvec
    assert tail == "" and "tgamma" in reason
    tail, reason = c_source._simd_tail("tsit5", [], [sp.sin(x) ** 2 + sp.atan2(x, 2)])
    assert reason == "" and "idapbc_v_atan2(" in tail and "(idapbc_v_sin(y[0][l]) * idapbc_v_sin(y[0][l]))" in tail
    with pytest.raises(engine_c.IDAPBCError, match="not a generated variable"):
        c_source._simd_tail("tsit5", [], [sp.sin(sp.Symbol("x"))])
    w, flags, note = engine_c.simd_choice("")
    assert w == 0 and note


@pytest.mark.slow
def test_zoo_agrees_with_scalar_and_jax(cache_dir):
    """Every registered system and controller the C engine supports: statuses equal, x(t1)
    within 10 rtol of the scalar engine's and of diffrax's (simulate)."""
    import idapbc
    from idapbc.core import registry
    from idapbc.runs.scenario import Scenario
    from idapbc.sim.runner import simulate

    idapbc.configure(x64=True)
    seen = 0
    for name, entry in registry.systems().items():
        for c in entry.controllers:
            r = Scenario(system=name, controller=c).realise()
            o = r.options
            solver = o.get("solver", "tsit5")
            if engine_c.supported(r.controller, solver=solver):
                continue
            loop = engine_c.generate(r.plant, r.controller, solver)
            if not loop.lanes:
                pytest.skip(f"no SIMD C engine ({loop.simd_note})")
            x0 = np.concatenate([np.ravel(r.x0), np.ravel(r.xi0)])
            rng = np.random.default_rng(0)
            X = np.vstack([x0, x0 + np.concatenate([rng.normal(0, 0.1, (9, 2 * loop.n)), np.zeros((9, loop.k))], 1)])
            opts = _opts(float(r.t1), solver=solver, rtol=o["rtol"], atol=o["atol"], max_steps=o["max_steps"],
                         divergence=o["divergence"], samples=51)
            a = loop.run(X, None, 0.0, float(r.t1), opts)
            b = _scalar(loop).run(X, None, 0.0, float(r.t1), opts)
            np.testing.assert_array_equal(a["code"], b["code"], err_msg=f"{name}/{c}")
            ok = b["code"] == 0
            tol = 10 * opts.rtol
            assert np.all(np.abs(a["y_end"][ok] - b["y_end"][ok]) <= tol * np.maximum(1, np.abs(b["y_end"][ok]))), \
                f"{name}/{c}"
            # diffrax's result: engine="jax" by name (simulate's default, auto, would run the C engine)
            j = simulate(r.plant, r.controller, r.x0, float(r.t1), xi0=r.xi0, solver=solver, rtol=o["rtol"],
                         atol=o["atol"], samples=51, max_steps=o["max_steps"], divergence=o["divergence"],
                         engine="jax")
            assert int(a["code"][0]) == 0 or j.status.name != "SUCCESS"
            if int(a["code"][0]) == 0:
                xj = np.concatenate([np.asarray(j.y)[-1]])
                assert np.all(np.abs(a["ys"][0, -1] - xj) <= tol * np.maximum(1, np.abs(xj))), f"{name}/{c}"
            seen += 1
    assert seen >= 15


def test_target_in_cache_keys_and_cpu_check(friction_loop, monkeypatch):
    """A SIMD library is keyed by its ISA flags (index and library keys), and a CPU without the
    features gets the scalar engine, never the other machine's library."""
    _, loop = friction_loop
    src = loop.source
    keys = {toolchain.index_key(src)} | {toolchain.index_key(src, toolchain._SIMD_TARGETS[w][0]) for w in (4, 8)}
    assert len(keys) == 3
    assert toolchain.library_key(src, "cc", ("-O3",)) != toolchain.library_key(src, "cc", ("-O3", "-mavx2"))
    monkeypatch.setitem(toolchain._CPU, "flags", frozenset({"sse2", "avx"}))
    w, flags, note = engine_c.simd_choice(loop.simd_tail)
    assert w == 0 and flags == () and "AVX" in note
    monkeypatch.setitem(toolchain._CPU, "flags", frozenset({"sse2", "avx", "avx2", "fma"}))
    w, flags, note = engine_c.simd_choice(loop.simd_tail)
    if toolchain._libmvec() is not None:
        assert w == 4 and "-mavx2" in flags and not any("512" in f for f in flags)
    fresh = engine_c.CLoop(**{k: v for k, v in loop.__dict__.items() if not k.startswith("_")})
    assert fresh.engine_label in ("c", "c-simd4")


def test_vector_outputs_post_and_monitor(friction_loop):
    """idapbc_post_v / idapbc_mon_v (W rows at a time, libmvec): NaN exactly where the scalar rows
    are NaN (non-finite states), each row independent of its block (shifting the rows by one gives
    the same values), and the scalar values to rounding: a few ulp in sin/cos, amplified by at
    most the expressions' conditioning, bounded here by 1e-10 relative to max(1, |value|)."""
    _, loop = friction_loop
    _simd_or_skip(loop)
    rng = np.random.default_rng(5)
    ys = rng.normal(0.0, 2.0, (13, 37, loop.dim))
    ys[3, 7, 1], ys[5, 9, 0], ys[12, 36, 3] = np.nan, np.inf, -np.inf
    prm = rng.uniform(0.0, 3.0, (13, 1))
    scalar = _scalar(loop)
    for fn in ("post", "monitor"):
        a, b = getattr(loop, fn)(ys, prm), getattr(scalar, fn)(ys, prm)
        assert a.shape == b.shape and np.array_equal(np.isnan(a), np.isnan(b))
        ok = ~np.isnan(b)
        assert np.all(np.abs(a[ok] - b[ok]) <= 1e-10 * np.maximum(1.0, np.abs(b[ok])))
        np.testing.assert_array_equal(getattr(loop, fn)(ys[:, 1:], prm), a[:, 1:])
