"""The one C toolchain: find the compiler, build a shared library into the private artefact cache,
load it only when its digest matches, and pick a SIMD target this CPU runs.

Used by the C engine (:mod:`idapbc.sim.engine_c`) and by the compiled control laws
(:mod:`idapbc.native.codegen`).  It knows no model, controller or engine.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import tempfile
from collections.abc import Callable
from typing import Any

from idapbc.core import cache
from idapbc.errors import CEngineUnavailable

_FLAGS = ("-std=c99", "-O3", "-fPIC", "-shared")


_LIBS: dict[str, Any] = {}


_OPENMP: dict[str, bool] = {}


def compiler() -> str | None:
    """``$CC``, else ``cc``, ``gcc`` or ``clang`` on the PATH; :func:`idapbc.native.codegen.c_compiler`
    calls this (codegen imports SymPy, this module does not)."""
    import shutil

    env = os.environ.get("CC")
    if env:  # the user's choice: used when it is an executable, never silently replaced by another
        return shutil.which(env)
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _openmp_works(cc: str) -> bool:
    if cc not in _OPENMP:
        with tempfile.TemporaryDirectory() as tmp:
            src = os.path.join(tmp, "t.c")
            with open(src, "w") as fh:
                fh.write("#include <omp.h>\nint f(void) { return omp_get_max_threads(); }\n")
            res = subprocess.run([cc, *_FLAGS, "-fopenmp", "-o", os.path.join(tmp, "t.so"), src],
                                 capture_output=True, text=True)
            _OPENMP[cc] = res.returncode == 0
    return _OPENMP[cc]


def library_key(source: str, cc: str, flags) -> str:
    return hashlib.sha256("\0".join((source, cc, *flags)).encode()).hexdigest()  # the source states its ABI


def _private_cache() -> bool:
    """Whether the artefact cache is on and its directory private to this user (libraries are kept
    there only then)."""
    if not cache.enabled():
        return False
    try:
        cache.private_dir(cache.artefact_dir())
    except OSError:
        return False
    return True


#: Prefix of the private temporary build directories (removed once their library is loaded).
_TMP_PREFIX = "idapbc-c-"


def _build_dir() -> str:
    """The artefact cache when private (:func:`_private_cache`), else a fresh private temporary
    directory that :func:`load_library` removes once the library is loaded."""
    return cache.artefact_dir() if _private_cache() else tempfile.mkdtemp(prefix=_TMP_PREFIX)


def index_key(source: str, target=()) -> str:
    """The artefact-cache key of the index entry of ``source``'s library built for ``target``
    (the ISA flags of a SIMD build: a cache shared by machines of different CPUs keeps one
    library per target, and a machine only loads a target its CPU has)."""
    text = hashlib.sha256(source.encode()).hexdigest()
    if target:
        text += "\0" + " ".join(target)
    return cache.key_of("clib-index", text)


def load_library(source: str, target=(), declare: Callable[[Any], Any] = lambda lib: lib):
    """The compiled library of ``source`` (from the artefact cache when intact, else built);
    ``target``: extra ISA flags (a SIMD build); ``declare`` sets the argument types of the library's
    functions (and may refuse it with :class:`CEngineUnavailable`)."""
    hit = _LIBS.get(source)
    if hit is not None:
        return hit
    index = cache.load("clib-index", index_key(source, target))
    if index[0] and isinstance(index[1], dict):  # the warm path: no compiler call at all
        path, digest = index[1].get("path"), index[1].get("sha256")
        try:
            # loaded only when the file is ours, regular, and its digest is the one recorded at build time
            if isinstance(path, str) and isinstance(digest, str) and cache.trusted_file(path, digest):
                lib = declare(ctypes.CDLL(path))
                _LIBS[source] = lib
                return lib
        except (OSError, CEngineUnavailable):
            pass
    path = build(source, target)
    try:
        lib = declare(ctypes.CDLL(path))
    finally:
        if os.path.basename(os.path.dirname(path)).startswith(_TMP_PREFIX):  # a temporary build: no file needed
            import shutil

            shutil.rmtree(os.path.dirname(path), ignore_errors=True)
    _LIBS[source] = lib
    return lib


def build(source: str, target=()) -> str:
    """Compile ``source`` into the artefact cache; returns the library's path (records its checksum).
    ``target``: the ISA flags of a SIMD build (linked with libmvec)."""
    cc = compiler()
    if cc is None:
        raise CEngineUnavailable(compiler_problem())
    omp = _openmp_works(cc)
    flags = _FLAGS + (("-fopenmp",) if omp else ())
    libs = ["-lm"]
    if target:
        flags += tuple(target) + (() if omp else ("-fopenmp-simd",))
        libs = ["-lmvec", "-lm"]
    key = library_key(source, cc, flags)
    directory = _build_dir()
    path = os.path.join(directory, f"clib-{key[:32]}.so")
    fd, tmp_src = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=".c")
    tmp_lib = tmp_src[:-2] + ".so"
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(source)
        res = subprocess.run([cc, *flags, "-o", tmp_lib, tmp_src, *libs], capture_output=True, text=True)
        if res.returncode != 0:
            raise CEngineUnavailable(f"{cc} failed on the generated closed loop: {res.stderr.strip()[:300]}")
        os.replace(tmp_lib, path)  # a new inode: a process that loaded the old file keeps its copy
    finally:
        for p in (tmp_src, tmp_lib):
            if os.path.exists(p):
                os.unlink(p)
    if _private_cache():
        cache.store("clib-index", index_key(source, target),
                    {"path": path, "sha256": cache.file_sha256(path), "flags": flags, "cc": cc})
    return path


#: ISA flags of the SIMD builds, by lanes W, and the CPU features each needs.  Explicit flags, not
#: -march=native: the library needs exactly these features (checked before loading), and the
#: flags are part of its cache keys.  -fno-math-errno lets sqrt vectorise (no -ffast-math: the
#: NaN/inf handling of the error norm and of the divergence event must stay IEEE).
_SIMD_TARGETS = {8: (("-mavx512f", "-mavx512vl", "-mavx512dq", "-mavx2", "-mfma", "-mprefer-vector-width=512",
                      "-fno-math-errno"), ("avx512f", "avx512vl", "avx512dq", "avx2", "fma"), "_ZGVeN8{}_{}"),
                 4: (("-mavx2", "-mfma", "-fno-math-errno"), ("avx2", "fma"), "_ZGVdN4{}_{}")}


_CPU: dict = {}


def _cpu_flags() -> frozenset | None:
    """This CPU's feature flags (Linux /proc/cpuinfo), or None where unknown."""
    if "flags" not in _CPU:
        flags = None
        try:
            with open("/proc/cpuinfo") as fh:
                for line in fh:
                    if line.startswith("flags"):
                        flags = frozenset(line.split(":", 1)[1].split())
                        break
        except OSError:
            pass
        _CPU["flags"] = flags
    return _CPU["flags"]


def _libmvec():
    if "mvec" not in _CPU:
        try:
            _CPU["mvec"] = ctypes.CDLL("libmvec.so.1")
        except OSError:
            _CPU["mvec"] = None
    return _CPU["mvec"]


def available() -> bool:
    """Whether a C compiler is on the PATH (the engine may still fail on odd expressions)."""
    return compiler() is not None


def compiler_problem() -> str:
    """Why :func:`compiler` found none, in one line with what to do."""
    env = os.environ.get("CC")
    if env:
        more = " (CC must name one program, without flags)" if " " in env.strip() else ""
        return f"CC={env!r} is not an executable on the PATH{more}; set CC to a C compiler or unset it"
    return "no C compiler found (set CC or install cc/gcc)"
