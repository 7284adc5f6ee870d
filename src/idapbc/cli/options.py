"""Options shared by the commands, declared once as data.

Each :class:`Option` names the :class:`idapbc.runs.scenario.Scenario` field (or sweep field) it
sets, so that the CLI can map a library error naming a field back to its flag, and a test can
check that every option is documented and honoured.  Controller gains come from the
controller registry.  Nothing here imports JAX, SymPy or matplotlib.
"""

from __future__ import annotations

import argparse
import math
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from dataclasses import field as dc_field
from typing import Any

from idapbc.core import defaults as D
from idapbc.core.fileio import check_memory, safe_text
from idapbc.errors import IDAPBCError, SimulationInputError

# --------------------------------------------------------------------------- parsing helpers

def number(text: str, what: str) -> float:
    """One finite number (``nan``, ``inf`` and digits beyond a float are refused)."""
    try:
        value = float(text)
    except (ValueError, OverflowError):
        raise SimulationInputError(f"{what}: {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise SimulationInputError(f"{what}: must be a finite number, got {text.strip()!r}")
    return value


def floats(text: str, what: str) -> list[float]:
    """Comma-separated finite numbers; an empty field (``3,,0``) is an error, not skipped.

    An empty or blank text is the empty list (a controller without states)."""
    if text.strip() == "":
        return []
    fields = text.split(",")
    for k, v in enumerate(fields):
        if v.strip() == "":
            raise SimulationInputError(f"{what}: field {k + 1} of {len(fields)} is empty in {text!r}; "
                                       "give comma-separated numbers such as 3.14,0,0,0")
    return [number(v, what) for v in fields]


def finite_float(text: str) -> float:
    """argparse ``type`` of the number options: refuses ``nan``, ``inf`` and non-numbers."""
    try:
        return number(text, "value")
    except SimulationInputError:
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}") from None


def assignments(items: Sequence[str] | None, what: str) -> dict[str, float]:
    """``NAME=VALUE`` items as a dict (finite values, non-empty names)."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise SimulationInputError(f"{what}: expected NAME=VALUE, got {item!r}")
        key, val = (s.strip() for s in item.split("=", 1))
        if not key:
            raise SimulationInputError(f"{what}: missing name in {item!r}; expected NAME=VALUE")
        out[key] = number(val, f"{what}: {key}")
    return out


def matrix(text: str, what: str):
    """A number, or a square matrix given row-major, or a vector."""
    vals = floats(text, what)
    if len(vals) == 1:
        return vals[0]
    root = int(round(math.sqrt(len(vals))))
    if root * root == len(vals):
        return [vals[i * root:(i + 1) * root] for i in range(root)]
    return vals


def parse_gain(gain, raw):
    """A gain's command-line text (a list for repeatable NAME=VALUE gains) as its value."""
    what = "gains." + gain.name
    if gain.type == "mapping":
        return assignments(raw, what)
    if gain.type == "matrix":
        return matrix(raw, what)
    if gain.type == "names":
        return [s.strip() for s in raw.split(",") if s.strip()]
    if gain.type == "bool":
        return gain.coerce(raw)
    vals = floats(raw, what)
    if gain.type == "float":
        if len(vals) != 1:
            raise SimulationInputError(f"{what}: expected one number, got {raw!r}")
        return vals[0]
    return vals


# --------------------------------------------------------------------------- declarations

@dataclass(frozen=True)
class Option:
    """One command-line option: flags, the field it sets (None: output only), its help, the
    default shown in the help, argparse keywords and an example value (for the tests)."""

    flags: tuple
    field: str | None
    help: str
    default: Any = None
    kwargs: dict = dc_field(default_factory=dict)
    example: tuple = ()

    @property
    def flag(self) -> str:
        return self.flags[0]

    @property
    def dest(self) -> str:
        return self.kwargs.get("dest") or self.flags[0].lstrip("-").replace("-", "_")

    def add_to(self, parser: argparse.ArgumentParser) -> None:
        kw = dict(self.kwargs)
        kw.setdefault("default", None)
        text = self.help
        if self.default is not None and "default:" not in text:
            text += f" (default: {self.default})"
        parser.add_argument(*self.flags, help=text, **kw)


def _solver_options() -> list[Option]:
    return [
        Option(("--solver",), "solver", "ODE solver: tsit5 | dopri5 | dopri8 | kvaerno5 (stiff)", D.SOLVER,
               example=("dopri5",)),
        Option(("--rtol",), "rtol", "relative tolerance of the step-size controller", D.RTOL,
               {"type": finite_float}, ("1e-7",)),
        Option(("--atol",), "atol", "absolute tolerance of the step-size controller", D.ATOL,
               {"type": finite_float}, ("1e-9",)),
        Option(("--max-steps",), "max_steps", "most accepted steps per trajectory", D.MAX_STEPS,
               {"type": int}, ("1000",)),
        Option(("--samples",), "samples", "equally spaced output times per trajectory", D.SAMPLES,
               {"type": int}, ("11",)),
    ]


def gain_options() -> list[Option]:
    """One option per command-line gain flag of the registered controllers."""
    from idapbc.core.registry import cli_gains

    out = []
    for flag, users in cli_gains().items():
        g = users[0][1]
        who = ", ".join(k for k, _ in users)
        defaults = sorted({str(gg.default) for _, gg in users if gg.default is not None})
        text = f"{g.doc}{' [' + g.constraint + ']' if g.constraint else ''}; controllers: {who}"
        kw: dict = {"metavar": "NAME=VALUE", "action": "append"} if g.type == "mapping" else {}
        example = ("theta=0.03",) if g.type == "mapping" else ("2",)
        out.append(Option((flag,), f"gains.{g.name}", text, ", ".join(defaults) or None, kw, example))
    return out


def estimator_options() -> list[Option]:
    """--estimator, --estimator-mode and one option per estimator gain (the estimator registry)."""
    from idapbc.core.registry import ESTIMATOR_MODES, cli_estimator_gains, estimators

    entries = estimators()
    text = ("parameter estimator driving the adaptive controller (--controller adaptive-friction | "
            "adaptive-potential | adaptive-potential-st names the unknown): "
            + "; ".join(f"{k} ({e.doc})" for k, e in entries.items()))
    text += "; 'none' drops the estimator of a --scenario file"
    out = [Option(("--estimator",), "estimator", text, "none: the paper's adaptive law",
                  {"metavar": "{" + ",".join(entries) + "}"}, ("drem",)),
           Option(("--estimator-mode",), "estimator_mode", "how the estimate is used: ce (certainty equivalence: "
                  "the base control law with the estimator's estimate) | composite (the paper's adaptive law plus "
                  "k Gamma times the estimator's error term)", "ce", {"choices": ESTIMATOR_MODES},
                  ("composite",))]
    for flag, users in cli_estimator_gains().items():
        g = users[0][1]
        who = ", ".join(k for k, _ in users)
        defaults = sorted({str(gg.default) for _, gg in users if gg.default is not None})
        text = f"{g.doc}{' [' + g.constraint + ']' if g.constraint else ''}; estimators: {who}"
        # a value other than the default, valid for the gain (the option test changes each one)
        if g.type == "bool":
            example = ("true",) if g.default is False else ("false",)  # None: on where it applies
        else:
            example = ("0.5",) if g.constraint == "in (0, 1)" else ("3",)
        out.append(Option((flag,), f"estimator_gains.{g.name}", text, ", ".join(defaults) or None, {}, example))
    return out


def controller_option() -> Option:
    from idapbc.core.registry import controllers

    entries = controllers()
    text = "controller: " + "; ".join(f"{k} ({e.doc})" if e.doc else k for k, e in entries.items())
    return Option(("--controller",), "controller", text, "ida-pbc", {"metavar": "KEY"}, ("adaptive-friction",))


def system_options(*, sweep: bool) -> list[Option]:
    """The scenario options of simulate and sweep (sweep's --param takes ranges)."""
    opts = [
        Option(("--scenario",), "scenario", "start from this scenario file (.json/.toml) or an earlier --json "
               "output; other options override its fields", None, {"metavar": "FILE"}),
        controller_option(),
        *gain_options(),
        *estimator_options(),
        Option(("--friction",), "friction", "viscous friction r on the actuated joint(s) (R_f = G r G^T, eq. 13)",
               0.0, example=("1.5",)),
        Option(("--joint-friction",), "joint_friction", "diagonal joint friction d1,...,dn (unmatched on "
               "unactuated joints)", "0 on every joint", example=("0.1,0.2",)),
        Option(("--u-max",), "u_max", "torque limit(s): u = clip(u, -U, U), one value or one per input "
               "(the design's certificate does not hold while saturated)", "no limit", example=("150",)),
        Option(("--x0",), "x0", "initial state q1,...,qn,p1,...,pn", "the system's", example=("3,0,0,0",)),
        Option(("--xi0",), "xi0", "initial controller state", "the controller's", example=("0.5",)),
        Option(("--t1",), "t1", "final time [s]", "the system's", {"type": finite_float}, ("3",)),
        *_solver_options(),
    ]
    if sweep:
        opts.append(Option(("--param",), "params", "plant parameter: NAME=LO:HI (swept) or NAME=VALUE (fixed); "
                           "repeatable (friction, friction_q1, masses, theta...)", "nominal values",
                           {"action": "append", "metavar": "NAME=LO:HI"}, ("friction=0:1",)))
    else:
        opts.append(Option(("--param",), "params", "true plant parameter value NAME=VALUE; repeatable",
                           "nominal values", {"action": "append", "metavar": "NAME=VALUE"}, ("c1=2.5",)))
        opts.append(Option(("--sample-period",), "sample_period", "run the controller at this period [s] with "
                           "zero-order hold", "continuous", {"type": float}, ("0.01",)))
        opts.append(Option(("--noise-std",), "noise_std", "std of the Gaussian noise added to the measured (q, p)",
                           0.0, {"type": float}, ("0.001",)))
        opts.append(Option(("--noise-seed",), "noise_seed", "seed of the measurement noise", D.SEED,
                           {"type": int}, ("3",)))
        opts.append(Option(("--theta-hat0",), "xi0", "initial estimate (alias of --xi0)", "the controller's",
                           example=("0.5",)))
    return opts


def sweep_options() -> list[Option]:
    return [
        Option(("--x0-range",), "x0_ranges", "initial-state entry (q1, p2, a controller state...) swept over "
               "NAME=LO:HI or fixed NAME=VALUE; repeatable; two swept entries give a basin map", "none",
               {"action": "append", "metavar": "NAME=LO:HI"}, ("q2=-1:1",)),
        Option(("--n",), "n", "number of samples (a grid uses round(n^(1/d)) per axis)", 1000, {"type": int},
               ("7",)),
        Option(("--seed",), "seed", "seed of the random samples", D.SEED, {"type": int}, ("3",)),
        Option(("--grid",), "grid", "full grid over the swept ranges instead of random samples", None,
               {"action": "store_true", "default": False}, ()),
        Option(("--chunk-size",), "chunk_size", "samples per chunk (one file per chunk)", 500, {"type": int},
               ("3",)),
        Option(("--tol",), "tol", "convergence tolerance on |q(t1) - q_e| (angles modulo 2 pi) and |p(t1)|",
               D.CONVERGENCE_TOL, {"type": finite_float}, ("0.05",)),
        Option(("--band",), "band", "settling band on |q - q_e|", D.SETTLING_BAND, {"type": finite_float}, ("0.1",)),
        Option(("--out",), "out", "output directory (chunks/, manifest.json, summary.json, plots)", None,
               {"required": True}),
        Option(("--resume",), "resume", "continue the sweep stored in --out (same options)", None,
               {"action": "store_true", "default": False}),
        Option(("--no-progress",), None, "no progress bar", None, {"action": "store_true", "default": False}),
        Option(("--no-plots",), None, "write no figures (results.npz and summary.json hold everything they show; "
               "saves importing matplotlib, about 0.5 s of a short sweep)", None,
               {"action": "store_true", "default": False}),
        Option(("--no-cache",), None, "do not use the persistent compilation cache ($IDAPBC_CACHE_DIR or "
               "~/.cache/idapbc/jax)", None, {"action": "store_true", "default": False}),
        Option(("--json",), None, "print the summary as one JSON object", None,
               {"action": "store_true", "default": False}),
    ]


ENGINE_CHOICES = ("jax", "c", "auto")


def engine_option() -> Option:
    """``--engine`` of simulate and sweep (:mod:`idapbc.sim.engine_c`; docs/scale.md)."""
    return Option(("--engine",), None, "integration engine: jax (diffrax) | c (the closed loop as generated C, "
                  "compiled once with the system C compiler and kept in the artefact cache; a warm run imports no "
                  "JAX; continuous-time tsit5/dopri5 runs only) | auto (the default: c where it applies and a "
                  "compiler is found, else jax; the engine used is recorded in every output)", "auto",
                  {"choices": list(ENGINE_CHOICES), "default": "auto"})


def c_engine(engine: str, build):
    """``--engine c|auto`` of simulate and sweep: ``(build(), None)`` where the C engine runs
    (``build`` makes the plan, :func:`idapbc.runs.c_plan.cli_plan`), else ``(None, reason)``: JAX runs
    instead, with the note printed when no compiler works; ``--engine c`` on a run the C engine
    does not implement raises its one-line error (auto falls back silently)."""
    from idapbc.native import toolchain
    from idapbc.sim import engine_c

    if not toolchain.available():
        exc = engine_c.CEngineUnavailable(toolchain.compiler_problem())
        if engine == "c":  # asked for by name: say so; auto records the reason in the output only
            engine_c.note_fallback(exc)
        return None, str(exc)
    try:
        return build(), None
    except engine_c.CEngineUnsupported as exc:
        if engine == "c":
            raise
        return None, str(exc)
    except engine_c.CEngineUnavailable as exc:
        engine_c.note_fallback(exc)
        return None, str(exc)


def configure_jax(args) -> None:
    """The JAX set-up every command runs first (the C engine's warm path skips it)."""
    import os

    from idapbc.core import cache
    from idapbc.core._jax import configure

    # Equinox's default runtime checks add host callbacks, and JAX never writes a program with
    # host callbacks to its persistent cache: every warm simulate would recompile (seconds).
    # Our solves run with throw=False and report failures as status codes, so NaN mode loses
    # no diagnosis; EQX_ON_ERROR=raise restores the checks.  Read when equinox is imported.
    if "equinox" not in sys.modules:
        os.environ.setdefault("EQX_ON_ERROR", "nan")

    # JAX's persistent compilation cache beside the artefact cache (off with --no-cache or
    # IDAPBC_NO_CACHE=1), so a warm simulate/sweep skips XLA compilation
    configure(x64=True, persistent_cache=cache.enabled() and not getattr(args, "no_cache", False))


def add_options(parser: argparse.ArgumentParser, options: Sequence[Option]) -> None:
    for opt in options:
        opt.add_to(parser)


# --------------------------------------------------------------------------- from arguments to a Scenario

def scenario_from_args(args, *, sweep: bool = False):
    """The :class:`Scenario` the parsed arguments describe (``--scenario`` then the flags)."""
    from idapbc.core.registry import controller as controller_entry
    from idapbc.runs.scenario import Scenario, file_hash, is_model_file

    base = Scenario.from_file(args.scenario) if getattr(args, "scenario", None) else None
    if base is None and not args.system:
        raise SimulationInputError("system: give a system (a registered system such as acrobot, or a .toml model file) or --scenario FILE")
    changes: dict[str, Any] = {}
    if args.system and (base is None or args.system != base.system):
        changes["system"] = args.system
        changes["system_hash"] = file_hash(args.system) if is_model_file(args.system) else None
    if args.controller is not None and (base is None or args.controller != base.controller):
        changes["controller"] = args.controller
        if base is not None:
            changes["gains"] = {}
    key = changes.get("controller") or (base.controller if base else "ida-pbc")
    entry = controller_entry(key)
    gains = dict(changes.get("gains", base.gains if base else {}))
    for g in entry.gains:
        if not g.cli:
            continue
        raw = getattr(args, g.cli_flag[2:].replace("-", "_"), None)
        if raw is None:
            continue
        gains[g.name] = parse_gain(g, raw)
    # a flag given for a gain this controller does not take is an error, as in the library
    from idapbc.core.registry import cli_gains

    for flag, users in cli_gains().items():
        if getattr(args, flag[2:].replace("-", "_"), None) is not None and key not in [k for k, _ in users]:
            from idapbc.errors import GainError

            raise GainError(f"controller {key!r} does not take {users[0][1].name} ({flag}); it takes "
                            f"{', '.join(g.name for g in entry.gains) or 'no options'}")
    changes["gains"] = gains
    if args.friction is not None:
        changes["friction"] = floats(args.friction, "friction")
    if args.joint_friction is not None:
        changes["joint_friction"] = floats(args.joint_friction, "joint_friction")
    if not sweep and args.param:
        changes["params"] = dict(base.params if base else {}, **assignments(args.param, "params"))
    if getattr(args, "u_max", None) is not None:
        changes["u_max"] = floats(args.u_max, "u_max")
    if args.x0 is not None:
        changes["x0"] = floats(args.x0, "x0")
    xi0 = args.xi0
    theta = getattr(args, "theta_hat0", None)
    if theta is not None:
        if xi0 is not None:
            raise SimulationInputError("xi0: give --xi0 or --theta-hat0, not both")
        xi0 = theta
    if xi0 is not None:
        changes["xi0"] = floats(xi0, "xi0")
    for name in ("t1", "solver", "rtol", "atol", "max_steps", "samples", "sample_period", "noise_std",
                 "noise_seed"):
        value = getattr(args, name, None)
        if value is not None:
            changes[name] = value
    _estimator_changes(args, base, changes, sweep)
    if args.samples is not None:  # one trajectory's output (a sweep also bounds samples x chunk)
        check_memory("samples", args.samples, SAMPLE_BYTES, "output times")
    if base is None:
        return Scenario(**changes)
    return base.replace(**changes)


def _estimator_changes(args, base, changes: dict, sweep: bool) -> None:
    """--estimator, --estimator-mode and the --est-* gains into ``changes``."""
    from idapbc.core.registry import cli_estimator_gains
    from idapbc.errors import GainError

    est = getattr(args, "estimator", None)
    if est is not None and est.lower() in ("none", "off"):
        changes.update(estimator=None, estimator_mode=None, estimator_gains={})
        est = None
    elif est is not None and (base is None or est != base.estimator):
        changes.update(estimator=est, estimator_gains={})
    key = changes["estimator"] if "estimator" in changes else (base.estimator if base else None)
    if getattr(args, "estimator_mode", None) is not None:
        changes["estimator_mode"] = args.estimator_mode
    gains = dict(changes.get("estimator_gains", base.estimator_gains if base else {}))
    for flag, users in cli_estimator_gains().items():
        raw = getattr(args, flag[2:].replace("-", "_"), None)
        if raw is None:
            continue
        if key is None:
            raise SimulationInputError(f"estimator: {flag} is a gain of an estimator; give --estimator too")
        g = dict(users).get(key)
        if g is None:
            raise GainError(f"the {key} estimator does not take {users[0][1].name} ({flag}); it takes "
                            f"{', '.join(gg.name for k, gg in users if k == key) or 'other gains'} "
                            f"(see 'idapbc simulate --help')")
        gains[g.name] = parse_gain(g, raw)
    if gains != dict(base.estimator_gains if base else {}):
        changes["estimator_gains"] = gains
    if sweep and key == "concurrent":
        raise SimulationInputError("estimator: sweep cannot run the concurrent estimator (its recorded stack is a "
                                   "sampled memory the batch integrator does not update); use --estimator drem or "
                                   "gradient, or idapbc simulate per run")


# --------------------------------------------------------------------------- errors

#: Bytes one output time of a trajectory may take (states, inputs, storage; 2 * 12 coordinates and
#: a controller state, with room for the copies the batch and the outputs keep).
SAMPLE_BYTES = 8 * 4 * 30

#: Library field names -> command-line flags (for error messages).
FIELD_FLAGS = {"system": "system", "controller": "--controller", "friction": "--friction",
               "joint_friction": "--joint-friction", "params": "--param", "x0": "--x0", "xi0": "--xi0",
               "t1": "--t1", "solver": "--solver", "rtol": "--rtol", "atol": "--atol", "max_steps": "--max-steps",
               "samples": "--samples", "scenario": "--scenario", "system_hash": "system",
               "x0_ranges": "--x0-range", "n": "--n", "seed": "--seed", "grid": "--grid",
               "chunk_size": "--chunk-size", "tol": "--tol", "band": "--band", "out": "--out",
               "resume": "--resume", "u_max": "--u-max", "sample_period": "--sample-period",
               "noise_std": "--noise-std", "noise_seed": "--noise-seed", "format": "--scenario",
               "design_parameters": "--scenario", "estimator": "--estimator", "estimator_mode": "--estimator-mode",
               "estimator_gains": "--scenario"}
_PREFIX = re.compile(r"^([A-Za-z0-9_./]+): ")


def flag_of(name: str) -> str | None:
    if name.startswith("estimator_gains."):
        from idapbc.core.registry import cli_estimator_gains

        for flag, users in cli_estimator_gains().items():
            if any(g.name == name[16:] for _, g in users):
                return flag
        return None
    if name.startswith("gains."):
        from idapbc.core.registry import cli_gains

        for flag, users in cli_gains().items():
            if any(g.name == name[6:] for _, g in users):
                return flag
        return None
    return FIELD_FLAGS.get(name)


def format_error(exc: BaseException) -> str:
    """One line: every line of the message joined, control characters escaped
    (:func:`idapbc.core.fileio.safe_text`); a leading ``field:`` shown as its flag."""
    msg = " ".join(safe_text(exc).split())
    m = _PREFIX.match(msg)
    if m:
        parts = m.group(1).split("/")
        flags = [flag_of(p) for p in parts]
        if all(flags):
            msg = "/".join(dict.fromkeys(f for f in flags if f)) + ": " + msg[m.end():]
    return msg


class ArgumentParser(argparse.ArgumentParser):
    """argparse with one-line errors (and a hint to use --help) instead of the usage block."""

    def error(self, message: str):  # type: ignore[override]
        message = " ".join(safe_text(message).split())
        sys.stderr.write(f"idapbc: error: {message} (see '{safe_text(self.prog)} --help')\n")
        raise SystemExit(2)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Wider help, descriptions kept as written."""

    def __init__(self, prog, **kw):
        kw.setdefault("max_help_position", 32)
        super().__init__(prog, **kw)


def report_error(exc: IDAPBCError, debug: bool) -> int:
    import traceback

    if debug:
        traceback.print_exc()
    print(f"idapbc: error: {format_error(exc)}", file=sys.stderr)
    return 2
