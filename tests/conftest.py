import os
import site
import subprocess
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")
# Hermetic by default: one artefact and compile cache for this test run alone, under pytest's
# temporary directory (shared by the subprocesses the tests start, removed at the end), so the
# suite never reads or writes the user's ~/.cache/idapbc.  IDAPBC_TEST_CACHE_DIR=DIR keeps a cache
# in DIR across runs instead (faster reruns while developing; CI never sets it).
_CACHE = None
_KEEP = os.environ.get("IDAPBC_TEST_CACHE_DIR", "")
#: An xdist worker (``pytest -n N``) shares the cache its controller made for this run (writes are
#: atomic, so parallel builds of one key are harmless); the controller removes it at the end.
_WORKER = bool(os.environ.get("PYTEST_XDIST_WORKER")) and bool(os.environ.get("IDAPBC_CACHE_DIR"))
if _WORKER:
    os.environ.pop("IDAPBC_NO_CACHE", None)
elif _KEEP and _KEEP != "fresh":
    os.environ["IDAPBC_CACHE_DIR"] = os.path.abspath(_KEEP)
    os.environ.pop("IDAPBC_NO_CACHE", None)
else:  # a provisional private directory until pytest_configure knows pytest's own
    _CACHE = tempfile.mkdtemp(prefix="idapbc-test-cache-")
    os.environ["IDAPBC_CACHE_DIR"] = _CACHE
    os.environ.pop("IDAPBC_NO_CACHE", None)

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import idapbc  # noqa: E402

# The library changes no global state at import; the tests want 64-bit floats and one CPU
# device per core (sharded batches), as the CLI configures them.
idapbc.configure()


#: The expensive kinds of test (markers, registered in pyproject.toml).  The default tier (plain
#: ``pytest``, the README's test command) runs the tests with none of them; ``--tier rest`` runs the
#: others and ``--tier all`` both (``.ci/run`` runs the default tier, then ``--tier rest --runslow``).
EXPENSIVE = ("subprocess", "browser", "dask", "cc", "slow")


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="run tests marked slow")
    parser.addoption("--tier", choices=("default", "rest", "all"), default=None,
                     help=f"default: tests without an expensive marker ({', '.join(EXPENSIVE)}); rest: only those; "
                     "all: both (default: 'default', or 'all' when -m selects)")


@pytest.hookimpl(trylast=True)
def pytest_configure(config):
    global _CACHE
    factory = getattr(config, "_tmp_path_factory", None)
    if _CACHE is not None and factory is not None and not hasattr(config, "workerinput"):
        import shutil

        moved = str(factory.mktemp("idapbc-cache", numbered=False))
        shutil.rmtree(_CACHE, ignore_errors=True)
        _CACHE = moved
        os.environ["IDAPBC_CACHE_DIR"] = moved


#: What marks a test as starting a child process: calls in its own source, the module helpers that
#: spawn one, and the shared ``reproduce all --quick`` run.
_SPAWNS = ("subprocess.", "Popen(", "sys.executable", "_run_python(", "_subprocess_modules(", "_cli(",
           "_simulate(", "run_in_browser", "_asm(")
#: Whole modules by kind (everything in them is that kind of test).
_MODULE_KINDS = {"test_browser": "browser", "test_dask_sweep": "dask", "test_engine_c_simd": "cc",
                 "test_gpu_check": "subprocess", "test_reproduce_all": "subprocess", "test_experiments": "subprocess",
                 "test_zoo_experiment": "subprocess", "test_docs": "subprocess"}


def _mark_kinds(item) -> None:
    """Add the expensive-kind markers a test's content implies (explicit markers stay as they are)."""
    import inspect

    kind = _MODULE_KINDS.get(getattr(item.module, "__name__", "").rsplit(".", 1)[-1])
    if kind:
        item.add_marker(getattr(pytest.mark, kind))
    if "reproduced" in getattr(item, "fixturenames", ()):
        item.add_marker(pytest.mark.subprocess)
        item.add_marker(pytest.mark.xdist_group("reproduce"))  # one run per worker that reads it
    try:
        src = inspect.getsource(item.function)
    except (OSError, TypeError, AttributeError):
        return
    import re

    # a call, not a test's own name ending in the same letters (def test_x_cli(...))
    if any(re.search(r"(?<![\w.])" + re.escape(s) if s.startswith("_") else re.escape(s), src) for s in _SPAWNS):
        item.add_marker(pytest.mark.subprocess)


def pytest_collection_modifyitems(config, items):
    # The tests that read the shared `reproduce all --quick` run go last, so that the run (started
    # in the background once collection is done) overlaps with everything else.
    # Modules that clear JAX's trace caches (CLEARS_JAX_CACHES) go just before them: every module
    # after a clear would trace its programs again (about 2 min of the suite when in the middle).
    def rank(item) -> int:
        if "reproduced" in item.fixturenames:
            return 2
        return 1 if getattr(item.module, "CLEARS_JAX_CACHES", False) else 0

    items.sort(key=rank)  # stable: the order within each group is kept
    for item in items:
        _mark_kinds(item)
    tier = config.getoption("--tier") or ("all" if config.getoption("markexpr") else "default")
    if tier != "all":
        keep, drop = [], []
        for item in items:
            expensive = any(item.get_closest_marker(m) is not None for m in EXPENSIVE)
            (drop if expensive == (tier == "default") else keep).append(item)
        if drop:
            config.hook.pytest_deselected(items=drop)
            items[:] = keep
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


# --------------------------------------------------------------------------- the shared reproduce run
# `idapbc reproduce all --quick` (about 3 min) runs in a child process from the end of collection
# on, beside the rest of the suite (which keeps mostly one core busy); the `reproduced` fixture
# waits for it.  Same command, same checks as an in-process run: exit status 0, its stdout kept.
_REPRODUCE: dict = {}


def _start_reproduce(config) -> dict:
    if not _REPRODUCE:
        factory = getattr(config, "_tmp_path_factory", None)
        out = factory.mktemp("reproduce") if factory is not None else Path(tempfile.mkdtemp(prefix="reproduce"))
        stdout = open(out / "stdout.txt", "w")  # noqa: SIM115 - closed when the run ends
        stderr = tempfile.TemporaryFile("w+")  # noqa: SIM115
        env = dict(os.environ)
        root = str(Path(idapbc.__file__).resolve().parents[1])  # the child imports this process's idapbc
        if root not in site.getsitepackages() + [site.getusersitepackages()]:
            env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        proc = subprocess.Popen([sys.executable, "-m", "idapbc.cli", "reproduce", "all", "--out", str(out), "--quick"],
                                stdout=stdout, stderr=stderr, env=env)
        _REPRODUCE.update(out=out, proc=proc, stdout=stdout, stderr=stderr)
    return _REPRODUCE


def pytest_collection_finish(session):
    if session.config.option.collectonly or hasattr(session.config, "workerinput"):
        return  # an xdist worker starts the run when its first reader asks for it
    if any("reproduced" in item.fixturenames and not item.get_closest_marker("skip") for item in session.items):
        _start_reproduce(session.config)


def pytest_sessionfinish(session):
    import shutil

    proc = _REPRODUCE.get("proc")
    if proc is not None and proc.poll() is None:  # e.g. -x stopped the session first
        proc.kill()
        proc.wait()
    for name in ("stdout", "stderr"):
        if name in _REPRODUCE:
            _REPRODUCE[name].close()
    if _CACHE is not None and not hasattr(session.config, "workerinput"):
        shutil.rmtree(_CACHE, ignore_errors=True)


@pytest.fixture(scope="session")
def acrobot_design():
    from idapbc.design.acrobot import acrobot_design as make

    return make()


@pytest.fixture(scope="session")
def disk_design():
    from idapbc.design.disk_on_disk import disk_on_disk_design as make

    return make()


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def reproduced(request):
    """One ``idapbc reproduce all --quick`` run shared by the report tests and the browser test
    (started in the background by :func:`pytest_collection_finish`)."""
    run = _start_reproduce(request.config)
    rc = run["proc"].wait()
    run["stdout"].close()
    run["stderr"].seek(0)
    err = run["stderr"].read()
    (run["out"] / "stderr.txt").write_text(err)
    assert rc == 0, f"idapbc reproduce all --quick exited {rc}:\n{err[-4000:]}"
    return run["out"]
