"""The artefact cache: hits return equal objects; damaged or foreign entries are rebuilt, never loaded."""

import os
import warnings

import pytest

from idapbc import cache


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
