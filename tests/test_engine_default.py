"""`auto` is the default engine: C where a compiler is found, JAX otherwise, the engine recorded
and the verdict the same."""

import json
import os
import subprocess
import sys

import pytest

from idapbc.native.toolchain import compiler


def _simulate(env_extra):
    env = dict(os.environ, **env_extra)
    r = subprocess.run([sys.executable, "-m", "idapbc", "simulate", "acrobot", "--t1", "5", "--json"], env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout), r.stderr


@pytest.mark.skipif(compiler() is None, reason="no C compiler")
def test_default_engine_is_c_with_a_compiler_and_jax_without():
    with_c, _ = _simulate({})
    without, err = _simulate({"CC": "/nonexistent/cc"})
    assert with_c["engine"].startswith("c") and "engine_fallback" not in with_c
    assert without["engine"] == "jax" and "CC=" in without["engine_fallback"]
    assert "note:" not in err  # auto falls back quietly; the reason is in the output
    assert with_c["verdict"] == without["verdict"]
    import numpy as np

    np.testing.assert_allclose(with_c["x"][-1], without["x"][-1], rtol=1e-7, atol=1e-9)


def test_cc_that_is_not_an_executable_is_never_replaced_silently(monkeypatch):
    from idapbc.native import toolchain

    monkeypatch.setenv("CC", "gcc -O2")
    assert toolchain.compiler() is None and "without flags" in toolchain.compiler_problem()
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert toolchain.compiler() is None and "/nonexistent/cc" in toolchain.compiler_problem()


def test_one_engine_vocabulary():
    """simulate, simulate_batch and the CLI's --engine name the same engines, default auto."""
    import inspect

    from idapbc.cli.options import ENGINE_CHOICES
    from idapbc.sim.batch import simulate_batch
    from idapbc.sim.runner import ENGINES, simulate

    assert set(ENGINES) == set(ENGINE_CHOICES) == {"auto", "jax", "c"}
    for fn in (simulate, simulate_batch):
        assert inspect.signature(fn).parameters["engine"].default == "auto", fn.__name__


def test_library_simulate_default_is_auto(monkeypatch, capsys):
    """``simulate()`` without ``engine``: C where a compiler is found (recorded in Solution.engine),
    JAX without one, quietly; the two agree as the CLI's outputs do above."""
    import numpy as np

    from idapbc.runs.scenario import Scenario
    from idapbc.sim.runner import simulate

    r = Scenario(system="acrobot", controller="ida-pbc", t1=5.0).realise()
    with_c = simulate(r.plant, r.controller, r.x0, 5.0) if compiler() is not None else None
    monkeypatch.setenv("CC", "/nonexistent/cc")
    without = simulate(r.plant, r.controller, r.x0, 5.0)
    assert without.engine == "jax" and "note:" not in capsys.readouterr().err
    if with_c is not None:
        assert with_c.engine in ("c", "c-simd4", "c-simd8") and with_c.status == without.status
        np.testing.assert_allclose(with_c.x[-1], without.x[-1], rtol=1e-7, atol=1e-9)
