"""Atomic file output and JSON encoding shared by the CLI, experiments and sweeps.

Results are never left half-written: everything goes to a temporary file in the target
directory, is flushed to disk, then renamed over the destination.
"""

from __future__ import annotations

import enum
import math
import os
import tempfile

import numpy as np


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same directory and ``os.replace``."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=os.path.basename(path))
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """UTF-8 text version of :func:`atomic_write_bytes`."""
    atomic_write_bytes(path, text.encode("utf-8"))


def jsonable(obj):
    """``obj`` with NumPy arrays and scalars as lists and numbers, tuples as lists, enums as their
    ``label`` (or value), and every non-finite float (NaN, inf) as ``None``: valid strict JSON.

    The one NaN-to-JSON route of the library; :func:`json_default` uses it.
    """
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, enum.Enum):
        return getattr(obj, "label", None) or jsonable(obj.value)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind == "f":
            finite = np.isfinite(obj)
            return obj.tolist() if finite.all() else np.where(finite, obj, None).tolist()
        if obj.dtype.kind in "biu":
            return obj.tolist()
        return [jsonable(v) for v in obj.tolist()]
    return obj


def json_default(obj):
    """``json.dumps(default=...)`` for what JSON cannot encode itself (NumPy, enums); non-finite
    floats become null.  Python floats that are NaN never reach a ``default``: pass the object
    through :func:`jsonable` first when it may hold them."""
    out = jsonable(obj)
    return str(obj) if out is obj else out
