"""Command-line interface: ``idapbc verify | simulate | reproduce | sweep``.

Errors of ours are printed as one line ``idapbc: error: ...`` with exit status 2 (no
traceback unless ``--debug``); a failed verification exits with status 1.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from .errors import IDAPBCError, SimulationInputError
from .fileio import json_default


# --------------------------------------------------------------------------- helpers

def _floats(text: str, what: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise SimulationInputError(f"{what}: expected comma-separated numbers, got {text!r}") from None


def _assignments(items: Sequence[str] | None, what: str) -> dict[str, float]:
    out = {}
    for item in items or []:
        if "=" not in item:
            raise SimulationInputError(f"{what}: expected NAME=VALUE, got {item!r}")
        key, val = item.split("=", 1)
        try:
            out[key.strip()] = float(val)
        except ValueError:
            raise SimulationInputError(f"{what} {key}: {val!r} is not a number") from None
    return out


def _matrix_arg(text: str | None, what: str):
    if text is None:
        return None
    vals = _floats(text, what)
    if len(vals) == 1:
        return vals[0]
    root = int(round(math.sqrt(len(vals))))
    if root * root == len(vals):
        return [vals[i * root:(i + 1) * root] for i in range(root)]
    return vals


@dataclass
class Bundle:
    """What the CLI needs of a system: model, design and defaults."""

    name: str
    model: Any
    design: Any
    x0: tuple
    t1: float
    uncertain: tuple
    defaults: Callable[[str], dict]


def resolve_system(arg: str) -> Bundle:
    """A zoo name or the path of a TOML model file."""
    if arg.endswith(".toml") or os.path.sep in arg:
        from .modelfile import load_model

        b = load_model(arg)
        if b.design is None:
            raise IDAPBCError(f"{arg}: the model file has no [design] section; add one to verify or simulate")
        return Bundle(b.name, b.system, b.design, tuple(b.x0) if b.x0 is not None else (0.0,) * (2 * b.system.n),
                      b.t1 or 10.0, tuple(b.uncertain), lambda c: {})
    from . import zoo

    entry = zoo.get(arg)
    return Bundle(entry.name, entry.model(), entry.design(), entry.x0, entry.t1, entry.uncertain,
                  lambda c: zoo.defaults(entry.name, c))


def _print_json(obj) -> None:
    sys.stdout.write(json.dumps(obj, indent=None, allow_nan=False, default=json_default) + "\n")


# --------------------------------------------------------------------------- verify

def cmd_verify(args) -> int:
    import sympy as sp

    bundle = resolve_system(args.system)
    design = bundle.design
    report = design.verify(samples=args.samples, seed=args.seed)
    constants = design.constant_values()
    printed = dict(design.printed)
    law = {"u_es": str(design.numeric(design.u_es)[0] if design.system.m == 1 else design.numeric(design.u_es)),
           "u_di": str(design.numeric(design.u_di)[0] if design.system.m == 1 else design.numeric(design.u_di)),
           "latex": {"u_es": sp.latex(design.u_es), "u_di": sp.latex(design.u_di), "Vd": sp.latex(design.Vd)}}
    residuals = {c.name: {"symbolic": c.symbolic, "numeric_worst": c.numeric_worst, "worst_state": c.worst_state,
                          "passed": c.passed} for c in report.checks}
    if args.json:
        _print_json({"system": bundle.name, "design": design.name, "passed": report.passed,
                     "constants": constants, "printed": printed, "parameters": design.values(),
                     "residuals": residuals, "checks": report.to_dict()["checks"], "control_law": law})
    else:
        print(report.format())
        if constants:
            print("\nderived constants (printed value in brackets where the paper prints one):")
            for k, v in constants.items():
                extra = f"  [printed {printed[k]}]" if k in printed else ""
                print(f"  {k:>15} = {v:.10g}{extra}")
        print("\nparameters used:")
        for k, v in design.values().items():
            print(f"  {k:>15} = {v:.10g}")
        print("\ncontrol law (nominal values):")
        print(f"  u_es = {law['u_es']}")
        print(f"  u_di = {law['u_di']}")
        if args.latex:
            print("\nLaTeX:")
            for k, v in law["latex"].items():
                print(f"  {k} = {v}")
    return 0 if report.passed else 1


# --------------------------------------------------------------------------- simulate

def build_controller(bundle: Bundle, args):
    from .controllers import make_controller

    options = dict(bundle.defaults(args.controller))
    explicit = {
        "gamma": _matrix_arg(args.gamma, "--gamma"),
        "psi1_gain": _matrix_arg(args.psi1, "--psi1"),
        "psi2_gain": _matrix_arg(args.psi2, "--psi2"),
    }
    believed = _assignments(args.believe, "--believe")
    if believed:
        explicit["model_values"] = believed
    if args.controller in ("adaptive-potential", "adaptive-potential-st") and bundle.uncertain:
        explicit["uncertain"] = bundle.uncertain
    options.update({k: v for k, v in explicit.items() if v is not None})
    return make_controller(args.controller, bundle.design, **options)


def build_plant(bundle: Bundle, args):
    from .systems.plant import Plant

    values = _assignments(args.param, "--param")
    try:
        friction = float(args.friction) if args.friction is not None else 0.0
    except ValueError:
        raise SimulationInputError(f"--friction: {args.friction!r} is not a number") from None
    joint = _floats(args.joint_friction, "--joint-friction") if args.joint_friction else None
    try:
        return Plant.of(bundle.model, values=values, friction=friction, joint_friction=joint)
    except IDAPBCError as exc:
        raise type(exc)(f"--friction/--param: {exc}") from None


def cmd_simulate(args) -> int:
    import numpy as np

    from .plotting import plot_solution
    from .fileio import atomic_write_text
    from .simulate import simulate

    bundle = resolve_system(args.system)
    controller = build_controller(bundle, args)
    plant = build_plant(bundle, args)
    x0 = _floats(args.x0, "--x0") if args.x0 is not None else list(bundle.x0)
    if len(x0) != 2 * plant.system.n:
        raise SimulationInputError(f"--x0 needs {2 * plant.system.n} numbers (q then p), got {len(x0)}")
    if any(not math.isfinite(v) for v in x0):
        raise SimulationInputError(f"--x0 must be finite, got {args.x0}")
    xi0 = None
    if args.xi0 is not None:
        xi0 = _floats(args.xi0, "--xi0")
    if args.theta_hat0 is not None:
        if xi0 is not None:
            raise SimulationInputError("give --xi0 or --theta-hat0, not both")
        xi0 = _floats(args.theta_hat0, "--theta-hat0")
    if xi0 is not None and any(not math.isfinite(v) for v in xi0):
        raise SimulationInputError(f"--xi0/--theta-hat0 must be finite, got {xi0}")
    t1 = bundle.t1 if args.t1 is None else args.t1
    if not math.isfinite(t1) or t1 <= 0:
        raise SimulationInputError(f"--t1 must be a finite number > 0, got {t1}")
    if args.samples < 2:
        raise SimulationInputError(f"--samples must be >= 2, got {args.samples}")
    sol = simulate(plant, controller, x0, t1, xi0=xi0, samples=args.samples, solver=args.solver,
                   rtol=args.rtol, atol=args.atol, max_steps=args.max_steps)
    files = []
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        csv_path = os.path.join(args.out, "trajectory.csv")
        sol.to_csv(csv_path)
        files = [csv_path] + plot_solution(sol, args.out)
        atomic_write_text(os.path.join(args.out, "solution.json"),
                          json.dumps(sol.to_dict(), allow_nan=False, default=json_default))
    if args.json:
        out = sol.to_dict()
        out["files"] = files
        _print_json(out)
    else:
        print(f"{sol.system} / {sol.controller}: {sol.status.label} ({sol.message})")
        print(f"  final state {dict(zip(sol.columns, np.round(sol.x[-1], 6).tolist()))}")
        print(f"  storage {sol.Hd[0]:.6g} -> {sol.Hd[-1]:.6g}; {sol.steps} steps")
        for f in files:
            print(f"  wrote {f}")
    return 0 if sol.success else 3


# --------------------------------------------------------------------------- reproduce

def cmd_reproduce(args) -> int:
    if args.experiment == "acrobot":
        from .experiments import acrobot

        payload = acrobot.run(args.out, reading=args.reading, quick=args.quick)
    elif args.experiment == "disk-on-disk":
        from .experiments import disk_on_disk

        payload = disk_on_disk.run(args.out, quick=args.quick)
    else:
        from .experiments.report import run_all

        summary = run_all(args.out, quick=args.quick, reading=args.reading)
        print(f"wrote {os.path.join(args.out, 'report.md')} and report.html "
              f"({summary['metadata']['wall_time_s']} s)")
        for name in ("acrobot", "disk-on-disk"):
            print(f"  {name}: " + ", ".join(summary[name]))
        return 0
    print(f"wrote {os.path.join(args.out, 'report.md')}, metrics.json and figures "
          f"({payload['metadata']['wall_time_s']} s)")
    for c in payload["claims"]:
        print(f"  [{c['verdict']}] {c['statement']}")
    return 0


# --------------------------------------------------------------------------- parser

def _add_simulation_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--controller", default="ida-pbc",
                   help="ida-pbc | adaptive-friction | adaptive-potential | adaptive-potential-st")
    p.add_argument("--friction", default=None, help="viscous friction r on the actuated joint (R_f = G r G^T)")
    p.add_argument("--joint-friction", default=None, help="diagonal joint friction d1,...,dn (unmatched on "
                                                          "unactuated joints)")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="true plant parameter value")
    p.add_argument("--believe", action="append", metavar="NAME=VALUE",
                   help="parameter value the ida-pbc controller believes (e.g. theta=0.02385)")
    p.add_argument("--gamma", default=None, help="adaptation gain (number or row-major matrix)")
    p.add_argument("--psi1", default=None, help="K1 of Psi1 = G K1 G^T M^-1")
    p.add_argument("--psi2", default=None, help="Xi2 of Psi2 = G Xi2 (Prop. 3)")
    p.add_argument("--solver", default="tsit5", help="tsit5 | dopri5 | dopri8 | kvaerno5")
    p.add_argument("--rtol", type=float, default=1e-8)
    p.add_argument("--atol", type=float, default=1e-10)
    p.add_argument("--max-steps", type=int, default=200_000)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="idapbc", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = parser.add_subparsers(dest="command", required=True)

    v = sub.add_parser("verify", help="verify an IDA-PBC design (matching equations, equilibrium)")
    v.add_argument("system", help="zoo name (acrobot, disk-on-disk) or a .toml model file")
    v.add_argument("--json", action="store_true")
    v.add_argument("--latex", action="store_true", help="also print the control law in LaTeX")
    v.add_argument("--samples", type=int, default=200)
    v.add_argument("--seed", type=int, default=0)
    v.set_defaults(func=cmd_verify)

    s = sub.add_parser("simulate", help="simulate a closed loop")
    s.add_argument("system")
    _add_simulation_options(s)
    s.add_argument("--x0", default=None, help="q1,...,qn,p1,...,pn")
    s.add_argument("--xi0", default=None, help="initial controller state")
    s.add_argument("--theta-hat0", default=None, help="initial estimate (alias of --xi0)")
    s.add_argument("--t1", type=float, default=None)
    s.add_argument("--samples", type=int, default=201)
    s.add_argument("--out", default=None, help="directory for figures, trajectory.csv and solution.json")
    s.add_argument("--json", action="store_true", help="print one JSON object (status, t, x, u, Hd, ...)")
    s.set_defaults(func=cmd_simulate)

    r = sub.add_parser("reproduce", help="reproduce the paper's experiments (figures, metrics, report)")
    r.add_argument("experiment", choices=["acrobot", "disk-on-disk", "all"])
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument("--reading", default="plant-half", choices=["plant-half", "fixed-estimate"],
                   help="reading of 'the unknown friction was fixed to r/2' (§6.2)")
    r.add_argument("--quick", action="store_true", help="smaller studies (for tests)")
    r.set_defaults(func=cmd_reproduce)

    from .sweep_cli import register_sweep

    register_sweep(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except IDAPBCError as exc:
        if args.debug:
            traceback.print_exc()
        msg = " ".join(str(exc).split("\n")[0].split()) if not args.debug else str(exc)
        print(f"idapbc: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("idapbc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
