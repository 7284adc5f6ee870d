"""Building generated C: the compiler (:mod:`idapbc.native.toolchain`), the private cache of compiled
control laws (``cbuild-index``, digest-checked before loading), the CPython extension that wraps a
law for the step-wise controller, and ``sympy.cse`` for every C printer.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import tempfile
from collections.abc import Sequence

import numpy as np
import sympy as sp

from idapbc.errors import CodegenError, ExpressionTypeError, IDAPBCError  # noqa: F401  (CodegenError re-exported)


def _cse(exprs: Sequence[sp.Expr], prefix: str):
    return sp.cse(list(exprs), symbols=sp.numbered_symbols(prefix), optimizations="basic")


# --------------------------------------------------------------------------- flat Python


# --------------------------------------------------------------------------- compilation

def c_compiler() -> str | None:
    """The C compiler to use: ``$CC``, else ``cc``, ``gcc`` or ``clang`` on the PATH (None if none)."""
    from idapbc.native.toolchain import compiler  # one lookup for both C paths

    return compiler()


def cache_dir() -> str:
    """Where compiled controllers are kept: ``$IDAPBC_CACHE_DIR`` or ``~/.cache/idapbc/c``."""
    root = os.environ.get("IDAPBC_CACHE_DIR")
    if not root:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        root = os.path.join(base, "idapbc")
    return os.path.join(root, "c")


_CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared")


def compile_shared(h: str, c: str) -> str:
    try:
        return _compile_shared(h, c)
    except OSError as exc:
        raise CodegenError(f"cannot build the controller library in {cache_dir()} ({exc}); set IDAPBC_CACHE_DIR "
                           "to a writable folder") from None


def _compile_shared(h: str, c: str) -> str:
    """Compile the generated source into a shared library in the cache (keyed by a hash of the
    source and flags); returns its path.  Raises :class:`CodegenError` without a compiler."""
    cc = c_compiler()
    if cc is None:
        from idapbc.native.toolchain import compiler_problem

        raise CodegenError(f"{compiler_problem()}; or use backend='python'")
    key = hashlib.sha256("\0".join((h, c, cc, *_CFLAGS)).encode()).hexdigest()[:24]
    d = _private_cache_dir()
    lib = os.path.join(d, f"ctrl_{key}.so")
    if _trusted_build(lib):
        return lib
    with tempfile.TemporaryDirectory(dir=d) as tmp:
        with open(os.path.join(tmp, "controller.h"), "w") as f:
            f.write(h)
        src = os.path.join(tmp, "controller.c")
        with open(src, "w") as f:
            f.write(c)
        out = os.path.join(tmp, "lib.so")
        res = subprocess.run([cc, *_CFLAGS, "-o", out, src, "-lm"], capture_output=True, text=True)
        if res.returncode != 0:
            raise CodegenError(f"{cc} failed on the generated controller: {res.stderr.strip()[:500]}")
        os.replace(out, lib)  # atomic: a parallel build of the same key is harmless
    _record_build(lib)
    return lib


def _private_cache_dir() -> str:
    """:func:`cache_dir`, created private (0700) and checked to be ours and writable by nobody else."""
    from idapbc.core import cache

    d = cache_dir()
    try:
        cache.private_dir(d)
    except cache.UntrustedFile as exc:
        raise CodegenError(f"will not build or load compiled code in {d}: {exc}; set IDAPBC_CACHE_DIR to a folder "
                           "only you can write") from None
    return d


def _trusted_build(path: str) -> bool:
    """Whether ``path`` is a library this user built: its SHA-256 matches the one recorded (in an
    authenticated artefact-cache entry) when it was built.  A planted or damaged file is rebuilt."""
    from idapbc.core import cache

    hit, rec = cache.load("cbuild-index", cache.key_of("cbuild-index", os.path.abspath(path)))
    return bool(hit and isinstance(rec, str) and cache.trusted_file(path, rec))


def _record_build(path: str) -> None:
    from idapbc.core import cache

    cache.store("cbuild-index", cache.key_of("cbuild-index", os.path.abspath(path)), cache.file_sha256(path))


# --------------------------------------------------------------------------- CPython extension

_EXT_TEMPLATE = r"""
/* CPython binding of the generated controller (idapbc); the laws are in controller.c. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <string.h>
#include "controller.c"

static PyObject *err_type = NULL;

static int read_vec(PyObject *o, double *dst, Py_ssize_t n, const char *name)
{
    if (PyArray_Check(o)) {
        PyArrayObject *a = (PyArrayObject *)o;
        if (PyArray_TYPE(a) == NPY_DOUBLE && PyArray_NDIM(a) == 1 && PyArray_IS_C_CONTIGUOUS(a)) {
            if (PyArray_DIM(a, 0) != n) {
                PyErr_Format(err_type, "%s must have %zd entries, got %zd", name, n, (Py_ssize_t)PyArray_DIM(a, 0));
                return -1;
            }
            if (n) memcpy(dst, PyArray_DATA(a), (size_t)n * sizeof(double));
            return 0;
        }
    }
    PyObject *seq = PySequence_Fast(o, "");
    if (!seq) {
        PyErr_Clear();
        PyErr_Format(err_type, "%s must be a 1-D sequence of %zd numbers", name, n);
        return -1;
    }
    Py_ssize_t len = PySequence_Fast_GET_SIZE(seq);
    if (len != n) {
        Py_DECREF(seq);
        PyErr_Format(err_type, "%s must have %zd entries, got %zd", name, n, len);
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; ++i) {
        dst[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        if (dst[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            PyErr_Clear();
            PyErr_Format(err_type, "%s must contain numbers", name);
            return -1;
        }
    }
    Py_DECREF(seq);
    return 0;
}

static PyObject *new_vec(const double *src, npy_intp n)
{
    PyObject *a = PyArray_SimpleNew(1, &n, NPY_DOUBLE);
    if (a && n) memcpy(PyArray_DATA((PyArrayObject *)a), src, (size_t)n * sizeof(double));
    return a;
}

static PyObject *control(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double q[IDAPBC_N], p[IDAPBC_N], xi[IDAPBC_K ? IDAPBC_K : 1], u[IDAPBC_M], xd[IDAPBC_K ? IDAPBC_K : 1];
    (void)self;
    if (nargs < 2 || nargs > 3) {
        PyErr_SetString(err_type, "call as f(q, p, xi)");
        return NULL;
    }
    if (read_vec(args[0], q, IDAPBC_N, "q") || read_vec(args[1], p, IDAPBC_N, "p"))
        return NULL;
    if (nargs == 3) {
        if (read_vec(args[2], xi, IDAPBC_K, "xi")) return NULL;
    } else if (IDAPBC_K) {
        PyErr_Format(err_type, "xi must have %d entries, got none", IDAPBC_K);
        return NULL;
    }
    idapbc_control(q, p, xi, u, xd);
    PyObject *uo = new_vec(u, IDAPBC_M), *xo = new_vec(xd, IDAPBC_K);
    if (!uo || !xo) { Py_XDECREF(uo); Py_XDECREF(xo); return NULL; }
    PyObject *out = PyTuple_Pack(2, uo, xo);
    Py_DECREF(uo); Py_DECREF(xo);
    return out;
}

static PyObject *momentum(PyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    double q[IDAPBC_N], v[IDAPBC_N], p[IDAPBC_N];
    (void)self;
    if (nargs != 2) { PyErr_SetString(err_type, "call as momentum(q, qdot)"); return NULL; }
    if (read_vec(args[0], q, IDAPBC_N, "q") || read_vec(args[1], v, IDAPBC_N, "qdot")) return NULL;
    idapbc_momentum(q, v, p);
    return new_vec(p, IDAPBC_N);
}

static PyObject *set_error(PyObject *self, PyObject *cls)
{
    (void)self;
    Py_XDECREF(err_type);
    Py_INCREF(cls);
    err_type = cls;
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"control", (PyCFunction)(void (*)(void))control, METH_FASTCALL, "u, xi_dot = control(q, p, xi)"},
    {"momentum", (PyCFunction)(void (*)(void))momentum, METH_FASTCALL, "p = momentum(q, qdot)"},
    {"set_error", set_error, METH_O, "exception type for bad input"},
    {NULL, NULL, 0, NULL}
};

static struct PyModuleDef moddef = {PyModuleDef_HEAD_INIT, "@NAME@", NULL, -1, methods, NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit_@NAME@(void)
{
    import_array();
    err_type = PyExc_ValueError;
    Py_INCREF(err_type);
    return PyModule_Create(&moddef);
}
"""


def compile_extension(h: str, c: str):
    try:
        return _compile_extension(h, c)
    except (OSError, ImportError) as exc:
        raise CodegenError(f"cannot build or load the controller extension in {cache_dir()} ({exc}); set "
                           "IDAPBC_CACHE_DIR to a writable folder") from None


def _compile_extension(h: str, c: str):
    """Compile the generated controller as a CPython extension (cached like :func:`compile_shared`)
    and import it; returns the module (functions ``control``, ``momentum``, ``set_error``).
    Raises :class:`CodegenError` when no compiler or no Python/NumPy headers are available."""
    import importlib.machinery
    import importlib.util
    import sysconfig

    cc = c_compiler()
    if cc is None:
        from idapbc.native.toolchain import compiler_problem

        raise CodegenError(f"{compiler_problem()}; or use backend='python'")
    py_inc = sysconfig.get_paths().get("include", "")
    if not os.path.exists(os.path.join(py_inc, "Python.h")):
        raise CodegenError(f"no Python headers (Python.h) in {py_inc}")
    np_inc = np.get_include()
    flags = ("-O2", "-fPIC", "-shared", f"-I{py_inc}", f"-I{np_inc}")
    key = hashlib.sha256("\0".join((h, c, _EXT_TEMPLATE, cc, *flags, np.__version__)).encode()).hexdigest()[:24]
    name = f"_idapbc_ctrl_{key}"
    suffix = importlib.machinery.EXTENSION_SUFFIXES[0]
    d = _private_cache_dir()
    path = os.path.join(d, name + suffix)
    if not _trusted_build(path):
        with tempfile.TemporaryDirectory(dir=d) as tmp:
            for fname, text in (("controller.h", h), ("controller.c", c),
                                ("module.c", _EXT_TEMPLATE.replace("@NAME@", name))):
                with open(os.path.join(tmp, fname), "w") as f:
                    f.write(text)
            out = os.path.join(tmp, "mod" + suffix)
            res = subprocess.run([cc, *flags, "-o", out, os.path.join(tmp, "module.c"), "-lm"],
                                 capture_output=True, text=True)
            if res.returncode != 0:
                raise CodegenError(f"{cc} failed on the controller extension: {res.stderr.strip()[:500]}")
            os.replace(out, path)
        _record_build(path)
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None  # path is an extension module built above
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
