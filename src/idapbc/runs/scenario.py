"""One frozen, serialisable description of a run: :class:`Scenario`.

A scenario names the system (a registered name, or a TOML model file with its sha256), the
design and its parameters, the controller with its gains, the plant (true parameter values,
friction), the initial state, the final time and the solver options.  ``to_dict`` /
``from_dict`` round-trip through JSON (and TOML for reading); :meth:`Scenario.realise` builds
the objects.  A scenario realised and written back (:attr:`Realised.scenario`, every default
filled in) re-runs bit-identically: the CLI's ``--json`` outputs carry it, and
``idapbc simulate --scenario FILE`` reads it back.

Errors name the scenario's fields (``x0: ...``, ``t1: ...``); the CLI maps them to its flags.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from types import MappingProxyType
from typing import Any

from idapbc.core import defaults as D
from idapbc.core.checks import finite_positive, integer_at_least
from idapbc.errors import IDAPBCError, SimulationInputError
from idapbc.model.sources import file_hash, is_mjcf, is_model_file, load_mjcf_cached

FORMAT = 1
_ESTIMATOR_FIELDS = ("estimator", "estimator_mode", "estimator_gains")


def _freeze(v):
    if isinstance(v, Mapping):
        return MappingProxyType({str(k): _freeze(x) for k, x in v.items()})
    if isinstance(v, (list, tuple)):
        return tuple(_freeze(x) for x in v)
    return v


def _thaw(v):
    if isinstance(v, Mapping):
        return {k: _thaw(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_thaw(x) for x in v]
    return v


def _floats(name: str, value, *, allow_none: bool = True) -> tuple | None:
    if value is None:
        if allow_none:
            return None
        raise SimulationInputError(f"{name}: required")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value]
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise SimulationInputError(f"{name}: expected a list of numbers, got {value!r}") from None
    if not all(math.isfinite(v) for v in out):
        raise SimulationInputError(f"{name}: must be finite, got {list(out)}")
    return out


def _with_report(bundle):
    from idapbc.core.cache import with_numeric_report

    with_numeric_report(bundle.design)
    return bundle


@dataclass(frozen=True)
class Scenario:
    """A run: system, design, controller and gains, plant, initial state, horizon, solver.

    ``None`` means "the system's or controller's default" (x0, xi0, t1, friction); a realised
    scenario (:attr:`Realised.scenario`) has every value filled in.
    """

    system: str
    controller: str = "ida-pbc"
    gains: Mapping[str, Any] = field(default_factory=dict)
    system_hash: str | None = None
    design: str = "default"
    design_parameters: Mapping[str, float] = field(default_factory=dict)
    params: Mapping[str, float] = field(default_factory=dict)
    friction: tuple | None = None
    joint_friction: tuple | None = None
    u_max: tuple | None = None
    sample_period: float | None = None
    noise_std: float = 0.0
    noise_seed: int = D.SEED
    x0: tuple | None = None
    xi0: tuple | None = None
    t1: float | None = None
    solver: str = D.SOLVER
    rtol: float = D.RTOL
    atol: float = D.ATOL
    max_steps: int = D.MAX_STEPS
    samples: int = D.SAMPLES
    divergence: float = D.DIVERGENCE
    dt0: float = D.DT0  # first step size; written to files only when changed
    # Parameter estimator driving the adaptive controller (docs/estimation.md): None is the
    # paper's law; a registered estimator key (gradient, drem, concurrent) with its mode and gains.
    estimator: str | None = None
    estimator_mode: str | None = None
    estimator_gains: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.system, str) or not self.system:
            raise SimulationInputError(f"system: expected a system name or a model-file path, got {self.system!r}")
        if not isinstance(self.controller, str) or not self.controller:
            raise SimulationInputError(f"controller: expected a controller key, got {self.controller!r}")
        for name in ("gains", "design_parameters", "params"):
            value = getattr(self, name)
            if not isinstance(value, Mapping):
                raise SimulationInputError(f"{name}: expected a mapping NAME -> value, got {value!r}")
        for name, value in self.params.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise SimulationInputError(f"params: {name} must be a finite number, got {value!r}")
        object.__setattr__(self, "gains", _freeze(self.gains))
        object.__setattr__(self, "design_parameters", _freeze(self.design_parameters))
        object.__setattr__(self, "params", _freeze({k: float(v) for k, v in self.params.items()}))
        for name in ("friction", "joint_friction", "x0", "xi0"):
            object.__setattr__(self, name, _floats(name, getattr(self, name)))
        if self.u_max is not None:
            if isinstance(self.u_max, (int, float)) and not isinstance(self.u_max, bool):
                object.__setattr__(self, "u_max", (self.u_max,))
            try:
                lim = tuple(float(v) for v in self.u_max)
            except (TypeError, ValueError):
                raise SimulationInputError(f"u_max: expected a number or a list of numbers, got {self.u_max!r}") from None
            if not all(v > 0 for v in lim):  # inf allowed (no limit on that input), NaN refused
                raise SimulationInputError(f"u_max: every limit must be > 0, got {list(lim)}")
            object.__setattr__(self, "u_max", lim)
        if self.sample_period is not None:
            T = self.sample_period
            if isinstance(T, bool) or not isinstance(T, (int, float)) or not math.isfinite(T) or T <= 0:
                raise SimulationInputError(f"sample_period: must be a finite number > 0, got {T!r}")
            object.__setattr__(self, "sample_period", float(T))
        if isinstance(self.noise_std, bool) or not isinstance(self.noise_std, (int, float)) \
                or not math.isfinite(self.noise_std) or self.noise_std < 0:
            raise SimulationInputError(f"noise_std: must be a finite number >= 0, got {self.noise_std!r}")
        object.__setattr__(self, "noise_std", float(self.noise_std))
        if isinstance(self.noise_seed, bool) or not isinstance(self.noise_seed, int) or self.noise_seed < 0:
            raise SimulationInputError(f"noise_seed: must be an integer >= 0, got {self.noise_seed!r}")
        if self.t1 is not None:
            if isinstance(self.t1, bool) or not isinstance(self.t1, (int, float)) or not math.isfinite(self.t1) \
                    or self.t1 <= 0:
                raise SimulationInputError(f"t1: must be a finite number > 0, got {self.t1!r}")
            object.__setattr__(self, "t1", float(self.t1))
        for name in ("rtol", "atol", "divergence", "dt0"):  # the checks SolverOptions.validate applies (idapbc.core.checks)
            object.__setattr__(self, name, finite_positive(name, getattr(self, name)))
        for name, low in (("max_steps", 1), ("samples", 2)):
            object.__setattr__(self, name, integer_at_least(name, getattr(self, name), low))
        if not isinstance(self.solver, str):
            raise SimulationInputError(f"solver: expected a solver name, got {self.solver!r}")
        self._check_estimator()

    def _check_estimator(self):
        from idapbc.core.registry import ESTIMATOR_MODES

        if self.estimator is not None and (not isinstance(self.estimator, str) or not self.estimator):
            raise SimulationInputError(f"estimator: expected an estimator key or None, got {self.estimator!r}")
        if self.estimator_mode is not None and self.estimator_mode not in ESTIMATOR_MODES:
            raise SimulationInputError(f"estimator_mode: expected one of {', '.join(ESTIMATOR_MODES)}, "
                                       f"got {self.estimator_mode!r}")
        if not isinstance(self.estimator_gains, Mapping):
            raise SimulationInputError(f"estimator_gains: expected a mapping NAME -> value, got {self.estimator_gains!r}")
        if self.estimator is None and (self.estimator_mode is not None or self.estimator_gains):
            raise SimulationInputError("estimator: estimator_mode and estimator gains need an estimator "
                                       "(gradient, drem or concurrent)")
        object.__setattr__(self, "estimator_gains", _freeze(self.estimator_gains))

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_model_file(cls, path: str, **kw) -> Scenario:
        """A scenario on the model file ``path``, recording its content hash."""
        return cls(system=str(path), system_hash=file_hash(str(path)), **kw)

    @property
    def is_model_file(self) -> bool:
        return is_model_file(self.system)

    def replace(self, **changes) -> Scenario:
        return replace(self, **changes)

    @property
    def solver_options(self):
        """The scenario's integration options as one :class:`idapbc.SolverOptions` (validated)."""
        from idapbc.sim.solution import SOLVER_FIELDS, SolverOptions

        return SolverOptions(**{k: getattr(self, k) for k in SOLVER_FIELDS}).validate()

    def with_options(self, options) -> Scenario:
        """This scenario with the integration options of ``options`` (a :class:`idapbc.SolverOptions`)."""
        from idapbc.sim.solution import SOLVER_FIELDS, SolverOptions

        if not isinstance(options, SolverOptions):
            raise SimulationInputError(f"options: expected an idapbc.SolverOptions, got {type(options).__name__}")
        return replace(self, **{k: getattr(options.validate(), k) for k in SOLVER_FIELDS})

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict:
        """Plain JSON types (lists, dicts, numbers, strings, None)."""
        out = {"format": FORMAT}
        out.update({f.name: _thaw(getattr(self, f.name)) for f in fields(self)})
        if self.estimator is None:  # runs without an estimator keep the files (and digests) they had
            for name in _ESTIMATOR_FIELDS:
                out.pop(name, None)
        if self.dt0 == D.DT0:  # likewise runs with the default first step
            out.pop("dt0")
        return out

    def to_json(self, **kw) -> str:
        return json.dumps(self.to_dict(), allow_nan=False, **kw)

    @classmethod
    def from_dict(cls, data: Mapping) -> Scenario:
        """Inverse of :meth:`to_dict`; missing keys take their defaults, unknown keys are refused."""
        if not isinstance(data, Mapping):
            raise SimulationInputError(f"scenario: expected a mapping, got {type(data).__name__}")
        data = dict(data)
        fmt = data.pop("format", FORMAT)
        if type(fmt) is not int or fmt != FORMAT:  # True == 1 in Python: a bool is not a format number
            raise SimulationInputError(f"format: this idapbc reads scenario format {FORMAT}, got {fmt!r}")
        known = {f.name for f in fields(cls)}
        bad = sorted(set(data) - known)
        if bad:
            raise SimulationInputError(f"scenario: unknown field(s) {', '.join(bad)}; known: {', '.join(sorted(known))}")
        if "system" not in data:
            raise SimulationInputError("system: a scenario needs a system (a registered name or a model file)")
        try:
            return cls(**data)
        except (OverflowError, RecursionError) as exc:
            raise SimulationInputError(f"scenario: a value is out of range or nested too deeply ({exc})") from None

    @classmethod
    def from_file(cls, path: str) -> Scenario:
        """A scenario file (``.json`` or ``.toml``), or an earlier ``--json`` output with a
        ``scenario`` key."""
        from idapbc.core.fileio import read_input_file

        path = str(path)
        # a scenario is small; an earlier --json output carries its trajectory too (64 MiB is ample)
        raw = read_input_file(path, limit=64 * 2 ** 20, what="scenario", error=SimulationInputError)
        if path.endswith(".toml"):
            import tomllib

            try:
                data = tomllib.loads(raw.decode("utf-8"))
            except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
                raise SimulationInputError(f"scenario: {path} is not valid TOML ({exc})") from None
        else:
            try:
                data = json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise SimulationInputError(f"scenario: {path} is not valid JSON ({exc})") from None
            except RecursionError:
                raise SimulationInputError(f"scenario: {path} is nested too deeply to be a scenario") from None
        if isinstance(data, Mapping) and "scenario" in data:
            data = data["scenario"]
        elif isinstance(data, Mapping) and "system" not in data:
            raise SimulationInputError(f"scenario: {path} holds neither a scenario nor a 'scenario' key "
                                       "(write it with --json or Scenario.to_json)")
        return cls.from_dict(data)

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]

    # ------------------------------------------------------------------ building
    def load_system(self):
        """(name, model, design, run defaults) of the scenario's system."""
        if is_mjcf(self.system):
            return self._load_mjcf()
        if self.is_model_file:
            from idapbc.design.modelfile import load_model

            now = file_hash(self.system)
            if self.system_hash is not None and now != self.system_hash:
                raise SimulationInputError(
                    f"system_hash: the model file {self.system} changed since this scenario was written "
                    f"(sha256 {self.system_hash[:12]}..., now {now[:12]}...); restore the file or drop system_hash")
            if self.design_parameters:
                raise SimulationInputError("design_parameters: a model file fixes its design in its [design] "
                                           "section; edit the file instead")
            from idapbc.core import cache

            # keyed by the file's content hash (and path: the bundle names its source)
            b = cache.cached("model-file", {"sha256": now, "path": str(self.system)},
                             lambda: _with_report(load_model(self.system)))
            if b.design is None:
                raise SimulationInputError(f"system: {self.system}: the model file has no [design] section; "
                                           f"synthesise one with `idapbc design {self.system} --out designed.toml`, "
                                           "then simulate designed.toml (or write the section by hand)")
            x0 = tuple(b.x0) if b.x0 is not None else (0.0,) * (2 * b.system.n)
            return b.name, b.system, b.design, {"x0": x0, "t1": b.t1 or 10.0, "uncertain": tuple(b.uncertain),
                                                "controller_defaults": {}, "hash": now}
        from idapbc.core.registry import system

        entry = system(self.system)
        if self.system_hash is not None:
            raise SimulationInputError(f"system_hash: {self.system!r} is a registered system, not a model file")
        design = entry.design(**dict(self.design_parameters))
        return entry.name, entry.model(), design, {"x0": entry.x0, "t1": entry.t1, "uncertain": entry.uncertain,
                                                   "controller_defaults": entry.defaults_for(self.controller),
                                                   "hash": None}

    def _load_mjcf(self):
        import numpy as np

        from idapbc.core.registry import system
        from idapbc.design.acrobot import acrobot_design

        now = file_hash(self.system)
        if self.system_hash is not None and now != self.system_hash:
            raise SimulationInputError(f"system_hash: the MJCF file {self.system} changed since this scenario was written")
        mm = load_mjcf_cached(self.system, now)
        design = acrobot_design(mm.system, **dict(self.design_parameters))
        lim = mm.u_limits
        u_max = tuple(float(v) for v in np.maximum(-lim[:, 0], lim[:, 1]))  # MuJoCo's ctrlrange x gear
        joint = tuple(mm.plant.joint_friction.tolist())  # joint damping
        entry = system("acrobot")  # the design is §6.1's: the Acrobot's defaults apply
        return os.path.basename(self.system), mm.system, design, {
            "x0": (math.pi, 0.0, 0.0, 0.0), "t1": 40.0, "uncertain": entry.uncertain,
            "controller_defaults": entry.defaults_for(self.controller), "hash": now,
            "u_max": None if all(math.isinf(v) for v in u_max) else u_max, "joint_friction": joint}

    def resolved_gains(self, design, system_defaults: Mapping, uncertain: tuple) -> dict:
        """The gains that run: registered defaults, then the system's, then this scenario's."""
        from idapbc.core.registry import Derived, controller

        entry = controller(self.controller)
        out: dict[str, Any] = {}
        for g in entry.gains:
            if g.default is not None:
                out[g.name] = g.coerce(g.default, self.controller)
        if uncertain and any(g.name == "uncertain" for g in entry.gains):
            out["uncertain"] = list(uncertain)
        for k, v in system_defaults.items():
            if isinstance(v, Derived):
                v = v(design)
            out[k] = entry.gain(k).coerce(v, self.controller)
        for k, v in self.gains.items():
            v = entry.gain(k).coerce(_thaw(v), self.controller)
            if v is not None:
                out[k] = v
        return out

    def realise(self) -> Realised:
        """Build (plant, controller, x0, xi0, t1, solver options); refuses a changed model file."""
        import numpy as np

        from idapbc.core.registry import controller as controller_entry
        from idapbc.model.systems.plant import Plant

        name, model, design, sysdef = self.load_system()
        entry = controller_entry(self.controller)
        gains = self.resolved_gains(design, sysdef["controller_defaults"], sysdef["uncertain"])
        kinds = {g.name: g.type for g in entry.gains}
        kwargs = {k: tuple(v) if kinds[k] == "names" else v for k, v in gains.items()}
        est_gains, est_mode = {}, None
        if self.estimator is not None:
            ctrl, est_gains, est_mode = self._estimated(design, kwargs)
        else:
            ctrl = entry.cls(design, **kwargs)
        try:
            jf = self.joint_friction if self.joint_friction is not None else sysdef.get("joint_friction")
            u_max = self.u_max if self.u_max is not None else sysdef.get("u_max")
            plant = Plant.of(model, values=dict(self.params), friction=self.friction if self.friction else 0.0,
                             joint_friction=jf, u_max=u_max)
        except IDAPBCError as exc:
            raise type(exc)(f"friction/joint_friction/params/u_max: {exc}") from None
        n = plant.system.n
        x0 = self.x0 if self.x0 is not None else tuple(float(v) for v in sysdef["x0"])
        if len(x0) != 2 * n:
            raise SimulationInputError(f"x0: needs {2 * n} numbers (q then p), got {len(x0)}")
        if self.estimator is not None:
            # xi0 may be the initial estimate alone (--theta-hat0): the filters start consistent with x0
            th0 = self.xi0 if self.xi0 is not None and len(self.xi0) == len(ctrl.uncertain_symbols) else None
            xi0 = tuple(float(v) for v in np.ravel(ctrl.default_xi0(x0, theta_hat0=th0))) \
                if self.xi0 is None or th0 is not None else self.xi0
        else:
            xi0 = self.xi0 if self.xi0 is not None else tuple(float(v) for v in np.ravel(ctrl.default_xi0()))
        if len(xi0) != ctrl.n_states:
            raise SimulationInputError(f"xi0: needs {ctrl.n_states} numbers (the controller states "
                                       f"{', '.join(ctrl.state_names) or 'none'}), got {len(xi0)}")
        t1 = self.t1 if self.t1 is not None else float(sysdef["t1"])
        friction = self.friction if self.friction is not None else (0.0,) * plant.system.m
        full = replace(self, gains=gains, x0=x0, xi0=xi0, t1=t1, friction=friction,
                       system_hash=sysdef["hash"], u_max=plant.u_max,
                       joint_friction=self.joint_friction if self.joint_friction is not None
                       else sysdef.get("joint_friction"))
        if self.estimator is not None:
            full = replace(full, estimator_mode=est_mode, estimator_gains=est_gains)
        from idapbc.sim.solution import SOLVER_FIELDS

        options: dict[str, Any] = {k: getattr(self, k) for k in SOLVER_FIELDS}
        if self.sample_period is not None:
            options["sample_period"] = self.sample_period
        if self.noise_std > 0:
            options["noise"] = {"std": self.noise_std, "seed": self.noise_seed}
        return Realised(full, name, design, plant, ctrl, np.asarray(x0, dtype=float),
                        np.asarray(xi0, dtype=float), t1, options)

    def _estimated(self, design, base_gains: dict):
        """(controller, resolved estimator gains, mode) for a scenario with an estimator."""
        from idapbc.control.controllers.estimated import BASES
        from idapbc.control.controllers.estimated_gains import build_estimated
        from idapbc.core.registry import estimator as estimator_entry

        if self.controller not in BASES:
            raise SimulationInputError(f"estimator: an estimator drives an adaptive controller ({', '.join(BASES)}), "
                                       f"not {self.controller!r}; choose one with --controller")
        assert self.estimator is not None  # checked by the caller
        entry = estimator_entry(self.estimator)
        mode = self.estimator_mode or "ce"
        gains: dict[str, Any] = {g.name: g.coerce(g.default) for g in entry.gains if g.default is not None}
        for k, v in self.estimator_gains.items():
            g = entry.gain(k)
            v = g.coerce(_thaw(v), f"estimator {self.estimator}")
            if v is not None:
                gains[k] = v
        try:
            ctrl = build_estimated(self.controller, design, base_gains, self.estimator, mode, gains)
        except IDAPBCError as exc:
            msg = str(exc)
            raise type(exc)(msg if ":" in msg.split(" ")[0] else f"estimator: {msg}") from None
        if "finite_time" in {g.name for g in entry.gains}:
            gains["finite_time"] = bool(ctrl.finite_time)  # the resolved default, so a re-run is the same run
        return ctrl, gains, mode

    def simulate(self):
        """Realise and simulate; returns ``(Solution, Realised)``."""
        r = self.realise()
        return r.simulate(), r


@dataclass(frozen=True)
class Realised:
    """The objects a :class:`Scenario` describes; ``scenario`` has every default filled in."""

    scenario: Scenario
    system_name: str
    design: Any
    plant: Any
    controller: Any
    x0: Any
    xi0: Any
    t1: float
    options: Mapping[str, Any]

    def simulate(self, engine: str = "auto"):  # engine: auto, jax or c, as idapbc.simulate
        from idapbc.sim.runner import simulate

        if getattr(self.controller, "estimator", None) == "concurrent":
            # a recorded stack is a sampled memory: integrate between recording instants
            from idapbc.sim.stack import simulate_with_stack

            opts = {k: v for k, v in self.options.items() if k != "samples"}
            return simulate_with_stack(self.plant, self.controller, self.x0, self.t1, xi0=self.xi0, **opts)[0]
        return simulate(self.plant, self.controller, self.x0, self.t1, xi0=self.xi0, engine=engine, **self.options)

    def estimation_summary(self, sol) -> dict | None:
        """The estimator's outputs along ``sol`` (``EstimatedController.summary``) with the plant's true
        values for the error columns, and the outcome verdict of the states; None without an estimator."""
        if self.scenario.estimator is None:
            return None
        try:
            true = [self.plant.value(n) for n in self.controller.uncertain_names]
        except (IDAPBCError, KeyError):
            true = None
        out = self.controller.summary(sol, true)
        try:
            from idapbc.analysis.outcome import outcome_for

            out["outcome"] = outcome_for(sol, self.controller, plant=self.plant).verdict
        except ImportError:  # pragma: no cover - the outcome module is optional here
            pass
        return out
