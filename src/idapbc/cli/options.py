"""Options shared by the commands, declared once as data.

Each :class:`Option` names the :class:`idapbc.runs.scenario.Scenario` field (or sweep field) it
sets, so that the CLI can map a library error naming a field back to its flag, and a test can
check that every option is documented and honoured.  Controller gains come from the
controller registry.  Nothing here imports JAX, SymPy or matplotlib.  The parsers of option
values are :mod:`idapbc.cli.parsing`; the Scenario the flags describe is built by
:mod:`idapbc.cli.scenario_args`.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from dataclasses import field as dc_field
from typing import Any

from idapbc.cli.parsing import finite_float
from idapbc.core import defaults as D
from idapbc.core.fileio import safe_text
from idapbc.errors import IDAPBCError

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


def engine_option(*, registered: bool = False) -> Option:
    """``--engine`` of simulate and sweep (:mod:`idapbc.sim.engine_c`; docs/scale.md); ``registered``
    adds the engines registered with :func:`idapbc.register_engine` (single runs: simulate)."""
    choices = list(ENGINE_CHOICES)
    extra = ""
    if registered:
        from idapbc.core.registry import engines

        found = engines()
        choices += [k for k in found if k not in choices]
        extra = "".join(f" | {k} ({e.doc})" if e.doc else f" | {k}" for k, e in found.items())
    return Option(("--engine",), None, "integration engine: jax (diffrax) | c (the closed loop as generated C, "
                  "compiled once with the system C compiler and kept in the artefact cache; a warm run imports no "
                  "JAX; continuous-time tsit5/dopri5 runs only) | auto (the default: c where it applies and a "
                  f"compiler is found, else jax; the engine used is recorded in every output){extra}", "auto",
                  {"choices": choices, "default": "auto"})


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


# --------------------------------------------------------------------------- errors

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
