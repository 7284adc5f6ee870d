"""User model files: a mechanical system (and its IDA-PBC design, :mod:`idapbc.design.modelfile`) in TOML.

``idapbc verify FILE.toml`` and ``idapbc simulate FILE.toml`` read such a file through
:func:`idapbc.design.modelfile.load_model`.  The schema and a worked example are in ``docs/model-files.md``; the
Acrobot of the zoo is shipped as ``idapbc/data/acrobot.toml``.

Expressions in a file are *data, not code*.  ``ast.parse(text, mode="eval")`` builds their
syntax tree (it runs nothing), and a whitelist walk over that tree accepts only numbers,
declared names, the operators ``+ - * / ** ^``, signs and calls of a fixed list of
functions, building SymPy objects directly.  Nothing is ever passed to ``eval``, ``exec``,
``compile``, ``sympify`` or any other code path that interprets text.  Every error is a
:class:`~idapbc.errors.ModelFileError` whose one-line message names the file and the key.
"""

from __future__ import annotations

import keyword
import math
import os
import re
import stat
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import sympy as sp

from idapbc.errors import IDAPBCError, ModelFileError
from idapbc.model.expressions import (
    _NAME_RE,
    CONSTANTS,
    FUNCTIONS,
    MAX_COORDINATES,
    MAX_DIGITS,
    MAX_FILE_BYTES,
)
from idapbc.model.systems.mechanical import MechanicalSystem, _momentum_names
from idapbc.model.systems.parameters import KINDS, Parameter
from idapbc.model.tomlfields import _example, _FieldReader, _toml_type

__all__ = ["ModelBundle", "read_model_text", "RESERVED_NAMES"]

# --------------------------------------------------------------------------- schema

_TOP_KEYS = ("version", "system", "parameters", "design", "simulation", "uncertain")
_SYSTEM_KEYS = ("name", "coordinates", "angles", "coordinate_units", "inertia", "potential", "input",
                "description", "source", "potential_parameters")
_PARAMETER_KEYS = ("value", "unit", "kind", "description", "source")
_POTENTIAL_PARAMETER_KEYS = ("term", "unit", "description")
_DESIGN_KEYS = ("name", "Md", "Vd", "Kv", "J2", "q_e", "box", "parameters", "derived", "potential", "printed",
                "numeric")
_SOLVE_KEYS = ("solve", "homogeneous", "variable")
_SIMULATION_KEYS = ("x0", "t1")
_UNCERTAIN_KEYS = ("potential",)
_RESERVED = set(FUNCTIONS) | set(CONSTANTS)
#: Names the library gives its own symbols (inputs u1.., closed-loop states z1..,
#: friction parameters, estimates *_hat, matching multipliers lambda_1.., time t); a
#: declared name equal to one would silently change the closed loop.
RESERVED_NAMES = ("t", "u1, u2, ...", "z1, z2, ...", "lambda_1, lambda_2, ...", "friction", "friction_*", "*_hat")
_RESERVED_RE = re.compile(r"t|u[0-9]+|z[0-9]+|lambda_[0-9]+|friction(_.*)?|.*_hat", re.ASCII)


@dataclass(frozen=True)
class ModelBundle:
    """What a model file describes.

    Attributes
    ----------
    name: the system's name (``[system] name``).
    system: the :class:`MechanicalSystem`.
    design: the :class:`IDAPBCDesign`, or None when the file has no ``[design]``.
    x0: initial state (q then p, 2n floats) from ``[simulation]``, or None.
    t1: final time from ``[simulation]``, or None.
    uncertain: names of the potential parameters the adaptive-potential controllers estimate.
    path: the file it was read from (``source`` for :func:`loads_model`).
    """

    name: str
    system: MechanicalSystem
    design: Any
    x0: tuple | None
    t1: float | None
    uncertain: tuple
    path: str


def read_model_text(path, *, source: str = "<string>", text: bool = False) -> tuple[str, dict]:
    """``(source, parsed TOML)`` of the model file at ``path`` (or of the TOML text ``path`` when
    ``text``), bounded in size and checked for UTF-8 and TOML; raise :class:`ModelFileError` if malformed.
    :func:`idapbc.design.modelfile.load_model` builds the system and design from it."""
    if text:
        return _loads_text(path, source)
    if not isinstance(path, (str, os.PathLike)):
        raise ModelFileError(f"load_model: expected the path of a model file (str or os.PathLike), got "
                             f"{type(path).__name__}; for TOML text use loads_model")
    src = os.fspath(path)
    if isinstance(src, bytes):
        src = os.fsdecode(src)
    try:
        # O_NONBLOCK: opening a FIFO must not wait for a writer; fstat then refuses it.
        fd = os.open(src, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            os.close(fd)
            kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file"
            raise ModelFileError(f"{src}: is {kind}; give the path of a .toml model file")
        with os.fdopen(fd, "rb") as fh:
            if info.st_size > MAX_FILE_BYTES:
                raise ModelFileError(f"{src}: the file is {info.st_size} bytes; model files may be at most "
                                     f"{MAX_FILE_BYTES} bytes ({MAX_FILE_BYTES // 1024} KiB)")
            raw = fh.read(MAX_FILE_BYTES + 1)  # never read more than the limit, even if it grew
    except OSError as exc:
        raise ModelFileError(f"{src}: cannot read the model file ({exc.strerror or exc})") from None
    except ModelFileError:
        raise
    except ValueError as exc:  # a path with a NUL byte
        raise ModelFileError(f"{src!r}: not a valid path ({exc})") from None
    return _loads_bytes(raw, src)


def _loads_text(text: str, source: str) -> tuple[str, dict]:
    if not isinstance(text, str):
        raise ModelFileError(f"{source}: expected the TOML text as a str, got {type(text).__name__}")
    return _loads_bytes(text.encode("utf-8", "surrogatepass"), source)


def _loads_bytes(raw: bytes, source: str) -> tuple[str, dict]:
    if len(raw) > MAX_FILE_BYTES:
        raise ModelFileError(f"{source}: the file is larger than {MAX_FILE_BYTES} bytes "
                             f"({MAX_FILE_BYTES // 1024} KiB), the limit for model files")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelFileError(f"{source}: the file is not valid UTF-8 (byte {exc.start}); save it as UTF-8") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:
        raise ModelFileError(f"{source}: cannot read the TOML: arrays or inline tables are nested "
                             "too deeply for the reader; flatten them") from None
    except Exception as exc:  # noqa: BLE001 - tomllib lets int()'s digit limit through as ValueError
        where = _long_integer_key(text)
        if where is not None:
            raise _Loader(source, where[0]).error(where[1], f"the integer has more than 4300 digits; at most "
                                                  f"{MAX_DIGITS} are allowed", detail=where[2]) from None
        raise ModelFileError(f"{source}: cannot read the TOML ({type(exc).__name__}: {str(exc)[:120]})") from None
    return source, data


def _long_integer_key(text: str):
    """``(data, key path, detail)`` of an integer too long for ``int()``, which stops tomllib.

    Long digit runs are replaced by a marker integer and the text is parsed again; the key
    holding the marker is the one to name.  None if that does not find it.
    """
    marker = 10 ** 30 + 7
    try:
        data = tomllib.loads(re.sub(r"[0-9_]{4000,}", str(marker), text))
    except Exception:  # noqa: BLE001 - fall back to the plain message
        return None
    stack: list = [((), "", data)]
    while stack:
        path, detail, value = stack.pop()
        if type(value) is int and value == marker:
            return data, path, detail
        if isinstance(value, dict):
            stack.extend((path + (k,), "", v) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((path, f"{detail}, entry {i + 1}", v) for i, v in enumerate(value))
    return None


class _Loader(_FieldReader):
    """Builds a :class:`ModelBundle` from parsed TOML, attributing every error to its key."""

    def declared_name(self, name: str, path: tuple, taken: Mapping[str, str], what: str) -> str:
        if not isinstance(name, str) or not _NAME_RE.match(name):
            raise self.error(path, f"{what} name {name!r} is not valid: use a letter followed by letters, "
                             "digits or '_'")
        if keyword.iskeyword(name):
            raise self.error(path, f"{what} name {name!r} is a Python keyword; choose another name")
        if name in _RESERVED:
            raise self.error(path, f"{what} name {name!r} is reserved (a function or constant of the "
                             "expression language); choose another name")
        if _RESERVED_RE.fullmatch(name):
            raise self.error(path, f"{what} name {name!r} is reserved for the library's own symbols; choose "
                             f"another name (reserved: {', '.join(RESERVED_NAMES)})")
        if name in taken:
            raise self.error(path, f"{what} name {name!r} is already used by {taken[name]}")
        return name

    # -- parameters
    def parameters(self, table: dict | None, path: tuple, taken: dict[str, str]) -> list[Parameter]:
        out = []
        for name, spec in (table or {}).items():
            ppath = path + (name,)
            self.declared_name(name, ppath, taken, "parameter")
            if not isinstance(spec, dict):
                raise self.error(ppath, f"must be a table with at least 'value', e.g. "
                                 f"[{'.'.join(ppath)}] value = 1.0; got {_toml_type(spec)}")
            self.check_keys(spec, ppath, _PARAMETER_KEYS, required=("value",))
            value = spec["value"]
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise self.error(ppath + ("value",), f"must be a number, got {_toml_type(value)}")
            if isinstance(value, int):
                value = self.number(value, ppath + ("value",))
            kind = self.string(spec, ppath, "kind", "real")
            if kind not in KINDS:
                raise self.error(ppath + ("kind",), f"must be one of {', '.join(KINDS)}, got {kind!r}")
            try:
                prm = Parameter(name, value, self.string(spec, ppath, "unit", "1"),
                                self.string(spec, ppath, "description", ""),
                                self.string(spec, ppath, "source", ""), kind)
            except IDAPBCError as exc:
                raise self.error(ppath + ("value",), str(exc)) from None
            taken[name] = f"the parameter [{'.'.join(ppath)}]"
            out.append(prm)
        return out

    # -- sections
    def load(self) -> ModelBundle:
        data = self.data
        self.check_keys(data, (), _TOP_KEYS, required=("system",))
        if "version" in data and (isinstance(data["version"], bool) or data["version"] != 1):
            raise self.error(("version",), f"unsupported version {data['version']!r}; this idapbc reads version 1")
        system, taken = self.system()
        design = self.design(system, taken) if "design" in data else None
        x0, t1 = self.simulation(system)
        uncertain = self.uncertain(system)
        return ModelBundle(system.name, system, design, x0, t1, uncertain, self.source)

    def system(self) -> tuple[MechanicalSystem, dict[str, str]]:
        path = ("system",)
        sysd = self.table(self.data, (), "system", required=True)
        self.check_keys(sysd, path, _SYSTEM_KEYS, required=("name", "coordinates", "inertia", "potential",
                                                            "input"))
        name = self.string(sysd, path, "name")
        assert name is not None  # a required key (check_keys above)
        if not name.strip():
            raise self.error(path + ("name",), "must not be empty")
        coords = sysd["coordinates"]
        if not isinstance(coords, list) or not coords:
            raise self.error(path + ("coordinates",), 'must be a non-empty array of names, e.g. ["q1", "q2"]')
        if len(coords) > MAX_COORDINATES:
            raise self.error(path + ("coordinates",), f"{len(coords)} coordinates; at most {MAX_COORDINATES} "
                             "are supported")
        taken: dict[str, str] = {}
        for c in coords:
            self.declared_name(c, path + ("coordinates",), taken, "coordinate")
            taken[c] = "a coordinate"
        n = len(coords)
        momenta = _momentum_names([sp.Symbol(c) for c in coords])
        for pname in momenta:
            if pname in taken:
                raise self.error(path + ("coordinates",), f"the momentum of a coordinate is named {pname!r}, "
                                 "which is also a coordinate; rename the coordinates")
            taken[pname] = "a momentum (momenta are named after the coordinates)"
        angles = sysd.get("angles", [False] * n)
        if not isinstance(angles, list) or len(angles) != n or not all(isinstance(a, bool) for a in angles):
            raise self.error(path + ("angles",), f"must be an array of {n} booleans (true for an angle), "
                             f"one per coordinate")
        units = sysd.get("coordinate_units", [])
        if not isinstance(units, list) or (units and len(units) != n) or not all(isinstance(u, str) for u in units):
            raise self.error(path + ("coordinate_units",), f"must be an array of {n} unit strings")

        params = self.parameters(self.table(self.data, (), "parameters"), ("parameters",), taken)
        self.base_parameter_names = tuple(p.name for p in params)
        q = tuple(sp.Symbol(c, real=True) for c in coords)
        names = {c: s for c, s in zip(coords, q)}
        names.update({p.name: p.symbol for p in params})
        no_momenta = {m: "momenta may appear only in design.J2" for m in momenta}
        M = self.matrix(sysd["inertia"], path + ("inertia",), (n, n), names, unavailable=no_momenta)
        V = self.expr(sysd["potential"], path + ("potential",), names, unavailable=no_momenta)
        G_raw = sysd["input"]
        m = _columns(G_raw)
        if m is None or not 1 <= m <= n:
            raise self.error(path + ("input",), f"must be an {n}xm matrix with 1 <= m <= {n}, written as "
                             f"{n} rows, e.g. {_example(n, 1)}")
        # G may depend on q (the VTOL): MechanicalSystem checks its rank at sampled q; the paper's
        # adaptive controllers, which need a constant G (Assumption 1), refuse such a system.
        G = self.matrix(G_raw, path + ("input",), (n, m), names, unavailable=no_momenta, column_ok=True)
        try:
            system = MechanicalSystem(name, q, M, V, G, tuple(params), tuple(angles),
                                      self.string(sysd, path, "description", ""),
                                      self.string(sysd, path, "source", ""), (), tuple(units))
        except IDAPBCError as exc:
            msg = str(exc)
            key = {"M": "inertia", "G": "input", "V": "potential"}.get(msg[:1], None)
            raise self.error(path + ((key,) if key else ()), msg) from None
        try:
            system.check_inertia()
        except IDAPBCError as exc:
            raise self.error(path + ("inertia",), str(exc)) from None
        terms = self.table(sysd, path, "potential_parameters")
        if terms:
            system = self.potential_parameters(system, terms, path + ("potential_parameters",), taken)
        return system, taken

    def potential_parameters(self, system: MechanicalSystem, terms: dict, path: tuple,
                             taken: dict[str, str]) -> MechanicalSystem:
        names = {p.name: p.symbol for p in system.parameters}
        unavailable = {s.name: "a potential parameter stands for a constant term" for s in system.q}
        exprs, units, descriptions = {}, {}, {}
        for name, spec in terms.items():
            tpath = path + (name,)
            self.declared_name(name, tpath, taken, "potential parameter")
            if isinstance(spec, dict):
                self.check_keys(spec, tpath, _POTENTIAL_PARAMETER_KEYS, required=("term",))
                units[name] = self.string(spec, tpath, "unit", "1")
                descriptions[name] = self.string(spec, tpath, "description", f"potential term {spec['term']}")
                exprs[name] = self.expr(spec["term"], tpath + ("term",), names, unavailable=unavailable)
            else:
                exprs[name] = self.expr(spec, tpath, names, unavailable=unavailable)
            taken[name] = f"the potential parameter {'.'.join(tpath)}"
        try:
            return system.with_potential_parameters(exprs, units=units, descriptions=descriptions)
        except IDAPBCError as exc:
            raise self.error(path, str(exc)) from None

    def design(self, system: MechanicalSystem, taken: dict[str, str]):
        """``[design]``: read by :class:`idapbc.design.modelfile.DesignLoader`; this loader reads systems only."""
        raise self.error(("design",), "this reader takes the system only; read the file with "
                         "idapbc.design.modelfile.load_model to build its design")

    def simulation(self, system: MechanicalSystem):
        path = ("simulation",)
        sim = self.table(self.data, (), "simulation")
        if sim is None:
            return None, None
        self.check_keys(sim, path, _SIMULATION_KEYS)
        names = {p.name: p.symbol for p in system.parameters}
        subs = system.nominal_subs()
        unavailable = {s.name: "x0 must be numbers" for s in system.x}
        x0 = None
        if "x0" in sim:
            raw = sim["x0"]
            if not isinstance(raw, list) or len(raw) != 2 * system.n:
                raise self.error(path + ("x0",), f"must be an array of {2 * system.n} numbers: "
                                 f"{', '.join(s.name for s in system.x)}")
            x0 = tuple(self.constant(v, path + ("x0",), names, subs, unavailable=unavailable,
                                     detail=f", entry {i + 1}") for i, v in enumerate(raw))
        t1 = None
        if "t1" in sim:
            t1 = self.number(sim["t1"], path + ("t1",), "a finite number > 0 (the final time)")
            if t1 <= 0 or not math.isfinite(float(t1)):
                raise self.error(path + ("t1",), f"must be a finite number > 0 (the final time), got {t1!r}")
            t1 = float(t1)
        return x0, t1

    def uncertain(self, system: MechanicalSystem) -> tuple:
        path = ("uncertain",)
        unc = self.table(self.data, (), "uncertain")
        if unc is None:
            return ()
        self.check_keys(unc, path, _UNCERTAIN_KEYS)
        names = unc.get("potential", [])
        if not isinstance(names, list) or not all(isinstance(v, str) for v in names):
            raise self.error(path + ("potential",), 'must be an array of parameter names, e.g. ["theta"]')
        in_V = {s.name for s in system.V.free_symbols}
        for name in names:
            if name not in system.parameter_names:
                raise self.error(path + ("potential",), f"{name!r} is not a parameter of the system; known: "
                                 f"{', '.join(system.parameter_names)}")
            if name not in in_V:
                raise self.error(path + ("potential",), f"{name!r} does not appear in the potential V = "
                                 f"{system.V}")
        if len(set(names)) != len(names):
            raise self.error(path + ("potential",), "lists a parameter twice")
        return tuple(names)


def _columns(value) -> int | None:
    """Number of columns of a matrix written as rows (a flat list is one column)."""
    if not isinstance(value, list) or not value:
        return None
    if all(not isinstance(v, list) for v in value):
        return 1
    if all(isinstance(v, list) for v in value):
        return len(value[0])
    return None
