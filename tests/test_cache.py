"""The artefact cache: hits return equal objects; damaged or foreign entries are rebuilt, never loaded."""

import os
import warnings

import pytest

from idapbc.core import cache


@pytest.fixture(autouse=True)
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("IDAPBC_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("IDAPBC_NO_CACHE", raising=False)
    return tmp_path


def _entries():
    d = cache.artefact_dir()
    return [os.path.join(d, n) for n in os.listdir(d) if n.endswith(".pkl")]


def test_hit_skips_the_build():
    calls = []
    build = lambda: calls.append(1) or {"value": 3}  # noqa: E731
    assert cache.cached("toy", {"a": 1}, build) == {"value": 3}
    assert cache.cached("toy", {"a": 1}, build) == {"value": 3}
    assert len(calls) == 1
    assert cache.cached("toy", {"a": 2}, build) == {"value": 3}   # other key: built again
    assert len(calls) == 2


def test_directory_is_private():
    cache.cached("toy", 1, lambda: 1)
    assert os.stat(cache.artefact_dir()).st_mode & 0o077 == 0


@pytest.mark.parametrize("damage", ["flip", "truncate", "garbage", "empty"])
def test_damaged_entry_is_rebuilt(damage):
    cache.cached("toy", "k", lambda: [1, 2, 3])
    (path,) = _entries()
    data = bytearray(open(path, "rb").read())
    if damage == "flip":
        data[-5] ^= 0xFF
    elif damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "garbage":
        data = bytearray(b"not a cache entry at all")
    else:
        data = bytearray()
    open(path, "wb").write(bytes(data))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert cache.cached("toy", "k", lambda: [4, 5, 6]) == [4, 5, 6]
    assert any("damaged entry" in str(w.message) for w in caught)
    assert cache.cached("toy", "k", lambda: None) == [4, 5, 6]   # rewritten intact


def test_entry_of_another_key_is_not_loaded(monkeypatch):
    cache.cached("toy", "k1", lambda: "one")
    key2 = cache.key_of("toy", "k2")
    # Put k1's bytes where k2's entry would be: the stored key differs, so it must be rebuilt.
    (path,) = _entries()
    os.replace(path, cache._path("toy", key2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert cache.cached("toy", "k2", lambda: "two") == "two"


def test_new_version_misses(monkeypatch):
    cache.cached("toy", "k", lambda: "old")
    monkeypatch.setattr(cache, "version", lambda: "999.0")
    assert cache.cached("toy", "k", lambda: "new") == "new"


def test_disabled_neither_reads_nor_writes(monkeypatch):
    monkeypatch.setenv("IDAPBC_NO_CACHE", "1")
    cache.cached("toy", "k", lambda: 1)
    assert not os.path.isdir(cache.artefact_dir()) or not _entries()
    monkeypatch.delenv("IDAPBC_NO_CACHE")
    with cache.disabled():
        cache.cached("toy", "k", lambda: 1)
    assert not os.path.isdir(cache.artefact_dir()) or not _entries()


def test_a_design_round_trips_and_still_verifies():
    from idapbc.design.disk_on_disk import disk_on_disk_design

    first = cache.cached("design", "disk", disk_on_disk_design)
    again = cache.cached("design", "disk", lambda: pytest.fail("should be a hit"))
    assert again is not first and again.verify().passed


# ----------------------------------------------------------------------------- end to end (CLI)

SIM = ["simulate", "acrobot", "--controller", "ida-pbc", "--x0", "3.141592653589793,0,0,0", "--t1", "2", "--json"]


def _cli(args, tmp_path):
    """Run the CLI in a fresh process (a warm run must not lean on this process's memory)."""
    import subprocess
    import sys

    env = dict(os.environ, IDAPBC_CACHE_DIR=str(tmp_path), PYTHONPATH=os.pathsep.join(
        [os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "src"),
         os.environ.get("PYTHONPATH", "")]))
    env.pop("IDAPBC_NO_CACHE", None)
    out = subprocess.run([sys.executable, "-m", "idapbc.cli", *args], capture_output=True, text=True, env=env,
                         timeout=600)
    return out.returncode, out.stdout, out.stderr


@pytest.mark.slow  # five CLI processes (~30 s); the unit tests above corrupt entries too
def test_warm_cli_runs_match_cold_ones_and_damage_rebuilds(tmp_path):
    """verify and simulate: a warm run (load) prints what a cold one (derive, store) printed; a corrupted
    entry is rebuilt (and warned about), never loaded."""
    import json

    cold_v = _cli(["verify", "acrobot", "--json"], tmp_path)
    cold_s = _cli(SIM, tmp_path)
    assert cold_v[0] == 0 and cold_s[0] == 0, cold_v[2] + cold_s[2]
    kinds = sorted(os.path.basename(p).split("-")[0] for p in _entries())
    assert "design" in kinds and "verify" in kinds    # the design and its verification result were stored
    warm_v = _cli(["verify", "acrobot", "--json"], tmp_path)
    warm_s = _cli(SIM, tmp_path)
    assert warm_v[1] == cold_v[1] and json.loads(warm_v[1])["passed"]
    assert warm_s[1] == cold_s[1]
    for path in _entries():  # flip a payload byte of every entry: each must be rebuilt, not loaded
        data = bytearray(open(path, "rb").read())
        data[-3] ^= 0xFF
        open(path, "wb").write(bytes(data))
    again_v = _cli(["verify", "acrobot", "--json"], tmp_path)
    assert again_v[1] == cold_v[1] and "damaged entry" in again_v[2]
    assert sorted(os.path.basename(p).split("-")[0] for p in _entries()) == kinds  # rewritten intact
