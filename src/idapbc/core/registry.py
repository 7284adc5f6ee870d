"""Registries of controllers, estimators, systems and engines, each with a schema of its gains or parameters.

A controller registers its key, its class (or ``"module:Class"``, imported only when built)
and one :class:`Gain` per option: name, type, default, constraint and one line of
documentation.  A system registers its model and design factories, its run defaults (x0, t1),
the controllers that apply to it and per-controller gain defaults.  An estimator registers its key,
class and gains as a controller does (:func:`register_estimator`).  The CLI builds its options
and help from these schemas; :class:`idapbc.runs.scenario.Scenario` validates gains against them.

Registration needs no heavy import (SymPy, JAX): targets may be ``"module:attr"`` strings.
The built-in registrations live in :mod:`idapbc.control.controllers` and :mod:`idapbc.runs.zoo`; modules
named in ``$IDAPBC_PLUGINS`` (comma-separated) or :data:`PLUGIN_MODULES` are imported on the
first lookup, so an out-of-tree controller or system is one module plus one registration
line.  See docs/extending.md.

Nothing here imports the control layer: classes named ``"module:Class"`` are imported with
:mod:`importlib` when first used (:func:`resolve`).
"""

from __future__ import annotations

import importlib
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from idapbc.errors import GainError, ModelError

#: Gain types: ``float`` (a number), ``int`` (an integer), ``matrix`` (a number or a row-major matrix,
#: nested lists), ``floats`` (a vector), ``mapping`` (NAME -> number), ``names`` (a tuple of names),
#: ``bool``, and ``object`` (a Python value such as a NoiseModel: Python only, ``cli=False``, not in a
#: scenario).
GAIN_TYPES = ("float", "int", "matrix", "floats", "mapping", "names", "bool", "object")

#: Modules that register controllers or systems, imported on the first lookup.
BUILTIN_MODULES = ["idapbc.control.controllers", "idapbc.runs.zoo"]
#: Further modules to import on the first lookup (extensions add theirs here or in $IDAPBC_PLUGINS).
PLUGIN_MODULES: list[str] = []


@dataclass(frozen=True)
class Derived:
    """A default computed from the design: ``"module:function"`` called as ``function(design)``."""

    target: str
    doc: str = ""

    def __call__(self, design) -> Any:
        return resolve(self.target)(design)

    def __str__(self) -> str:
        return f"derived ({self.doc or self.target})"


@dataclass(frozen=True)
class Gain:
    """One controller or estimator option: its name (the constructor's keyword), type, default, constraint
    (``positive``, ``nonnegative``, ``spd``, ``psd`` or free text) and one line of doc.

    ``flag`` is the command-line spelling without dashes (default: the name with ``-``);
    ``cli=False`` hides an option set from the system (e.g. ``uncertain``).
    """

    name: str
    type: str
    default: Any = None
    doc: str = ""
    constraint: str = ""
    flag: str | None = None
    cli: bool = True

    def __post_init__(self):
        if self.type not in GAIN_TYPES:
            raise GainError(f"gain {self.name}: type must be one of {', '.join(GAIN_TYPES)}, got {self.type!r}")
        if self.type == "object" and self.cli:
            raise GainError(f"gain {self.name}: an 'object' gain is Python only; declare it with cli=False")

    @property
    def cli_flag(self) -> str:
        return "--" + (self.flag or self.name.replace("_", "-"))

    def coerce(self, value: Any, who: str = "") -> Any:
        """``value`` as a JSON-safe value of this gain's type (GainError naming the gain if not)."""
        where = f"{who} gain {self.name}" if who else f"gain {self.name}"
        if value is None or isinstance(value, Derived):
            return value
        if self.type == "object":
            raise GainError(f"{where}: a Python-only option (a {type(value).__name__}); give it to the "
                            "constructor, not in a scenario or on the command line")
        out: Any
        try:
            if self.type == "float":
                out = _number(value)
            elif self.type == "int":
                # the command line's number parser gives [x] for types other than float
                out = _integer(value)
            elif self.type == "floats":
                out = [_number(v) for v in _seq(value)]
            elif self.type == "matrix":
                out = _number(value) if not isinstance(value, (list, tuple)) and not hasattr(value, "tolist") \
                    else _nested(value.tolist() if hasattr(value, "tolist") else value)
            elif self.type == "mapping":
                if not isinstance(value, Mapping):
                    raise TypeError("expected a mapping NAME -> number")
                out = {str(k): _number(v) for k, v in value.items()}
            elif self.type == "bool":
                out = _boolean(value)
            else:  # names
                out = [value] if isinstance(value, str) else [str(v) for v in _seq(value)]
        except (TypeError, ValueError) as exc:
            raise GainError(f"{where}: expected {self.type}, got {value!r} ({exc})") from None
        return out


def _number(v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) and not hasattr(v, "__float__"):
        raise TypeError(f"{v!r} is not a number")
    x = float(v)
    if not math.isfinite(x):
        raise ValueError("must be finite")
    return x


def _integer(v) -> int:
    x = _number(v)
    if not x.is_integer():
        raise ValueError(f"{v!r} is not an integer")
    return int(x)


def _boolean(v) -> bool:
    if isinstance(v, bool):
        return v
    text = str(v).strip().lower()
    if text in ("1", "1.0", "true", "on", "yes"):
        return True
    if text in ("0", "0.0", "false", "off", "no"):
        return False
    raise ValueError("expected true/false (on/off, 1/0)")


def _seq(v):
    if hasattr(v, "tolist"):
        v = v.tolist()
    if not isinstance(v, (list, tuple)):
        raise TypeError("expected a sequence")
    return v


def _nested(v):
    return [_nested(x) if isinstance(x, (list, tuple)) else _number(x) for x in v]


@dataclass(frozen=True)
class ControllerEntry:
    key: str
    target: Any  # the class, or "module:Class"
    gains: tuple[Gain, ...] = ()
    doc: str = ""

    @property
    def cls(self):
        return resolve(self.target)

    def gain(self, name: str) -> Gain:
        for g in self.gains:
            if g.name == name:
                return g
        raise GainError(f"controller {self.key!r} does not take option {name}; it takes "
                        f"{', '.join(g.name for g in self.gains) or 'no options'}")


@dataclass(frozen=True)
class SystemEntry:
    """A registered system: model and design factories (callables or ``"module:attr"``), its
    run defaults, the controllers that apply and per-controller gain defaults."""

    name: str
    title: str
    model_factory: Any
    design_factory: Any
    x0: tuple
    t1: float
    controllers: tuple = ("ida-pbc",)
    uncertain: tuple = ()
    controller_defaults: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    doc: str = ""

    def model(self):
        """The system's :class:`MechanicalSystem` (the one its design is built on)."""
        return resolve(self.model_factory)()

    def design(self, **parameters):
        """Its IDA-PBC design; ``parameters`` go to the design factory (e.g. ``kv=10``).

        Served from the artefact cache (:mod:`idapbc.core.cache`) when an intact entry exists for this
        system, factory, parameters and library source; otherwise derived and stored.
        """
        from idapbc.core import cache

        factory = self.design_factory
        parts = {"system": self.name, "parameters": parameters,
                 "factory": factory if isinstance(factory, str)
                 else f"{getattr(factory, '__module__', '')}:{getattr(factory, '__qualname__', repr(factory))}"}
        return cache.cached("design", parts, lambda: cache.with_numeric_report(resolve(factory)(**parameters)))

    def defaults_for(self, controller: str) -> dict:
        return dict(self.controller_defaults.get(controller, {}))


_CONTROLLERS: dict[str, ControllerEntry] = {}
_SYSTEMS: dict[str, SystemEntry] = {}
_loaded: set[str] = set()


def resolve(target: Any) -> Any:
    """A ``"module:attr"`` string imported and looked up; anything else returned as is."""
    if not isinstance(target, str):
        return target
    module, _, attr = target.partition(":")
    obj = importlib.import_module(module)
    for part in attr.split(".") if attr else ():
        obj = getattr(obj, part)
    return obj


def load_plugins() -> None:
    """Import the registering modules (built-in, :data:`PLUGIN_MODULES`, ``$IDAPBC_PLUGINS``)."""
    env = [m.strip() for m in os.environ.get("IDAPBC_PLUGINS", "").split(",") if m.strip()]
    for name in BUILTIN_MODULES + PLUGIN_MODULES + env:
        if name not in _loaded:
            _loaded.add(name)
            try:
                importlib.import_module(name)
            except ImportError as exc:
                _loaded.discard(name)
                raise ModelError(f"cannot import the plugin module {name!r} ({exc}); check IDAPBC_PLUGINS "
                                 "and sys.path") from None


def _entry_or_decorator(add, cls):
    """``add(cls)`` (the entry), or with ``cls`` None a class decorator that adds and returns the class."""
    if cls is not None:
        return add(cls)

    def decorate(c):
        add(c)
        return c
    return decorate


def register_controller(key: str, target: Any = None, *, gains=(), doc: str = "") -> Any:
    """Register a controller; also usable as a class decorator (``target`` omitted).

    ``gains`` is a sequence of :class:`Gain`.  Returns the target (the class when decorating).
    """
    def add(t):
        if key in _CONTROLLERS and _CONTROLLERS[key].target is not t:
            old = _CONTROLLERS[key].target
            if not (isinstance(t, type) and isinstance(old, str) and old.endswith(":" + t.__name__)):
                raise GainError(f"a controller named {key!r} is already registered; choose another key")
        names = [g.name for g in gains]
        if len(set(names)) != len(names):
            raise GainError(f"controller {key!r}: each gain may be declared once")
        _CONTROLLERS[key] = ControllerEntry(key, t, tuple(gains), doc or _first_line(t))
        return t

    return add if target is None else add(target)


def register_system(name: str, *, model: Any, design: Any, x0, t1: float, title: str = "",
                    controllers=("ida-pbc",), uncertain=(), controller_defaults=None, doc: str = "") -> SystemEntry:
    """Register a system by name (see :class:`SystemEntry`); returns its entry."""
    if name in _SYSTEMS:
        raise ModelError(f"a system named {name!r} is already registered; choose another name")
    if not (isinstance(t1, (int, float)) and math.isfinite(t1) and t1 > 0):
        raise ModelError(f"system {name!r}: t1 must be a finite number > 0, got {t1!r}")
    entry = SystemEntry(name, title or name, model, design, tuple(float(v) for v in x0), float(t1),
                        tuple(controllers), tuple(uncertain), dict(controller_defaults or {}), doc)
    _SYSTEMS[name] = entry
    return entry


def _first_line(obj) -> str:
    doc = getattr(obj, "__doc__", None) if not isinstance(obj, str) else None
    return (doc or "").strip().split("\n")[0]


def controllers() -> dict[str, ControllerEntry]:
    """Every registered controller by key."""
    load_plugins()
    return dict(_CONTROLLERS)


def systems() -> dict[str, SystemEntry]:
    """Every registered system by name."""
    load_plugins()
    return dict(_SYSTEMS)


def controller(key: str) -> ControllerEntry:
    found = controllers()
    if key not in found:
        raise GainError(f"unknown controller {key!r}; choose one of {', '.join(found)}")
    return found[key]


def system(name: str) -> SystemEntry:
    found = systems()
    if name not in found:
        raise ModelError(f"unknown system {name!r}; the zoo has {', '.join(found)} (or give a .toml model file)")
    return found[name]


def cli_gains() -> dict[str, list[tuple[str, Gain]]]:
    """Command-line gains by flag: ``{"--gamma": [(controller key, Gain), ...]}``."""
    out: dict[str, list[tuple[str, Gain]]] = {}
    for key, entry in controllers().items():
        for g in entry.gains:
            if g.cli:
                out.setdefault(g.cli_flag, []).append((key, g))
    return out


# --------------------------------------------------------------------------- estimators
# An estimator is a third axis beside system and controller: ``--controller`` (Props. 1-3)
# names the unknown (friction or potential parameters) and the paper's adaptive law;
# ``--estimator`` replaces (mode ``ce``) or augments (mode ``composite``) that law with a
# parameter estimator of idapbc.control.estimation.  Its gains are prefixed ``--est-`` on the command
# line because ``--gamma`` is already the paper's adaptation gain.  docs/estimation.md.

#: How an estimator is used: certainty equivalence, or the paper's law plus an estimation-error term.
ESTIMATOR_MODES = ("ce", "composite")


@dataclass(frozen=True)
class EstimatorEntry:
    """A registered estimator: its key, class (or ``"module:Class"``, imported when first used), its
    gains (:class:`Gain`, the one schema of the estimator) and the controllers it can drive."""

    key: str
    target: Any = None  # the class, or "module:Class"
    gains: tuple[Gain, ...] = ()
    doc: str = ""
    controllers: tuple = ()

    @property
    def cls(self):
        """The estimator class (an :class:`idapbc.control.estimation.estimators.Estimator` subclass)."""
        return resolve(self.target)

    def gain(self, name: str) -> Gain:
        for g in self.gains:
            if g.name == name:
                return g
        raise GainError(f"the {self.key} estimator does not take {name}; it takes "
                        f"{', '.join(g.name for g in self.gains) or 'no options'}")

    def schema(self) -> dict[str, tuple]:
        """``{gain: (type, default, constraint, doc)}`` of its registered gains."""
        return {g.name: (g.type, g.default, g.constraint, g.doc) for g in self.gains}


_ESTIMATORS: dict[str, EstimatorEntry] = {}


def register_estimator(key: str, cls: Any = None, *, gains=(), doc: str = "", controllers=()) -> Any:
    """Register an estimator class (or ``"module:Class"``) by key with its gain schema.

    ``gains`` is a sequence of :class:`Gain`; a gain without ``flag`` is ``--est-NAME`` on the command
    line (``--gamma`` is the paper's adaptation gain).  ``controllers``: the adaptive controllers it can
    drive (default: all).  Returns the entry; with ``cls`` omitted it is a class decorator (returning the
    class).
    """
    def add(t):
        if key in _ESTIMATORS and _ESTIMATORS[key].target is not t:
            old = _ESTIMATORS[key].target
            if not (isinstance(t, type) and isinstance(old, str) and old.endswith(":" + t.__name__)):
                raise GainError(f"an estimator named {key!r} is already registered; choose another key")
        names = [g.name for g in gains]
        if len(set(names)) != len(names):
            raise GainError(f"estimator {key!r}: each gain may be declared once")
        own = tuple(g if g.flag or not g.cli else replace(g, flag="est-" + g.name.replace("_", "-")) for g in gains)
        entry = EstimatorEntry(key, t, own, doc or _first_line(t), tuple(controllers))
        _ESTIMATORS[key] = entry
        return entry

    return _entry_or_decorator(add, cls)


def estimators() -> dict[str, EstimatorEntry]:
    """Every registered estimator by key."""
    load_plugins()
    return dict(_ESTIMATORS)


def estimator(key: str) -> EstimatorEntry:
    found = estimators()
    if key not in found:
        raise GainError(f"estimator: unknown estimator {key!r}; choose one of {', '.join(found)}")
    return found[key]


def estimator_schema(key: str) -> dict[str, tuple]:
    """The registered gains of estimator ``key``: ``{gain: (type, default, constraint, doc)}``."""
    return estimator(key).schema()


def cli_estimator_gains() -> dict[str, list[tuple[str, Gain]]]:
    """Command-line estimator gains by flag: ``{"--est-lambda": [(estimator key, Gain), ...]}``."""
    out: dict[str, list[tuple[str, Gain]]] = {}
    for key, entry in estimators().items():
        for g in entry.gains:
            if g.cli:
                out.setdefault(g.cli_flag, []).append((key, g))
    return out


# --------------------------------------------------------------------------- engines

#: The engines built into :func:`idapbc.simulate` (``auto`` picks ``c`` or ``jax``).
BUILTIN_ENGINES = ("jax", "c", "auto")


@dataclass(frozen=True)
class EngineEntry:
    """A registered integration engine: key, class (or ``"module:Class"``) and one line of doc."""

    key: str
    target: Any
    doc: str = ""

    @property
    def cls(self):
        return resolve(self.target)


_ENGINES: dict[str, EngineEntry] = {}


def register_engine(key: str, cls: Any = None, *, doc: str = "") -> Any:
    """Register an integration engine (a subclass of :class:`idapbc.sim.engines.Engine`) by key.

    The key becomes a value of ``simulate(engine=...)`` and of ``idapbc simulate --engine``; the
    built-in keys (jax, c, auto) cannot be taken.  Returns the entry; with ``cls`` omitted it is a
    class decorator (returning the class).
    """
    if not isinstance(key, str) or not key or not all(c.isalnum() or c in "-_" for c in key):
        raise GainError(f"engine key must be a non-empty name of letters, digits, - and _, got {key!r}")
    if key in BUILTIN_ENGINES or key.startswith("c-simd"):
        raise GainError(f"engine {key!r} is built in; register yours under another key")

    def add(t):
        if key in _ENGINES and _ENGINES[key].target is not t:
            raise GainError(f"an engine named {key!r} is already registered; choose another key")
        entry = EngineEntry(key, t, doc or _first_line(t))
        _ENGINES[key] = entry
        return entry

    return _entry_or_decorator(add, cls)


def engines() -> dict[str, EngineEntry]:
    """Every registered (not built-in) engine by key."""
    load_plugins()
    return dict(_ENGINES)


def engine_names() -> tuple[str, ...]:
    """The values ``engine=`` accepts: the built-in ones, then the registered ones."""
    return BUILTIN_ENGINES + tuple(k for k in engines() if k not in BUILTIN_ENGINES)


def unregister(*, controller: str | None = None, system: str | None = None, estimator: str | None = None,
               engine: str | None = None) -> None:
    """Remove a registration (tests and interactive sessions)."""
    if engine is not None:
        _ENGINES.pop(engine, None)
    if controller is not None:
        _CONTROLLERS.pop(controller, None)
    if estimator is not None:
        _ESTIMATORS.pop(estimator, None)
    if system is not None:
        _SYSTEMS.pop(system, None)


