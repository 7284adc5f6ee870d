"""A persistent cache of derived artefacts (designs, verification reports, controllers, code).

Deriving a design with SymPy takes about a second; loading it back takes milliseconds.  Entries
are keyed by a SHA-256 of everything that determines them (the caller's key parts: model content,
design, gains) plus the library version and a digest of the package's source files, so a changed
model, a new release or an edited checkout never loads an old artefact.

Location: ``$IDAPBC_CACHE_DIR/artefacts`` (default ``~/.cache/idapbc/artefacts``), created with
mode 0700 because entries are pickles: only the user who wrote them should be able to write them.
``IDAPBC_NO_CACHE=1`` (or :func:`disabled`) turns the cache off.

Safety: the cache trusts content, not location.  An entry stores its full key and an HMAC-SHA256
of its payload under a key private to the user (``.key`` in the cache root, mode 0600), so an
entry written by anyone else fails the check and is never unpickled.  Entries are read only when
they are regular files (no symlinks, FIFOs or devices) owned by the user and at most
:data:`MAX_ENTRY_BYTES` long, from a directory that no other user can write.  A missing,
truncated, bit-flipped or foreign entry (other key, other version) is rebuilt and rewritten,
never loaded.  Compiled libraries are loaded only after their SHA-256 matches the one recorded in
such an entry (:func:`trusted_file`).  Writes are atomic (temporary file + rename), so a killed
process leaves no half entry.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import json
import os
import pickle
import stat
import tempfile
import warnings
from collections.abc import Callable, Iterator
from typing import Any

from idapbc.errors import UntrustedFile

_MAGIC = b"IDAPBC-CACHE-2\n"
_DISABLED = False

#: The largest entry (or compiled library) the cache reads; anything longer is ignored and rebuilt.
MAX_ENTRY_BYTES = 256 * 2 ** 20


def _euid() -> int | None:
    return os.geteuid() if hasattr(os, "geteuid") else None


def check_private_dir(directory: str) -> None:
    """Raise :class:`UntrustedFile` unless ``directory`` is a real directory owned by this user that
    neither its group nor others can write."""
    st = os.lstat(directory)
    if not stat.S_ISDIR(st.st_mode):
        raise UntrustedFile(f"{directory} is not a directory")
    if _euid() not in (None, st.st_uid):
        raise UntrustedFile(f"{directory} belongs to another user")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise UntrustedFile(f"{directory} is writable by other users")


def private_dir(directory: str) -> str:
    """``directory``, created with mode 0700 if missing, checked by :func:`check_private_dir`."""
    os.makedirs(directory, mode=0o700, exist_ok=True)
    check_private_dir(directory)
    return directory


_REFUSED = {"not_regular": "is not a regular file", "owner": "belongs to another user"}


def read_private(path: str, limit: int = MAX_ENTRY_BYTES) -> bytes:
    """The bytes of ``path`` if it is a regular file owned by this user, at most ``limit`` long, in
    a private directory (:func:`check_private_dir`); never follows a symlink, never blocks on a FIFO."""
    from idapbc.core.fileio import read_regular
    from idapbc.errors import FileRefused

    check_private_dir(os.path.dirname(os.path.abspath(path)))
    try:
        return read_regular(path, limit, follow_symlinks=False, owner=_euid())
    except FileRefused as exc:
        raise UntrustedFile(f"{path} {_REFUSED.get(exc.kind, f'is longer than {limit} bytes')}") from None


def file_sha256(path: str, limit: int = MAX_ENTRY_BYTES) -> str:
    """SHA-256 of a private regular file (:func:`read_private`)."""
    return hashlib.sha256(read_private(path, limit)).hexdigest()


def trusted_file(path: str, digest: str) -> bool:
    """Whether ``path`` is a private regular file whose SHA-256 is ``digest`` (a library is loaded
    only then)."""
    try:
        return hmac.compare_digest(file_sha256(path), digest)
    except OSError:
        return False


_SECRET: dict[str, bytes] = {}


def _secret() -> bytes:
    """The user's private HMAC key for cache entries (created once, mode 0600, in the cache root)."""
    root = cache_root()
    hit = _SECRET.get(root)
    if hit is not None:
        return hit
    private_dir(root)
    path = os.path.join(root, ".key")
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
    except FileExistsError:
        key = read_private(path, 4096)
        if os.stat(path).st_mode & 0o077:
            raise UntrustedFile(f"{path} is readable by other users") from None
    else:
        key = os.urandom(32)
        with os.fdopen(fd, "wb") as fh:
            fh.write(key)
    if len(key) != 32:
        raise UntrustedFile(f"{path} is not an idapbc cache key")
    _SECRET[root] = key
    return key


def _mac(payload: bytes) -> str:
    return hmac.new(_secret(), payload, hashlib.sha256).hexdigest()


_SOURCE_DIGEST: str | None = None


def source_digest() -> str:
    """SHA-256 (16 hex) of the package's own source files (``*.py``, the C engine's ``*.c``, model data).

    Part of every key, so an edited checkout (same version number, new code) never loads an
    artefact derived by the old code.  Computed once per process (a few milliseconds).
    """
    global _SOURCE_DIGEST
    if _SOURCE_DIGEST is None:
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the idapbc package, not core/
        h = hashlib.sha256()
        for base, dirs, files in os.walk(root):
            dirs[:] = sorted(d for d in dirs if d != "__pycache__")
            for name in sorted(files):
                if name.endswith((".py", ".toml", ".json", ".c")):
                    path = os.path.join(base, name)
                    h.update(os.path.relpath(path, root).encode() + b"\0")
                    with open(path, "rb") as fh:
                        h.update(hashlib.sha256(fh.read()).digest())
        _SOURCE_DIGEST = h.hexdigest()[:16]
    return _SOURCE_DIGEST


def version() -> str:
    """The library version and its source digest (see :func:`source_digest`)."""
    from idapbc.core._version import __version__

    return f"{__version__}+src.{source_digest()}"


def cache_root() -> str:
    """The cache's base directory (``$IDAPBC_CACHE_DIR`` or ``~/.cache/idapbc``)."""
    return os.environ.get("IDAPBC_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "idapbc")


def artefact_dir() -> str:
    return os.path.join(cache_root(), "artefacts")


def enabled() -> bool:
    return not _DISABLED and os.environ.get("IDAPBC_NO_CACHE", "") not in ("1", "true", "yes")


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Within this block the cache neither reads nor writes."""
    global _DISABLED
    old, _DISABLED = _DISABLED, True
    try:
        yield
    finally:
        _DISABLED = old


def key_of(kind: str, parts: Any) -> str:
    """The entry key: SHA-256 of the kind, the JSON of ``parts`` and the library version."""
    text = json.dumps({"kind": kind, "parts": parts, "version": version()}, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def _path(kind: str, key: str) -> str:
    return os.path.join(artefact_dir(), f"{kind}-{key[:32]}.pkl")


def _encode(key: str, obj: Any) -> bytes:
    payload = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    head = json.dumps({"key": key, "hmac": _mac(key.encode() + b"\0" + payload), "size": len(payload)})
    return _MAGIC + head.encode() + b"\n" + payload


def _decode(key: str, data: bytes) -> Any:
    """The stored object, or raise ``ValueError`` when the entry is not exactly ours and intact."""
    if not data.startswith(_MAGIC):
        raise ValueError("not an idapbc cache entry")
    head, sep, payload = data[len(_MAGIC):].partition(b"\n")
    if not sep:
        raise ValueError("truncated header")
    meta = json.loads(head)
    if meta.get("key") != key:
        raise ValueError("entry belongs to another key")
    mac = meta.get("hmac")
    if meta.get("size") != len(payload) or not isinstance(mac, str) \
            or not hmac.compare_digest(mac, _mac(key.encode() + b"\0" + payload)):
        raise ValueError("checksum mismatch (not written by this user's idapbc, or damaged)")
    return pickle.loads(payload)  # noqa: S301 - authenticated by the user's private key above


def load(kind: str, key: str) -> tuple[bool, Any]:
    """``(True, obj)`` for an intact entry, ``(False, None)`` otherwise (damage is warned about)."""
    if not enabled():
        return False, None
    path = _path(kind, key)
    try:
        data = read_private(path)
    except FileNotFoundError:
        return False, None
    except OSError as exc:
        if not isinstance(exc, UntrustedFile) and not os.path.lexists(path):
            return False, None
        warnings.warn(f"idapbc cache: ignoring {path} ({exc}); rebuilding it", RuntimeWarning, stacklevel=3)
        return False, None
    try:
        return True, _decode(key, data)
    except Exception as exc:  # damaged entries of any kind are rebuilt, never trusted
        warnings.warn(f"idapbc cache: ignoring damaged entry {path} ({exc}); rebuilding it", RuntimeWarning,
                      stacklevel=3)
        return False, None


def store(kind: str, key: str, obj: Any) -> bool:
    """Write an entry atomically; returns False (silently) when the cache is off or unwritable."""
    if not enabled():
        return False
    directory = artefact_dir()
    try:
        private_dir(directory)
        data = _encode(key, obj)
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-")
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
            os.replace(tmp, _path(kind, key))
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
    except (OSError, pickle.PicklingError, TypeError, AttributeError):
        return False
    return True


def cached(kind: str, parts: Any, build: Callable[[], Any]) -> Any:
    """``build()``'s result, from the cache when an intact entry for ``(kind, parts)`` exists."""
    key = key_of(kind, parts)
    hit, obj = load(kind, key)
    if hit:
        return obj
    obj = build()
    store(kind, key, obj)
    return obj


def with_numeric_report(design: Any) -> Any:
    """``design`` with its cached numerical report computed, so that the stored entry carries it
    (every controller checks it on construction: ~0.5-1 s of lambdified residuals)."""
    if design is not None and "numeric_report" in dir(type(design)):
        try:
            _ = design.numeric_report
        except Exception:  # noqa: BLE001 - a failing design still caches; its controller reports the failure
            pass
    return design


def clear() -> int:
    """Remove every entry; returns how many were removed."""
    directory = artefact_dir()
    count = 0
    if os.path.isdir(directory):
        for name in os.listdir(directory):
            if name.endswith(".pkl"):
                with contextlib.suppress(OSError):
                    os.unlink(os.path.join(directory, name))
                    count += 1
    return count
