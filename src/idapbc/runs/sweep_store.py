"""A sweep's directory: lock, manifest, chunk files with their checksums, and reading them back.

``DIR/sweep.lock`` (:func:`sweep_lock`, an exclusive ``fcntl.flock``) keeps a second sweep out;
:func:`prepare_directory` writes or checks ``DIR/manifest.json`` (a resume must match the stored
spec and version); :func:`write_chunk` / :func:`read_chunk` store and verify each chunk
(``chunks/chunk_NNNNN.npz`` beside its sha256), :func:`finished_chunks` says which a resume can
keep, ``chunks.log`` records what was computed, and :func:`load_results` concatenates every
chunk in sample order.  What is computed is :mod:`idapbc.runs.sweep`.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import os
import socket
import time
import warnings
from collections.abc import Mapping
from contextlib import contextmanager

import numpy as np

from idapbc.core.fileio import atomic_write_bytes, safe_text
from idapbc.errors import SweepError
from idapbc.runs.sweep_spec import SweepSpec

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no lock
    fcntl = None  # type: ignore[assignment]

#: Manifest format (2: the spec holds the full scenario; 3: chunks carry sha256 files).
FORMAT = 3


# --------------------------------------------------------------------------- files


def _npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **dict(arrays))  # type: ignore[arg-type]  # numpy stub: savez(**arrays) reads as allow_pickle
    return buf.getvalue()


def chunk_path(directory: str, index: int) -> str:
    return os.path.join(directory, "chunks", f"chunk_{index:05d}.npz")


def _package_version() -> str:
    from idapbc.core._version import __version__

    return __version__


def _spec_diff(old: Mapping, new: Mapping, prefix: str = "") -> list[str]:
    keys = sorted(set(old) | set(new))
    out = []
    for k in keys:
        a, b = old.get(k), new.get(k)
        if a == b:
            continue
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += _spec_diff(a, b, f"{prefix}{k}.")
        else:
            out.append(f"{prefix}{k}: stored {a!r}, now {b!r}")
    return out


# ------------------------------------------------------------------ lock

#: Lock file of a sweep directory (``fcntl.flock``; the file holds the holder's pid and host).
LOCK_NAME = "sweep.lock"
_HELD: dict[str, list] = {}  # realpath -> [fd, depth]: this process's locks (re-entrant)


def _make_directory(directory: str) -> None:
    if os.path.islink(directory) and not os.path.exists(directory):
        raise SweepError(f"out: {directory} is a dangling symbolic link; choose another output directory")
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"out: cannot create the directory {directory} ({exc.strerror or exc}); "
                         "choose another output directory") from None
    if not os.path.isdir(directory):
        raise SweepError(f"out: {directory} is not a directory; choose another output directory")


@contextmanager
def sweep_lock(directory: str):
    """Hold ``DIR/sweep.lock`` (an exclusive ``fcntl.flock``) while a sweep writes into ``directory``.

    Re-entrant within a process; a second process gets a one-line :class:`SweepError` naming
    the holder.  The kernel drops the lock when its holder exits, even when it is killed.
    """
    directory = os.fspath(directory)
    key = os.path.realpath(directory)
    if key not in _HELD:
        _make_directory(directory)
        path = os.path.join(directory, LOCK_NAME)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise SweepError(f"out: cannot open the lock file {path} ({exc.strerror or exc}); "
                             "choose another output directory") from None
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                try:
                    holder = os.read(fd, 200).decode("utf-8", "replace").strip() or "holder unknown"
                finally:
                    os.close(fd)
                raise SweepError(f"out: {directory} is in use by another sweep ({holder}; lock file {path}); "
                                 "wait for it to finish or choose another output directory") from None
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"pid {os.getpid()} on {socket.gethostname()} since "
                         f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}\n".encode())
        except OSError:
            pass  # the lock itself holds; only the holder's note is missing
        _HELD[key] = [fd, 0]
    _HELD[key][1] += 1
    try:
        yield
    finally:
        _HELD[key][1] -= 1
        if _HELD[key][1] == 0:
            os.close(_HELD.pop(key)[0])  # closing the descriptor releases the flock


def _locked(fn):
    """Run ``fn(directory, ...)`` holding :func:`sweep_lock` on ``directory``."""

    @functools.wraps(fn)
    def wrapper(directory, *args, **kwargs):
        with sweep_lock(directory):
            return fn(directory, *args, **kwargs)

    return wrapper


# ------------------------------------------------------------------ manifest


def _chunk_files(directory: str) -> list[str]:
    """Names of the chunk files in ``DIR/chunks`` (finished or damaged)."""
    try:
        return sorted(f for f in os.listdir(os.path.join(directory, "chunks"))
                      if f.startswith("chunk_") and f.endswith(".npz"))
    except OSError:
        return []


def prepare_directory(directory: str, spec: SweepSpec, *, resume: bool, engine_note: str | None = None) -> dict:
    """Create or check ``directory``'s manifest; returns it.

    A resume (``resume=True``) must match the stored spec (the full scenario, with the model
    file's sha256) and package version exactly, else :class:`SweepError` says what differs.
    Without ``resume`` a directory holding chunk files is refused; a manifest without any
    chunk file (a start that failed before its first chunk) holds no results and is
    replaced, so a corrected re-run is never blocked.  The manifest records the engine
    (``spec.engine``, with ``engine_note``: why ``--engine auto`` fell back to JAX).
    """
    directory = os.fspath(directory)
    with sweep_lock(directory):
        return _prepare(directory, spec, resume, engine_note)


def _prepare(directory: str, spec: SweepSpec, resume: bool, engine_note: str | None = None) -> dict:
    path = os.path.join(directory, "manifest.json")
    manifest = {"format": FORMAT, "spec": spec.to_dict(), "digest": spec.digest(), "seed": spec.seed,
                "idapbc_version": _package_version(), "total": spec.total, "n_chunks": spec.n_chunks,
                "engine": spec.engine, **({"engine_fallback": engine_note} if engine_note else {})}
    chunks = _chunk_files(directory)
    fresh = "" if chunks else " (no chunk is finished: run without --resume to start afresh)"
    if os.path.lexists(path) and resume:
        try:
            with open(path, encoding="utf-8") as fh:
                stored = json.load(fh)
            if not isinstance(stored, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError, RecursionError) as exc:
            raise SweepError(f"out: {path} is not a readable sweep manifest ({exc}); "
                             + (f"{directory} holds {len(chunks)} chunk file(s): move them away or use a new "
                                "output directory" if chunks else "run without --resume to start afresh")) from None
        old_spec: dict = stored["spec"] if isinstance(stored.get("spec"), dict) else {}
        old_sc: dict = old_spec["scenario"] if isinstance(old_spec.get("scenario"), dict) else {}
        new_spec: dict = spec.to_dict()
        new_sc: dict = new_spec["scenario"]
        if old_sc.get("system") == new_sc.get("system") and old_sc.get("system_hash") != new_sc.get("system_hash"):
            raise SweepError(
                f"resume: the model file {new_sc.get('system')} changed since the sweep in {directory} started "
                f"(sha256 {str(old_sc.get('system_hash'))[:12]}..., now {str(new_sc.get('system_hash'))[:12]}...); "
                f"restore the file or sweep into a new output directory{fresh}")
        # a spec without "engine" is a JAX sweep (SweepSpec.to_dict leaves the default out)
        diffs = _spec_diff({"engine": "jax", **old_spec}, {"engine": "jax", **new_spec})
        if stored.get("idapbc_version") != manifest["idapbc_version"]:
            diffs.append(f"idapbc_version: stored {stored.get('idapbc_version')!r}, now {manifest['idapbc_version']!r}")
        if stored.get("format") != FORMAT:
            diffs.append(f"format: stored {stored.get('format')!r}, now {FORMAT}")
        if diffs:
            raise SweepError(f"resume: cannot resume the sweep in {directory}: its spec differs "
                             f"({'; '.join(diffs)}); rerun with the stored options or use a new output "
                             f"directory{fresh}")
        return stored
    if os.path.lexists(path):
        if chunks:
            raise SweepError(f"resume: {directory} already holds a sweep ({len(chunks)} chunk file(s)); add "
                             "--resume (resume=True) to continue it, or choose another output directory")
        # a start that failed before its first chunk left only its manifest: nothing to lose
        _log(directory, f"replaced the manifest of a start without chunks, pid {os.getpid()} at {time.time():.3f}")
    atomic_write_bytes(path, (json.dumps(manifest, indent=2) + "\n").encode())
    return manifest


# ------------------------------------------------------------------ chunks


def _checksum_path(path: str) -> str:
    return path + ".sha256"


def write_chunk(directory: str, index: int, arrays: Mapping[str, np.ndarray]) -> str:
    """Write the sha256 of chunk ``index`` (``chunk_NNNNN.npz.sha256``), then the chunk, each
    atomically.

    The checksum goes first, so a kill between the two leaves no chunk file (it is computed
    again) rather than a chunk without its checksum.  A chunk whose checksum file is missing or
    differs (a flipped bit, a foreign copy) is not finished: :func:`finished_chunks`
    recomputes it.  Returns the chunk's path.
    """
    path = chunk_path(directory, index)
    data = _npz_bytes(arrays)
    atomic_write_bytes(_checksum_path(path),
                       f"{hashlib.sha256(data).hexdigest()}  {os.path.basename(path)}\n".encode())
    atomic_write_bytes(path, data)
    return path


def read_chunk(directory: str, spec: SweepSpec, index: int) -> dict[str, np.ndarray]:
    """The arrays of chunk ``index``, checked against its sha256 and the spec's digest.

    Raises :class:`SweepError` (one line, with the reason) for a missing, damaged or
    foreign chunk; never a ``zipfile`` or NumPy error.
    """
    path = chunk_path(directory, index)
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        raise SweepError(f"resume: chunk {index} of the sweep in {directory} is missing; run again with "
                         "--resume to compute it") from None
    except OSError as exc:
        raise SweepError(f"resume: chunk {index} ({path}) cannot be read ({exc.strerror or exc})") from None
    try:
        with open(_checksum_path(path), encoding="ascii") as fh:
            want = fh.read(200).split()[0]
    except (OSError, UnicodeDecodeError, IndexError):
        raise SweepError(f"resume: chunk {index} ({path}) has no readable checksum file (a write cut short?)") \
            from None
    got = hashlib.sha256(data).hexdigest()
    if got != want:
        raise SweepError(f"resume: chunk {index} ({path}) is damaged: sha256 {got[:12]}..., recorded "
                         f"{want[:12]}...")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays: dict[str, np.ndarray] = {k: np.asarray(z[k]) for k in z.files}
    except Exception as exc:  # noqa: BLE001 - any decoding failure of a checksummed file is damage
        raise SweepError(f"resume: chunk {index} ({path}) cannot be decoded ({type(exc).__name__}: {exc})") from None
    if str(arrays.get("digest")) != spec.digest() or int(arrays.get("index", -1)) != index:
        raise SweepError(f"resume: chunk {index} ({path}) belongs to another sweep (digest "
                         f"{str(arrays.get('digest'))[:16]}, now {spec.digest()})")
    return arrays


def finished_chunks(directory: str, spec: SweepSpec) -> set[int]:
    """Indices of the chunk files present, intact (sha256) and of this spec.

    A chunk file that is present but damaged, unverifiable or foreign is reported with a
    ``RuntimeWarning`` and left out, so the sweep recomputes it.
    """
    done = set()
    for i in range(spec.n_chunks):
        if not os.path.lexists(chunk_path(directory, i)):
            continue
        try:
            read_chunk(directory, spec, i)
        except SweepError as exc:
            warnings.warn(safe_text(f"{str(exc).removeprefix('resume: ')}; recomputing it"), RuntimeWarning,
                          stacklevel=2)
            continue
        done.add(i)
    return done


def _log(directory: str, text: str) -> None:
    """Append a line to ``chunks.log`` (a record for people and tests; resumes read the chunk
    files and their checksums, which :func:`write_chunk` makes durable).  Written through to
    the OS, so a killed process keeps it; not fsynced: one ``fsync`` per chunk (5-20 ms here)
    on the main thread held the chunk pipeline for a diagnostic line."""
    with open(os.path.join(directory, "chunks.log"), "a", encoding="utf-8") as fh:
        fh.write(text + "\n")


def load_results(directory: str, spec: SweepSpec) -> dict[str, np.ndarray]:
    """All chunk files concatenated in sample order; every chunk must be present and intact
    (:func:`read_chunk`), else a one-line :class:`SweepError`."""
    parts = []
    for i in range(spec.n_chunks):
        z = read_chunk(directory, spec, i)
        parts.append({k: v for k, v in z.items() if k not in ("index", "digest")})
    out = {k: np.concatenate([p_[k] for p_ in parts], axis=0) for k in parts[0]}
    for name, vals in spec.sample().items():
        out[f"swept_{name}"] = vals
    return out
