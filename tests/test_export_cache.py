"""Exported programs (idapbc.sim.exported): a warm ``simulate`` gives bit-identical JSON without tracing,
and a damaged, foreign or stale plan is rebuilt with a warning, never used."""

import importlib
import json
import os
import pickle
import subprocess
import sys
import warnings

import numpy as np
import pytest

from cli_helpers import main_json
from idapbc.core import cache
from idapbc.runs import jax_plan
from idapbc.sim import exported

CLEARS_JAX_CACHES = True  # tests/conftest.py runs this module after the others (see equinox_nan_mode)

# The exported JAX programs serve the JAX engine: these runs ask for it by name (the default is auto).
ARGV = ["simulate", "acrobot", "--controller", "ida-pbc", "--x0", "3.0,0.1,0,0", "--t1", "3", "--json", "--engine", "jax"]


@pytest.fixture(scope="module", autouse=True)
def equinox_nan_mode():
    """The CLI's Equinox mode (``EQX_ON_ERROR=nan``, read when equinox is imported): in ``raise``
    mode programs carry host callbacks and cannot be exported.  Other test modules may have
    imported equinox first; the mode is read at trace time, so JAX's trace caches are cleared."""
    import equinox._errors as errors
    import jax

    old, errors.EQX_ON_ERROR = errors.EQX_ON_ERROR, "nan"
    jax.clear_caches()  # programs traced by earlier modules in raise mode carry host callbacks
    yield
    errors.EQX_ON_ERROR = old
    jax.clear_caches()


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("export-cache")


@pytest.fixture(autouse=True)
def private_cache(cache_dir, monkeypatch):
    monkeypatch.setenv("IDAPBC_CACHE_DIR", str(cache_dir))
    for name in ("IDAPBC_NO_CACHE", "IDAPBC_NO_EXPORT"):
        monkeypatch.delenv(name, raising=False)


def _run(argv=ARGV):
    rc, out = main_json(argv)
    assert rc == 0
    return json.dumps(out, sort_keys=True)


def _plan_files():
    d = cache.artefact_dir()
    return [os.path.join(d, n) for n in os.listdir(d) if n.startswith(jax_plan.KIND + "-")]


@pytest.fixture(scope="module")
def traced(cache_dir):
    """The reference: the same run on the traced path (export off)."""
    old = {k: os.environ.get(k) for k in ("IDAPBC_CACHE_DIR", "IDAPBC_NO_EXPORT")}
    os.environ.update(IDAPBC_CACHE_DIR=str(cache_dir), IDAPBC_NO_EXPORT="1")
    try:
        return _run()
    finally:
        for k, v in old.items():
            os.environ.pop(k) if v is None else os.environ.__setitem__(k, v)


def _stored_entries() -> list:
    out = []
    for path in _plan_files():
        with open(path, "rb") as fh:
            key = json.loads(fh.read()[len(cache._MAGIC):].partition(b"\n")[0])["key"]
        ok, plan = cache.load(jax_plan.KIND, key)
        assert ok
        out.append(plan)
    return out


def _stored_plan():
    (plan,) = _stored_entries()
    return plan


def _forbid_build(monkeypatch):
    def refuse(*a, **k):
        raise AssertionError("a warm run rebuilt its plan")

    monkeypatch.setattr(jax_plan, "build_plan", refuse)


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_cold_and_warm_runs_are_bit_identical_to_the_traced_path(traced, monkeypatch):
    for path in _plan_files():
        os.unlink(path)
    cold = _run()
    assert isinstance(_stored_plan(), jax_plan.JaxPlan)  # a plan, not an "unsupported" marker
    _forbid_build(monkeypatch)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an intact entry loads without a word
        warm = _run()
    assert cold == traced
    assert warm == traced
    assert json.loads(warm)["engine"] == "jax"


def _rewrite(path, mutate):
    """Replace the plan stored at ``path`` by ``mutate(plan)``, stored intact (valid checksum)."""
    with open(path, "rb") as fh:
        data = fh.read()
    head = json.loads(data[len(cache._MAGIC):].partition(b"\n")[0])
    plan = pickle.loads(data[len(cache._MAGIC):].partition(b"\n")[2])
    assert cache.store(jax_plan.KIND, head["key"], mutate(plan))


def _write(path, data):
    with open(path, "wb") as fh:
        fh.write(data)


def _other_parts(plan):
    plan.parts = dict(plan.parts, jax="0.0.0")
    return plan


def _damaged_program(plan):
    prog = plan.programs["simulate"]
    blob = bytearray(prog.blob)
    blob[len(blob) // 2: len(blob) // 2 + 64] = bytes(64)
    plan.programs["simulate"] = exported.Program(bytes(blob), prog.shapes, prog.lapack, prog.sha256)
    return plan


def _other_shapes(plan):
    prog = plan.programs["storage"]
    plan.programs["storage"] = exported.Program(prog.blob, (((1, 1), "float64"), prog.shapes[1]), prog.lapack,
                                                prog.sha256)
    return plan


@pytest.mark.parametrize("damage", ["truncate", "flip", "foreign_key", "other_parts", "damaged_program",
                                    "other_shapes", "not_a_plan"])
@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_damaged_or_wrong_plan_is_rebuilt_never_loaded(traced, damage):
    _run()  # make sure an intact entry exists
    (path,) = _plan_files()
    with open(path, "rb") as fh:
        data = bytearray(fh.read())
    if damage == "truncate":
        _write(path, bytes(data[: len(data) - 1000]))
    elif damage == "flip":
        data[-3000] ^= 0x01
        _write(path, bytes(data))
    elif damage == "foreign_key":  # an intact entry of another key under this name
        key = json.loads(data[len(cache._MAGIC):].partition(b"\n")[0])["key"]
        blob = cache._encode("0" * len(key), pickle.loads(data[len(cache._MAGIC):].partition(b"\n")[2]))
        _write(path, blob)
    elif damage == "other_parts":  # right key, but the plan says it was built for another JAX
        _rewrite(path, _other_parts)
    elif damage == "damaged_program":  # checksum intact, serialised program corrupt
        _rewrite(path, _damaged_program)
    elif damage == "other_shapes":
        _rewrite(path, _other_shapes)
    else:
        _rewrite(path, lambda plan: {"something": "else"})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = _run()
    assert out == traced
    assert any("idapbc cache" in str(w.message) for w in caught), [str(w.message) for w in caught]
    with warnings.catch_warnings():  # rewritten intact
        warnings.simplefilter("error")
        with open(path, "rb") as fh:
            key = json.loads(fh.read()[len(cache._MAGIC):].partition(b"\n")[0])["key"]
        ok, plan = cache.load(jax_plan.KIND, key)
    assert ok and isinstance(plan, jax_plan.JaxPlan)


def test_key_covers_options_and_versions_but_not_the_initial_state(monkeypatch):
    from idapbc.runs.scenario import Scenario

    def key(**kw):
        sc = Scenario("acrobot", controller="ida-pbc", **kw)
        return cache.key_of(jax_plan.KIND, jax_plan.plan_parts(jax_plan._generic(sc).to_dict()))

    base = key(x0=(3.0, 0.1, 0, 0), t1=3.0)
    assert key(x0=(1.0, 0, 0, 0), t1=7.0) == base  # arguments of the programs
    assert key(x0=(3.0, 0.1, 0, 0), t1=3.0, rtol=1e-6) != base  # baked into the simulate program
    assert key(x0=(3.0, 0.1, 0, 0), t1=3.0, samples=50) != base  # the programs' shapes
    assert key(x0=(3.0, 0.1, 0, 0), t1=3.0, params={"c1": 2.0}) != base
    import jax

    monkeypatch.setattr(jax, "__version__", "0.0.0")
    assert key(x0=(3.0, 0.1, 0, 0), t1=3.0) != base
    monkeypatch.undo()
    monkeypatch.setattr(exported, "eqx_on_error", lambda: "off")  # read by exported.runtime_parts
    assert key(x0=(3.0, 0.1, 0, 0), t1=3.0) != base


def test_raise_mode_is_not_exported(monkeypatch):
    """Equinox's raise mode puts host callbacks into the programs: the traced path runs them."""
    import equinox._errors as errors

    from idapbc.runs.scenario import Scenario

    monkeypatch.setattr(errors, "EQX_ON_ERROR", "raise")
    assert not exported.exportable()
    assert jax_plan.cli_plan(Scenario("acrobot", controller="ida-pbc")) is None


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_programs_traced_in_raise_mode_leave_no_marker(traced, monkeypatch, tmp_path):
    """A process that traced the loop in raise mode, then switched to nan mode, cannot export
    (JAX's trace caches hold the host callbacks): it runs traced and stores nothing, so a fresh
    process (here: after clearing the caches) still exports and stores the plan."""
    import equinox._errors as errors
    import jax

    monkeypatch.setenv("IDAPBC_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(errors, "EQX_ON_ERROR", "raise")
    jax.clear_caches()
    assert _run() == traced  # raise mode: not exportable, traced
    monkeypatch.setattr(errors, "EQX_ON_ERROR", "nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert _run() == traced  # the export meets the raise-mode traces
    # the only entry is raise mode's own marker; nothing stored for nan mode that would outlive
    # this process's trace caches
    (marker,) = _stored_entries()
    assert isinstance(marker, dict) and marker["parts"]["eqx_on_error"] == "raise"
    jax.clear_caches()
    assert _run() == traced
    plans = [p for p in _stored_entries() if isinstance(p, jax_plan.JaxPlan)]
    assert len(plans) == 1 and plans[0].parts["eqx_on_error"] == "nan"


def test_sampled_and_estimated_runs_take_the_traced_path():
    from idapbc.runs.scenario import Scenario

    assert jax_plan.cli_plan(Scenario("acrobot", controller="ida-pbc", sample_period=0.01)) is None


def test_disabled_by_environment(monkeypatch):
    from idapbc.runs.scenario import Scenario

    monkeypatch.setenv("IDAPBC_NO_EXPORT", "1")
    assert jax_plan.cli_plan(Scenario("acrobot", controller="ida-pbc")) is None
    monkeypatch.delenv("IDAPBC_NO_EXPORT")
    monkeypatch.setenv("IDAPBC_NO_CACHE", "1")
    assert jax_plan.cli_plan(Scenario("acrobot", controller="ida-pbc")) is None


def test_stored_numpy_code_computes_what_lambdify_computes(acrobot_design):
    """The monitor's claimed dissipation and R, stored as generated source, pickled and rebuilt
    without SymPy, agree bit for bit with a fresh lambdification on random states."""
    from idapbc.control.controllers import make_controller
    from idapbc.core.lambdify import numpy_function

    ctrl = make_controller("ida-pbc", acrobot_design)
    pch, sub = ctrl.closed_loop(), ctrl.subs()
    groups = [pch.x, pch.theta]
    rng = np.random.default_rng(1)
    X, TH = rng.normal(size=(50, len(pch.x))), rng.normal(size=(50, len(pch.theta)))
    for expr in (pch.dissipation.subs(sub), pch.R.subs(sub)):
        code = pickle.loads(pickle.dumps(exported.NumpyCode.of(groups, expr)))
        assert np.array_equal(code(X, TH), numpy_function(groups, expr)(X, TH), equal_nan=True)


def test_warm_process_imports_neither_sympy_nor_diffrax(traced, cache_dir, monkeypatch):
    """The whole point: a warm process loads the plan (and XLA's executable) and derives nothing;
    the verdict (not_settled at t1 = 20) reports the stored linearisation."""
    argv = ["simulate", "acrobot", "--controller", "ida-pbc", "--x0", "3.141592653589793,0,0,0", "--t1", "20",
            "--json", "--engine", "jax"]
    _run()  # the plan exists: x0 and t1 are arguments of its programs
    monkeypatch.setenv("IDAPBC_NO_EXPORT", "1")
    reference = _run(argv)
    src = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "src")
    code = ("import sys, json; from idapbc.cli import main; rc = main(sys.argv[1:]); "
            "print(json.dumps(sorted(m for m in ('sympy', 'diffrax', 'equinox') if m in sys.modules)), "
            "file=sys.stderr); sys.exit(rc)")
    env = dict(os.environ, IDAPBC_CACHE_DIR=str(cache_dir), PYTHONPATH=src)
    env.pop("IDAPBC_NO_EXPORT")
    env["EQX_ON_ERROR"] = exported.eqx_on_error()  # part of the key: this process's mode
    r = subprocess.run([sys.executable, "-c", code, *argv], env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stderr.strip().splitlines()[-1]) == []
    out = json.loads(r.stdout)
    assert out["outcome"]["verdict"] == "not_settled" and "linearisation" in out["outcome"]
    assert json.dumps(out, sort_keys=True) == reference


def _simulate_all(ctrl, plant, x0s):
    from idapbc.sim.runner import simulate

    # engine="jax": the exported programs are the JAX engine's (simulate's default, auto, runs C where it can)
    return [simulate(plant, ctrl, x0, 2.0, engine="jax") for x0 in x0s]


def _same(a, b):
    for name in ("t", "y", "u", "H", "Hd"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert (a.status, a.steps, a.t_final, a.message) == (b.status, b.steps, b.t_final, b.message)


def _solver_entries():
    d = cache.artefact_dir()
    return [os.path.join(d, n) for n in os.listdir(d) if n.startswith(exported.SOLVER_KIND + "-")] \
        if os.path.isdir(d) else []


def test_library_simulate_loads_its_exported_program(acrobot_design, monkeypatch):
    """idapbc.simulate() in a new process (here: a cleared memo) calls the stored program: the same
    numbers as the traced program, and a damaged entry is rebuilt with a warning."""
    from idapbc import Plant
    from idapbc.control.controllers import make_controller

    sim = importlib.import_module("idapbc.sim.runner")
    ctrl = make_controller("ida-pbc", acrobot_design)
    plant = Plant.of(acrobot_design.system, friction=0.3)
    x0s = [(3.0, 0.1, 0.0, 0.0), (1.0, -0.5, 0.2, 0.0)]
    monkeypatch.setenv("IDAPBC_NO_EXPORT", "1")
    traced = _simulate_all(ctrl, plant, x0s)
    monkeypatch.delenv("IDAPBC_NO_EXPORT")
    for path in _solver_entries():
        os.unlink(path)
    cold = _simulate_all(ctrl, plant, x0s)  # exports and stores
    (path,) = _solver_entries()
    sim._programs.clear()
    with monkeypatch.context() as m:
        m.setattr(exported.Program, "export", lambda *a: pytest.fail("a warm simulate re-exported"))
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            warm = _simulate_all(ctrl, plant, x0s)
    for a, b, c in zip(traced, cold, warm):
        _same(a, b)
        _same(a, c)
    with open(path, "rb") as fh:
        data = bytearray(fh.read())
    data[-100] ^= 0x10
    _write(path, bytes(data))
    sim._programs.clear()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        again = _simulate_all(ctrl, plant, x0s[:1])
    assert any("idapbc cache" in str(w.message) for w in caught)
    _same(traced[0], again[0])
