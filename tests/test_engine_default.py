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
