"""C export: the generated controller.c/.h compile as C99 with only math.h and agree with the
Python law at 1000 random states to 1e-12 (relative, or absolute below 1)."""

import ctypes
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

import idapbc

if hasattr(idapbc, "configure"):
    idapbc.configure()

from idapbc.control.compiled_law import export_c  # noqa: E402
from idapbc.core.lambdify import numpy_function  # noqa: E402
from zoo_controllers import zoo_controller

CC = shutil.which("cc")
CASES = [("acrobot", "ida-pbc"), ("acrobot", "adaptive-friction"), ("disk-on-disk", "ida-pbc"),
         ("disk-on-disk", "adaptive-potential"), ("disk-on-disk", "adaptive-potential-st")]

HARNESS = r"""
#include "controller.h"
void batch(int count, const double *Q, const double *P, const double *XI, double *U, double *XD)
{
    int i;
    for (i = 0; i < count; ++i)
        idapbc_control(Q + i * IDAPBC_N, P + i * IDAPBC_N, XI + i * (IDAPBC_K ? IDAPBC_K : 1),
                       U + i * IDAPBC_M, XD + i * (IDAPBC_K ? IDAPBC_K : 1));
}
"""




@pytest.mark.skipif(CC is None, reason="no system C compiler (cc)")
@pytest.mark.parametrize("system,name", CASES)
def test_exported_c_matches_python_law(system, name, tmp_path):
    ctrl = zoo_controller(system, name)
    hp, cp = export_c(ctrl, tmp_path, scenario_comment=f"zoo {system}, controller {name}")
    h, c = open(hp).read(), open(cp).read()
    # Self-describing: scenario, system and every parameter as a named constant.
    assert f"zoo {system}, controller {name}" in c and ctrl.system.name in c and ctrl.key in c
    for key, value in ctrl.subs().items():
        if any(key in e.free_symbols for e in list(ctrl.u) + list(ctrl.xi_dot)):
            m = re.search(rf"static const double (par_{re.escape(key.name)}) = ([^;]+);", c)
            assert m and float(m.group(2)) == float(value), key
    assert re.findall(r"#include <([^>]+)>", c + h) == ["math.h"]
    (tmp_path / "harness.c").write_text(HARNESS)
    lib = tmp_path / "libctrl.so"
    res = subprocess.run([CC, "-std=c99", "-pedantic", "-Wall", "-Wextra", "-Werror", "-O2", "-fPIC", "-shared",
                          "-o", str(lib), str(cp), str(tmp_path / "harness.c"), "-lm"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    s, k = ctrl.system, ctrl.n_states
    N = 1000
    rng = np.random.default_rng(2024)
    Q = rng.uniform(-np.pi, np.pi, (N, s.n))
    P = rng.uniform(-2, 2, (N, s.n))
    XI = rng.uniform(-1, 1, (N, k)) + ctrl.default_xi0()
    XIc = XI if k else np.zeros((N, 1))
    U, XD = np.zeros((N, s.m)), np.zeros((N, max(k, 1)))
    dll = ctypes.CDLL(str(lib))
    ptr = ctypes.c_void_p
    dll.batch.argtypes = [ctypes.c_int] + [ptr] * 5
    arrays = [np.ascontiguousarray(a) for a in (Q, P, XIc)]
    dll.batch(N, *(ptr(a.ctypes.data) for a in arrays), ptr(U.ctypes.data), ptr(XD.ctypes.data))
    u_sym, xi_sym = ctrl.numeric_laws()
    groups = [s.q, s.p, ctrl.state_symbols]
    u_ref = numpy_function(groups, u_sym)(Q, P, XI).reshape(N, s.m)
    rel = np.abs(U - u_ref) / np.maximum(np.abs(u_ref), 1.0)
    if k:
        xd_ref = numpy_function(groups, xi_sym)(Q, P, XI).reshape(N, k)
        rel = np.hstack([rel, np.abs(XD - xd_ref) / np.maximum(np.abs(xd_ref), 1.0)])
    assert np.all(np.isfinite(U)) and rel.max() <= 1e-12, rel.max()
    os.remove(lib)


def test_export_refuses_non_controller(tmp_path):
    with pytest.raises(TypeError, match="expected a Controller"):
        export_c("ida-pbc", tmp_path)
