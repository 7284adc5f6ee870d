"""Atomic file output and JSON encoding shared by the CLI, experiments and sweeps.

Results are never left half-written: everything goes to a temporary file in the target
directory, is flushed to disk, then renamed over the destination.
"""

from __future__ import annotations

import os
import tempfile

import numpy as np

from .errors import OutputError


def _umask() -> int:
    """The process umask, read without changing it where Linux exposes it (``os.umask`` sets it)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # pragma: no cover - non-Linux fallback (briefly sets the umask)
    os.umask(mask)  # pragma: no cover
    return mask  # pragma: no cover


def _fail(path: str, what: str, exc: OSError) -> OutputError:
    reason = exc.strerror or str(exc)
    return OutputError(f"cannot write {path}: {what}: {reason}; nothing was changed (choose another --out "
                       "or free space)")


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same directory and ``os.replace``.

    The file gets the mode a plain ``open`` would give (``0o666 & ~umask``; an existing file
    keeps its mode), not mkstemp's 0600.  On any failure (read-only directory, full disk,
    a dangling symlink or a device in the way) an :class:`OutputError` is raised, the
    temporary file is removed and the target is left untouched.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    if os.path.lexists(path) and not os.path.islink(path) and not os.path.isfile(path):
        raise OutputError(f"cannot write {path}: it exists and is not a regular file (a directory or a "
                          "device); choose another path")
    if os.path.islink(directory) and not os.path.exists(directory):
        raise OutputError(f"cannot write {path}: the directory {directory} is a dangling symbolic link")
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as exc:
        raise _fail(path, f"cannot create the directory {directory}", exc) from None
    if not os.path.isdir(directory):
        raise OutputError(f"cannot write {path}: {directory} is not a directory")
    try:
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=os.path.basename(path))
    except OSError as exc:
        raise _fail(path, "cannot create a file in its directory", exc) from None
    try:
        try:
            mode = os.stat(path).st_mode & 0o7777 if os.path.isfile(path) else 0o666 & ~_umask()
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
                os.fchmod(fh.fileno(), mode)
            os.replace(tmp, path)
        except OSError as exc:
            raise _fail(path, "write failed", exc) from None
    except BaseException:
        if os.path.lexists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """UTF-8 text version of :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode("utf-8"))


def json_default(obj):
    """``json.dumps(default=...)`` for NumPy scalars and arrays (non-finite floats become null)."""
    if isinstance(obj, (np.floating, np.integer)):
        value = obj.item()
        return value if not isinstance(value, float) or np.isfinite(value) else None
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return str(obj)
