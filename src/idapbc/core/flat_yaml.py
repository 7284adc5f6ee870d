"""A strict reader for flat ``key: value`` YAML files of numbers (parameter files to import).

PyYAML is not a dependency of idapbc, and a parameter file needs very little of YAML: one
``key: value`` pair per line, where the value is a number or a list of numbers.  This reader
accepts exactly that and refuses everything else with a one-line
:class:`~idapbc.errors.ParameterFileError` naming the file and the line:

* ``key: 0.5`` -- a key (a letter or ``_``, then letters, digits or ``_``) at the start of the
  line, a colon, a space and a number: decimal or scientific (``6.28e-05``), optionally signed;
  ``.inf`` and ``-.inf`` (YAML's infinities) are read as ``inf``; ``.nan`` is refused;
* ``key: [0.5, 0.6]`` -- a flow list of numbers on one line;
* ``key:`` followed by indented ``- 0.5`` lines -- a block list of numbers (what ``yaml.dump``
  writes for a list);
* blank lines and comments (``#`` at the start of a line, or after a space).

Refused: nested mappings, strings (quoted or bare), tags (``!!python/...``), anchors and aliases,
multi-line scalars, document markers, tabs, duplicate keys, non-finite or out-of-range numbers,
and files that are not regular files of at most :data:`MAX_BYTES` bytes (read with
:func:`idapbc.core.fileio.read_input_file`, so a FIFO or a device is refused before any read).
"""

from __future__ import annotations

import math
import os
import re

from idapbc.core.fileio import read_input_file, safe_text
from idapbc.errors import ParameterFileError

__all__ = ["read_flat_yaml", "loads_flat_yaml", "read_text", "MAX_BYTES", "MAX_LINE"]

#: Largest parameter file read (bytes); DFKI's files are under 400 bytes.
MAX_BYTES = 64 * 1024
#: Longest line accepted (characters).
MAX_LINE = 1000

_KEY = r"[A-Za-z_][A-Za-z0-9_]*"
_NUM = r"[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
_INF = r"[-+]?\.(?:inf|Inf|INF)"
_NAN = r"\.(?:nan|NaN|NAN)"
_PAIR = re.compile(rf"({_KEY}):(?:[ ]+(.*))?\Z", re.ASCII)
_NUMBER = re.compile(rf"(?:{_NUM}|{_INF})\Z", re.ASCII)
_ITEM = re.compile(r"([ ]*)-(?:[ ]+(.*))?\Z", re.ASCII)


def _strip_comment(line: str) -> str:
    """``line`` without a trailing comment (``#`` at the start or after a space, as in YAML)."""
    for i, ch in enumerate(line):
        if ch == "#" and (i == 0 or line[i - 1] == " "):
            return line[:i]
    return line


def _number(token: str, where: str) -> float:
    token = token.strip()
    if _NUMBER.match(token):
        value = float(token.replace(".inf", "inf").replace(".Inf", "inf").replace(".INF", "inf"))
        if math.isinf(value) and "inf" not in token.lower():
            raise ParameterFileError(f"{where}: the number {token} is out of range for a float (at most about 1.8e308)")
        return value
    if re.fullmatch(rf"[-+]?{_NAN}", token):
        raise ParameterFileError(f"{where}: .nan is not a parameter value; give a finite number")
    if not token:
        raise ParameterFileError(f"{where}: a value is missing; give a number")
    if token[0] in "'\"" or re.match(r"[A-Za-z_]", token):
        shown = token if len(token) <= 40 else token[:37] + "..."
        raise ParameterFileError(f"{where}: {shown!r} is not a number; only numbers and lists of numbers "
                                 "are read (no strings)")
    if token[0] in "!&*":
        raise ParameterFileError(f"{where}: YAML tags, anchors and aliases ({token[0]!r}) are not read; give "
                                 "a plain number")
    if token[0] in "{|>":
        raise ParameterFileError(f"{where}: mappings and multi-line scalars are not read; give a number or a "
                                 "list of numbers")
    shown = token if len(token) <= 40 else token[:37] + "..."
    raise ParameterFileError(f"{where}: {shown!r} is not a number (write decimal numbers such as 0.5 or 6.3e-05)")


def _flow_list(text: str, where: str) -> tuple[float, ...]:
    if not text.endswith("]"):
        raise ParameterFileError(f"{where}: a list must close with ']' on the same line")
    inner = text[1:-1].strip()
    if not inner:
        raise ParameterFileError(f"{where}: the list is empty; give at least one number")
    if "[" in inner or "]" in inner:
        raise ParameterFileError(f"{where}: nested lists are not read; give a flat list of numbers")
    fields = inner.split(",")
    if fields[-1].strip() == "":
        fields = fields[:-1]  # YAML allows a trailing comma
    out = []
    for k, field in enumerate(fields):
        if field.strip() == "":
            raise ParameterFileError(f"{where}: entry {k + 1} of the list is empty")
        out.append(_number(field, f"{where}, entry {k + 1}"))
    return tuple(out)


def loads_flat_yaml(text: str, *, source: str = "<string>") -> dict[str, float | tuple[float, ...]]:
    """The ``key -> number or tuple of numbers`` mapping of a flat YAML ``text`` (file order kept).

    ``source`` names the text in error messages.  See the module docstring for what is read.
    """
    if not isinstance(text, str):
        raise ParameterFileError(f"{source}: expected the text of a parameter file, got {type(text).__name__}")
    source = safe_text(source)
    out: dict[str, float | tuple[float, ...]] = {}
    lines = text.split("\n")
    pending: tuple[str, int, list[float], int | None] | None = None  # key, line, items, indent of its items

    def close(pending):
        key, lineno, items, _ = pending
        if not items:
            raise ParameterFileError(f"{source}, line {lineno}: {key!r} has no value; give a number, a list "
                                     "[a, b] or indented '- number' lines")
        out[key] = tuple(items)

    for lineno, raw in enumerate(lines, start=1):
        where = f"{source}, line {lineno}"
        line = raw[:-1] if raw.endswith("\r") else raw
        if len(line) > MAX_LINE:
            raise ParameterFileError(f"{where}: the line has {len(line)} characters; at most {MAX_LINE} are read")
        if lineno == 1 and line.startswith("\ufeff"):
            line = line[1:]  # a UTF-8 byte-order mark
        body = _strip_comment(line).rstrip(" ")
        if "\t" in body:
            raise ParameterFileError(f"{where}: tabs are not allowed (YAML indents with spaces)")
        if not body.strip():
            continue
        if not body.isascii():
            raise ParameterFileError(f"{where}: keys and values must be ASCII (non-ASCII text is allowed in "
                                     "comments only)")
        item = _ITEM.match(body)
        if item and (pending is not None):
            indent = len(item.group(1))
            if pending[3] is not None and indent != pending[3]:
                raise ParameterFileError(f"{where}: the list items of {pending[0]!r} must all be indented alike")
            value = item.group(2) or ""
            if value.startswith("["):
                raise ParameterFileError(f"{where}: nested lists are not read; give a flat list of numbers")
            pending[2].append(_number(value, where))
            pending = (pending[0], pending[1], pending[2], indent)
            continue
        if item:
            raise ParameterFileError(f"{where}: a list item with no key above it; write 'key:' on the line before")
        if body.startswith(" "):
            raise ParameterFileError(f"{where}: indented keys (nested mappings) are not read; every key starts "
                                     "its line")
        if body in ("---", "...") or body.startswith(("--- ", "%")):
            raise ParameterFileError(f"{where}: YAML documents and directives are not read; give 'key: value' "
                                     "lines only")
        if pending is not None:
            close(pending)
            pending = None
        m = _PAIR.match(body)
        if not m:
            if ":" in body and re.match(rf"{_KEY}:\S", body, re.ASCII):
                raise ParameterFileError(f"{where}: a space must follow the colon ('key: value')")
            shown = body if len(body) <= 40 else body[:37] + "..."
            raise ParameterFileError(f"{where}: expected 'key: number' (a key is a letter or '_' followed by "
                                     f"letters, digits or '_'), got {shown!r}")
        key, value = m.group(1), (m.group(2) or "").strip()
        if key in out or (pending is not None and pending[0] == key):
            raise ParameterFileError(f"{where}: the key {key!r} is given twice")
        if not value:
            pending = (key, lineno, [], None)
            continue
        out[key] = _flow_list(value, where) if value.startswith("[") else _number(value, where)
    if pending is not None:
        close(pending)
    if not out:
        raise ParameterFileError(f"{source}: the file has no 'key: value' lines")
    return out


def read_flat_yaml(path: str | os.PathLike, *, limit: int = MAX_BYTES) -> dict[str, float | tuple[float, ...]]:
    """:func:`loads_flat_yaml` of the file at ``path`` (a regular file of at most ``limit`` bytes, UTF-8)."""
    return loads_flat_yaml(read_text(path, limit=limit), source=os.fsdecode(os.fspath(path)))


def read_text(path: str | os.PathLike, *, limit: int = MAX_BYTES) -> str:
    """The text of the parameter file at ``path``: a regular file of at most ``limit`` bytes, UTF-8."""
    if not isinstance(path, (str, os.PathLike)):
        raise ParameterFileError(f"expected the path of a parameter file, got {type(path).__name__}")
    src = os.fsdecode(os.fspath(path))
    try:
        data = read_input_file(src, limit=limit, what="parameter file", error=ParameterFileError,
                               noun="parameter file")
    except ValueError as exc:  # a path with a NUL byte
        if isinstance(exc, ParameterFileError):
            raise
        raise ParameterFileError(f"parameter file: {src!r} is not a valid path ({exc})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParameterFileError(f"{safe_text(src)}: not UTF-8 text (byte {exc.start + 1})") from None
    return text
