"""Atomic file output and JSON encoding shared by the CLI, experiments and sweeps.

Results are never left half-written: everything goes to a temporary file in the target
directory, is flushed to disk, then renamed over the destination.
"""

from __future__ import annotations

import enum
import math
import os
import tempfile

from idapbc.errors import FileRefused, OptionError, OutputError

#: Share of the physical memory that one size option (a chunk, a sample count) may claim.
MEMORY_SHARE = 0.25
_CONTROL = {c: f"\\x{c:02x}" for c in [*range(0x00, 0x20), *range(0x7F, 0xA0)] if c not in (0x09, 0x0A)}


def read_regular(path: str, limit: int, *, follow_symlinks: bool = True, owner: int | None = None) -> bytes:
    """The bytes of ``path`` if it is a regular file (owned by ``owner`` when given) of at most
    ``limit`` bytes; :class:`FileRefused` otherwise.  A FIFO, device or directory is refused before
    any read (opened non-blocking), and a file that grows past its stated size is cut at
    ``limit + 1`` bytes and refused."""
    import stat

    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | (0 if follow_symlinks else getattr(os, "O_NOFOLLOW", 0))
    fd = os.open(path, flags)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FileRefused("not_regular")
        if owner is not None and st.st_uid != owner:
            raise FileRefused("owner")
        if st.st_size > limit:
            raise FileRefused("too_long", st.st_size)
        chunks, left = [], limit + 1
        while left > 0:
            b = os.read(fd, min(left, 1 << 20))
            if not b:
                break
            chunks.append(b)
            left -= len(b)
        data = b"".join(chunks)
        if len(data) > limit:
            raise FileRefused("too_long")
        return data
    finally:
        os.close(fd)


def read_input_file(path: str, *, limit: int, what: str, error=ValueError, noun: str = "file") -> bytes:
    """:func:`read_regular` for a user's input file, with its refusals as one-line ``error``s
    naming ``what`` (the option or field) and ``noun`` (what to give instead)."""
    try:
        return read_regular(path, limit)
    except FileRefused as exc:
        if exc.kind == "not_regular":
            raise error(f"{what}: {path} is not a regular file (a FIFO, device or directory); give a {noun}") from None
        size = f"{exc.size} bytes" if exc.size is not None else f"longer than {limit} bytes"
        raise error(f"{what}: {path} is {size}; a {noun} is at most {limit} bytes") from None
    except OSError as exc:
        raise error(f"{what}: cannot read {path} ({exc.strerror or exc})") from None


def safe_text(text) -> str:
    """``text`` with every C0/C1 control character (ESC, BEL, CR, DEL...) but newline and tab
    written as a ``\\x..`` escape, so that names from a model file cannot drive the terminal."""
    return str(text).translate(_CONTROL)


def physical_memory() -> int:
    """Bytes of physical memory (``os.sysconf``), or 4 GiB where the platform does not say."""
    try:
        pages, size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
        if pages > 0 and size > 0:
            return int(pages) * int(size)
    except (ValueError, OSError, AttributeError):
        pass
    return 4 << 30


def check_memory(what: str, count: int, bytes_each: float, unit: str) -> None:
    """Refuse ``count`` items of ``bytes_each`` bytes when they exceed :data:`MEMORY_SHARE` of
    the physical memory (one-line :class:`OptionError` naming the field and the largest count)."""
    budget = MEMORY_SHARE * physical_memory()
    try:
        need = float(count) * float(bytes_each)
    except OverflowError:  # an integer beyond any float
        need = math.inf
    if need > budget:
        most = max(1, int(budget // max(bytes_each, 1)))
        shown = str(count) if len(str(count)) <= 20 else f"{str(count)[:4]}... ({len(str(count))} digits)"
        raise OptionError(f"{what}: {shown} {unit} would need about {need / 2**30:.3g} GiB, more than "
                          f"{MEMORY_SHARE:.0%} of this machine's {physical_memory() / 2**30:.3g} GiB of memory; "
                          f"use at most {most}")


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


def jsonable(obj):
    """``obj`` with NumPy arrays and scalars as lists and numbers, tuples as lists, enums as their
    ``label`` (or value), and every non-finite float (NaN, inf) as ``None``: valid strict JSON.

    The one NaN-to-JSON route of the library; :func:`json_default` uses it.
    """
    import numpy as np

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
