"""``idapbc robustness SYSTEM --param NAME``: where does a plant parameter destroy stability?

Linearises the closed loop at its equilibrium (exact Jacobian, ``jax.jacfwd`` of the compiled
field by default), scans the plant parameter NAME over [LO, HI], bisects the first change of
sign of the largest real part of the eigenvalues (structural zeros of the adaptive loops
excluded) above and below the nominal value, and confirms the critical value by short
simulations from the perturbed equilibrium on each side (docs/outcomes.md).  Examples::

    idapbc robustness disk-on-disk --controller ida-pbc --param friction --json
    idapbc robustness acrobot --param c4 --range 2.5:3.5 --out runs/c4

Default range: [0, 1] for friction parameters, [0.5, 1.5] x nominal otherwise.  Exit status
0 whatever the margin (read it from the output), 2 on bad input.
"""

from __future__ import annotations

import math

from idapbc.cli.options import HelpFormatter, Option, add_options, controller_option, gain_options
from idapbc.errors import SimulationInputError


def options() -> list[Option]:
    return [
        controller_option(),
        *gain_options(),
        Option(("--param",), None, "plant parameter to vary (friction, friction_q1, masses, theta...)", None,
               {"required": True, "metavar": "NAME", "dest": "robust_param"}),
        Option(("--range",), None, "range LO:HI of the parameter", "[0, 1] for friction, [0.5, 1.5] x nominal "
               "otherwise", {"metavar": "LO:HI"}),
        Option(("--set",), None, "other plant parameter values NAME=VALUE (fixed; repeatable)", "nominal values",
               {"action": "append", "metavar": "NAME=VALUE"}),
        Option(("--friction",), None, "viscous friction on the actuated joint(s) when another parameter is varied",
               0.0),
        Option(("--points",), None, "scan points before the bisection", 41, {"type": int}),
        Option(("--method",), None, "Jacobian: jax (exact, compiled field) | sympy (exact, symbolic) | fd "
               "(central differences, a check)", "jax", {"choices": ("jax", "sympy", "fd")}),
        Option(("--no-confirm",), None, "skip the confirming simulations", None,
               {"action": "store_true", "default": False}),
        Option(("--out",), None, "directory for eigenvalues.png and robustness.json", "no files"),
        Option(("--json",), None, "print one JSON object", None, {"action": "store_true", "default": False}),
    ]


def register(sub) -> None:
    from idapbc.core.registry import systems

    p = sub.add_parser("robustness", help="stability margin of a plant parameter (linearisation, bisection)",
                       description=__doc__, formatter_class=HelpFormatter)
    p.add_argument("system", help=f"a registered system ({', '.join(systems())}) or a .toml model file")
    add_options(p, options())
    p.set_defaults(func=run)


def parse_interval(text: str) -> tuple[float, float]:
    lo_s, sep, hi_s = text.partition(":")
    try:
        lo, hi = float(lo_s), float(hi_s)
    except ValueError:
        raise SimulationInputError(f"--range: expected LO:HI (two numbers), got {text!r}") from None
    if not sep or not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise SimulationInputError(f"--range: need finite LO < HI, got {text!r}")
    return lo, hi


def default_range(name: str, nominal: float) -> tuple[float, float]:
    """[0, 1] for friction parameters, [0.5, 1.5] x nominal otherwise (documented in --help)."""
    if name.startswith("friction") or nominal == 0:
        return 0.0, 1.0
    a, b = 0.5 * nominal, 1.5 * nominal
    return (min(a, b), max(a, b))


def _scenario(args):
    """The realised scenario of the controller options (shared parsing with simulate)."""
    from types import SimpleNamespace

    from idapbc.cli.scenario_args import scenario_from_args

    ns = SimpleNamespace(**vars(args))
    for name in ("scenario", "joint_friction", "x0", "xi0", "theta_hat0", "t1", "solver", "rtol", "atol",
                 "max_steps", "samples"):
        setattr(ns, name, None)
    ns.param = args.set
    return scenario_from_args(ns).realise()


def run(args) -> int:
    import json
    import os
    import sys

    from idapbc.analysis.robustness import format_robustness, plot_eigenvalues, robustness
    from idapbc.core.fileio import atomic_write_text, json_default
    from idapbc.errors import ParameterError

    realised = _scenario(args)
    plant, ctrl = realised.plant, realised.controller
    name = args.robust_param
    if name not in plant.parameter_names:
        raise ParameterError(f"--param: the plant of {realised.system_name!r} has no parameter {name!r}; known: "
                             f"{', '.join(plant.parameter_names)}")
    nominal = float(plant.value(name))
    lo, hi = parse_interval(args.range) if args.range else default_range(name, nominal)
    points = 41 if args.points is None else args.points
    if points < 3:
        raise SimulationInputError(f"--points: need at least 3 scan points, got {points}")
    result = robustness(ctrl, plant, name, lo, hi, points=points, method=args.method or "jax",
                        confirm=not args.no_confirm)
    result["text"] = format_robustness(result)
    files = []
    if args.out:
        from idapbc.analysis.plotting import save_figure

        os.makedirs(args.out, exist_ok=True)
        files.append(save_figure(plot_eigenvalues(result), os.path.join(args.out, "eigenvalues.png")))
        path = os.path.join(args.out, "robustness.json")
        atomic_write_text(path, json.dumps(result, allow_nan=False, default=json_default) + "\n")
        files.append(path)
    result["files"] = files
    if args.json:
        sys.stdout.write(json.dumps(result, allow_nan=False, default=json_default) + "\n")
        return 0
    print(result["text"])
    for side in ("critical_below", "critical_above"):
        if result.get(side) is not None:
            print(f"  {side.replace('_', ' ')} the nominal value: {name} = {result[side]:.8g}")
    conf = result.get("confirm")
    if conf:
        for side in ("stable_side", "unstable_side"):
            c = conf[side]
            print(f"  simulation at {name} = {c['value']:.6g} ({side.replace('_', ' ')}): spectral abscissa "
                  f"{c['max_real_part']:.4g}, deviation {c['initial_deviation']:.3g} -> late max "
                  f"{c['late_max_deviation']:.3g} over {c['t1']:.4g} s ({'decays' if c['stable'] else 'grows'})")
    for f in files:
        print(f"  wrote {f}")
    return 0
