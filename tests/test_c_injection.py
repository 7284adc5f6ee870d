"""No text from a model file reaches generated C except as a checked identifier or a number.

Every string field of a model file (the system's and design's names, parameter units and
descriptions) is fed hostile text: C comment terminators, preprocessor lines, backslash-newlines,
trigraphs and a constructor function that would write a marker file when the library is loaded.
The model is then simulated with the C engine and its controller exported and compiled; nothing
may run, and no file may appear outside the output and cache directories.
"""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from idapbc.core import _ctext
from idapbc.errors import CodegenError

TWO = (Path(__file__).parent / "data" / "two-pendulums.toml").read_text()
CC = shutil.which(os.environ.get("CC", "") or "cc") or shutil.which("gcc")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler")


def payloads(marker: str) -> list[str]:
    ctor = (f'__attribute__((constructor)) static void pwn(void) {{ FILE *f = fopen("{marker}", "w"); '
            'if (f) fclose(f); }')
    return [
        f"x */ #include <stdio.h>\n{ctor} /* y",
        f"x **// #include <stdio.h>\n{ctor} //",
        f"x \\\n #include <stdio.h>\n{ctor}",
        f"x *??/\n/ #include <stdio.h>\n{ctor} /*",
        "x */\n#define idapbc_control pwned\n/*",
    ]


def toml_str(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def hostile_model(path: Path, payload: str, where: str) -> str:
    text = TWO
    if where == "system-name":
        text = text.replace('name = "two"', f"name = {toml_str(payload)}")
    elif where == "design-name":
        text = text.replace('name = "two pendulums"', f"name = {toml_str(payload)}")
    elif where == "unit":
        text = text.replace('[parameters.a]\nvalue = 1.0', f'[parameters.a]\nvalue = 1.0\nunit = {toml_str(payload)}')
    elif where == "description":
        text = text.replace('[parameters.c4]\nvalue = 2.0',
                            f'[parameters.c4]\nvalue = 2.0\ndescription = {toml_str(payload)}')
        text = text.replace('[design.parameters.k]\nvalue = 5.0',
                            f'[design.parameters.k]\nvalue = 5.0\ndescription = {toml_str(payload)}')
    path.write_text(text)
    return str(path)


# --------------------------------------------------------------------------- the text functions

@pytest.mark.parametrize("text", payloads("/tmp/x") + ["*/", "**//", "a\\", "??/", "µ*/", "\x00\x1b"])
def test_comment_lines_cannot_close_or_splice(text):
    line = _ctext.comment_line(text)
    assert "*" not in line and "\\" not in line and "?" not in line and "\n" not in line
    assert all(32 <= ord(c) < 127 for c in line)


@pytest.mark.parametrize("name", ["a*/b", "x;y", "int", "9a", "", "a b", "sin", "M_PI", "a\nb"])
def test_identifiers_are_refused_unless_plain(name):
    with pytest.raises(CodegenError):
        _ctext.identifier(name)


def test_expression_check_refuses_unknown_names_and_characters():
    assert _ctext.check_expression("pow(t0, 2) + y[3]*1.5e-3", {"t0", "y"})
    for bad in ("system(\"x\")", "t0; exit(1)", "t0 # x", "t0 \\\n"):
        with pytest.raises(CodegenError):
            _ctext.check_expression(bad, {"t0"})


def test_integers_beyond_int64_are_printed_as_doubles():
    import sympy as sp

    x = sp.Symbol("x")
    big = sp.Integer(2) ** 70 + 1
    text = _ctext.expression(big * x + sp.Rational(1, 3), {"x"})
    value = eval(text.replace("x", "1.0"))  # noqa: S307 - our own generated arithmetic
    assert value == pytest.approx(float(big) + 1 / 3, rel=1e-15)
    assert str(int(big)) not in text
    with pytest.raises(CodegenError):
        _ctext.expression(sp.Integer(10) ** 400 * x, {"x"})


# --------------------------------------------------------------------------- end to end


WHERE = ["system-name", "design-name", "unit", "description"]


@needs_cc
@pytest.mark.parametrize("where", WHERE)
def test_hostile_model_text_runs_no_code_in_the_c_engine_or_the_export(where, tmp_path):
    marker = tmp_path / "MARKER"
    env = dict(os.environ, IDAPBC_CACHE_DIR=str(tmp_path / "cache"), MPLBACKEND="Agg")
    before = set(os.listdir(tmp_path))
    for i, payload in enumerate(payloads(str(marker))):
        model = hostile_model(tmp_path / f"m{i}.toml", payload, where)
        sim = subprocess.run([sys.executable, "-m", "idapbc", "simulate", model, "--engine", "c", "--t1", "0.2",
                              "--json"], capture_output=True, text=True, env=env, timeout=300)
        assert "Traceback" not in sim.stderr, sim.stderr
        assert sim.returncode in (0, 2), sim.stderr
        out = tmp_path / f"export{i}"
        exp = subprocess.run([sys.executable, "-m", "idapbc", "export", model, "--out", str(out)],
                             capture_output=True, text=True, env=env, timeout=300)
        assert "Traceback" not in exp.stderr, exp.stderr
        if exp.returncode == 0:
            c = out / "controller.c"
            assert c.exists()
            pre = subprocess.run([CC, "-std=c99", "-E", "-P", str(c)], capture_output=True, text=True)
            assert pre.returncode == 0 and "constructor" not in pre.stdout and "pwned" not in pre.stdout
            res = subprocess.run([CC, "-std=c99", "-fsyntax-only", "-Wall", str(c)], capture_output=True, text=True)
            assert res.returncode == 0, res.stderr
            assert "__attribute__" not in res.stderr
        assert not marker.exists(), f"code from the model file ran ({where}, payload {i})"
    after = set(os.listdir(tmp_path)) - before
    assert all(p.startswith(("m", "export", "cache")) for p in after), after


@needs_cc
@pytest.mark.parametrize("where", WHERE)
def test_hostile_text_through_the_python_api_compiled_controller(where, tmp_path, monkeypatch):
    from idapbc.design.modelfile import load_model

    marker = tmp_path / "MARKER"
    monkeypatch.setenv("IDAPBC_CACHE_DIR", str(tmp_path / "cache"))
    for i, payload in enumerate(payloads(str(marker))):
        bundle = load_model(hostile_model(tmp_path / f"m{i}.toml", payload, where))
        from idapbc.control.controllers import IDAPBC

        ctrl = IDAPBC(bundle.design)
        q = np.array([0.3, -0.2])
        u, _ = ctrl.numeric(backend="c")(q, np.zeros(2), np.zeros(0))
        ref, _ = ctrl.numeric(backend="python")(q, np.zeros(2), np.zeros(0))
        np.testing.assert_allclose(u, ref, rtol=1e-12, atol=1e-12)
        assert not marker.exists(), f"code from the model file ran ({where}, payload {i})"


def test_integers_beyond_int64_give_one_law_in_every_engine(tmp_path, monkeypatch):
    """A Vd with 2**64 inside: the JAX engine runs (no OverflowError), and the exported C, the
    compiled law and the Python law agree."""
    from idapbc import simulate
    from idapbc.control.controllers import IDAPBC
    from idapbc.design.modelfile import load_model

    monkeypatch.setenv("IDAPBC_CACHE_DIR", str(tmp_path / "cache"))
    path = tmp_path / "big.toml"
    path.write_text(TWO.replace('Vd = "k*(q1**2 + q2**2)/2"',
                                'Vd = "k*(q1**2 + q2**2)/2 + cos(18446744073709551616*q1)/18446744073709551616**3"'))
    ctrl = IDAPBC(load_model(str(path)).design)
    sol = simulate(ctrl.system, ctrl, [0.3, -0.2, 0, 0], 0.5, engine="jax")
    assert sol.success
    q, p = np.array([0.3, -0.2]), np.array([0.1, 0.2])
    ref, _ = ctrl.numeric(backend="python")(q, p, np.zeros(0))
    if CC is not None:
        got, _ = ctrl.numeric(backend="c")(q, p, np.zeros(0))
        np.testing.assert_allclose(got, ref, rtol=1e-12)
        c_sol = simulate(ctrl.system, ctrl, [0.3, -0.2, 0, 0], 0.5, engine="c")
        np.testing.assert_allclose(c_sol.y, sol.y, rtol=1e-9, atol=1e-12)


@needs_cc
def test_exported_zoo_controllers_are_strict_c99(tmp_path):
    """sympy prints sqrt(2) as M_SQRT2, which strict C99 <math.h> does not define: the export defines it."""
    from idapbc.control.compiled_law import export_c
    from idapbc.control.controllers import IDAPBC
    from idapbc.core import registry

    design = registry.system("pendubot").design()
    _, c = export_c(IDAPBC(design), tmp_path)
    res = subprocess.run([CC, "-std=c99", "-pedantic", "-Wall", "-Werror", "-c", c, "-o", str(tmp_path / "o.o")],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
