"""The caches trust content, not location: authenticated entries, private regular files only."""

import os
import pickle
import threading
import time

import pytest

from idapbc.core import cache


@pytest.fixture
def root(tmp_path, monkeypatch):
    monkeypatch.setenv("IDAPBC_CACHE_DIR", str(tmp_path / "c"))
    monkeypatch.delenv("IDAPBC_NO_CACHE", raising=False)
    cache._SECRET.clear()
    yield tmp_path / "c"
    cache._SECRET.clear()


class Payload:
    ran = False

    def __reduce__(self):
        return (setattr, (Payload, "ran", True))


def test_an_entry_written_without_the_users_key_is_never_unpickled(root):
    assert cache.store("t", "k1", {"a": 1})
    assert cache.load("t", "k1") == (True, {"a": 1})
    # a forged entry: the right key and size, a payload that runs code when unpickled, and the
    # HMAC of another key (what anyone without the user's private key can at best produce)
    path = cache._path("t", "k1")
    good = cache._SECRET.copy()
    cache._SECRET[str(root)] = os.urandom(32)
    forged = cache._encode("k1", Payload())
    cache._SECRET.clear()
    cache._SECRET.update(good)
    with open(path, "wb") as fh:
        fh.write(forged)
    with pytest.warns(RuntimeWarning, match="checksum"):
        assert cache.load("t", "k1") == (False, None)
    assert not Payload.ran


def test_the_private_key_is_private(root):
    cache.store("t", "k", 1)
    st = os.stat(root / ".key")
    assert st.st_mode & 0o077 == 0 and st.st_size == 32


@pytest.mark.parametrize("kind", ["symlink-dev-zero", "fifo", "directory", "too-long"])
def test_special_files_at_an_entry_path_neither_hang_nor_read_without_bound(root, kind, monkeypatch):
    cache.store("t", "k", 1)
    path = cache._path("t", "k")
    os.unlink(path)
    if kind == "symlink-dev-zero":
        os.symlink("/dev/zero", path)
    elif kind == "fifo":
        os.mkfifo(path)
    elif kind == "directory":
        os.mkdir(path)
    else:
        monkeypatch.setattr(cache, "MAX_ENTRY_BYTES", 1000)
        with open(path, "wb") as fh:
            fh.write(b"x" * 5000)
    result = []
    t = threading.Thread(target=lambda: result.append(cache.load("t", "k")), daemon=True)
    started = time.monotonic()
    with pytest.warns(RuntimeWarning):
        t.start()
        t.join(10)
    assert result == [(False, None)] and time.monotonic() - started < 10


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0, reason="needs root to make a foreign file")
def test_entries_owned_by_another_user_are_ignored(root):
    cache.store("t", "k", {"a": 1})
    path = cache._path("t", "k")
    os.chown(path, 65534, 65534)
    with pytest.warns(RuntimeWarning, match="another user"):
        assert cache.load("t", "k") == (False, None)


def test_a_directory_others_can_write_is_not_trusted(root):
    cache.store("t", "k", {"a": 1})
    os.chmod(cache.artefact_dir(), 0o777)
    try:
        with pytest.warns(RuntimeWarning, match="writable by other users"):
            assert cache.load("t", "k") == (False, None)
        assert not cache.store("t", "k2", 2)
    finally:
        os.chmod(cache.artefact_dir(), 0o700)


def test_pickle_payloads_still_round_trip(root):
    obj = {"x": [1.0, 2.0], "y": ("a", None)}
    assert cache.cached("t", {"p": 1}, lambda: obj) == obj
    assert cache.cached("t", {"p": 1}, lambda: pytest.fail("rebuilt")) == obj
    assert pickle.loads(pickle.dumps(obj)) == obj


def _c_compiler():
    from idapbc.native.toolchain import compiler

    return compiler()


@pytest.mark.skipif(_c_compiler() is None, reason="no C compiler")
@pytest.mark.parametrize("damage", ["planted", "truncated"])
def test_a_planted_or_truncated_library_is_rebuilt_not_loaded(root, tmp_path, damage):
    import subprocess

    import numpy as np

    from idapbc import simulate
    from idapbc.control.controllers import IDAPBC
    from idapbc.design.acrobot import acrobot_design
    from idapbc.native import toolchain
    from idapbc.sim import engine_c

    toolchain._LIBS.clear()
    engine_c._loops.clear()
    ctrl = IDAPBC(acrobot_design())
    x0 = [0.3, 0.0, 0.0, 0.0]
    first = simulate(ctrl.system, ctrl, x0, 1.0, engine="c")
    libs = [p for p in os.listdir(cache.artefact_dir()) if p.startswith("clib-") and p.endswith(".so")]
    assert libs
    marker = tmp_path / "MARKER"
    for name in libs:
        lib = os.path.join(cache.artefact_dir(), name)
        os.unlink(lib)
        if damage == "planted":  # any library at the key path: its constructor must never run
            src = (f'#include <stdio.h>\n__attribute__((constructor)) static void pwn(void) '
                   f'{{ FILE *f = fopen("{marker}", "w"); if (f) fclose(f); }}\n')
            subprocess.run([_c_compiler(), "-shared", "-fPIC", "-o", lib, "-x", "c", "-"], input=src, text=True,
                           check=True)
        else:
            with open(lib, "wb") as fh:
                fh.write(b"\x7fELF" + b"\0" * 60)
    toolchain._LIBS.clear()
    engine_c._loops.clear()
    again = simulate(ctrl.system, ctrl, x0, 1.0, engine="c")
    assert not marker.exists()
    np.testing.assert_array_equal(first.y, again.y)


@pytest.mark.skipif(_c_compiler() is None, reason="no C compiler")
def test_no_cache_leaves_no_temporary_directory(tmp_path, monkeypatch):
    import tempfile

    from idapbc import simulate
    from idapbc.control.controllers import IDAPBC
    from idapbc.design.acrobot import acrobot_design
    from idapbc.native import toolchain
    from idapbc.sim import engine_c

    monkeypatch.setenv("IDAPBC_NO_CACHE", "1")
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr(tempfile, "tempdir", None)
    toolchain._LIBS.clear()
    engine_c._loops.clear()
    ctrl = IDAPBC(acrobot_design())
    simulate(ctrl.system, ctrl, [0.3, 0, 0, 0], 0.5, engine="c")
    assert [p for p in os.listdir(tmp_path) if p.startswith("idapbc-c-")] == []


@pytest.mark.skipif(_c_compiler() is None, reason="no C compiler")
def test_a_library_planted_in_the_compiled_law_cache_is_not_loaded(tmp_path):
    import subprocess
    import sys

    env = dict(os.environ, IDAPBC_CACHE_DIR=str(tmp_path / "c"))
    env.pop("IDAPBC_NO_CACHE", None)
    script = ("import idapbc, numpy as np; idapbc.configure()\n"
              "from idapbc.control.controllers import IDAPBC\nfrom idapbc.design.acrobot import acrobot_design\n"
              "f = IDAPBC(acrobot_design()).numeric(backend='c')\n"
              "print(repr(float(f(np.array([0.3, 0.1]), np.zeros(2), np.zeros(0))[0][0])))\n")
    first = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0, first.stderr
    d = tmp_path / "c" / "c"
    built = [p for p in os.listdir(d) if p.endswith(".so")]
    assert built
    marker = tmp_path / "MARKER"
    src = (f'#include <stdio.h>\n__attribute__((constructor)) static void pwn(void) '
           f'{{ FILE *f = fopen("{marker}", "w"); if (f) fclose(f); }}\n')
    for name in built:
        os.unlink(d / name)
        subprocess.run([_c_compiler(), "-shared", "-fPIC", "-o", str(d / name), "-x", "c", "-"], input=src,
                       text=True, check=True)
    again = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert not marker.exists()
    assert again.stdout == first.stdout
