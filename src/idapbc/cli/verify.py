"""``idapbc verify SYSTEM``: check an IDA-PBC design (matching equations, equilibrium)."""

from __future__ import annotations

from .. import defaults as D
from .options import HelpFormatter, Option, add_options

OPTIONS = [
    Option(("--json",), None, "print one JSON object instead of text", None, {"action": "store_true", "default": False}),
    Option(("--latex",), None, "also print the control law in LaTeX", None, {"action": "store_true", "default": False}),
    Option(("--samples",), "samples", "random states for the numerical residual checks", D.VERIFY_SAMPLES,
           {"type": int, "default": D.VERIFY_SAMPLES}),
    Option(("--seed",), "seed", "seed of the random states", D.SEED, {"type": int, "default": D.SEED}),
]


def register(sub) -> None:
    p = sub.add_parser("verify", help="verify an IDA-PBC design (matching equations, equilibrium)",
                       description=__doc__, formatter_class=HelpFormatter)
    p.add_argument("system", help="zoo name (acrobot, disk-on-disk) or a .toml model file")
    add_options(p, OPTIONS)
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import sys

    import sympy as sp

    from ..fileio import json_default
    from ..scenario import Scenario, is_model_file

    scenario = Scenario.from_model_file(args.system) if is_model_file(args.system) else Scenario(args.system)
    from .. import cache

    name, _, design, sysdef = scenario.load_system()

    def build():
        report = design.verify(samples=args.samples, seed=args.seed)
        single = design.system.m == 1
        law = {"u_es": str(design.numeric(design.u_es)[0] if single else design.numeric(design.u_es)),
               "u_di": str(design.numeric(design.u_di)[0] if single else design.numeric(design.u_di)),
               "latex": {"u_es": sp.latex(design.u_es), "u_di": sp.latex(design.u_di), "Vd": sp.latex(design.Vd)}}
        return report, design.constant_values(), dict(design.printed), law, design.values()

    # the numeric report and printed law are cached beside the design (same key parts + samples, seed)
    parts = {"system": name, "design_parameters": scenario.to_dict().get("design_parameters"),
             "sha256": sysdef["hash"], "samples": args.samples, "seed": args.seed}
    report, constants, printed, law, values = cache.cached("verify-result", parts, build)
    residuals = {c.name: {"symbolic": c.symbolic, "numeric_worst": c.numeric_worst, "worst_state": c.worst_state,
                          "passed": c.passed} for c in report.checks}
    if args.json:
        sys.stdout.write(json.dumps(
            {"system": name, "design": design.name, "passed": report.passed, "scenario": scenario.to_dict(),
             "samples": args.samples, "seed": args.seed, "constants": constants, "printed": printed,
             "parameters": values, "residuals": residuals, "checks": report.to_dict()["checks"],
             "control_law": law}, allow_nan=False, default=json_default) + "\n")
        return 0 if report.passed else 1
    print(report.format())
    if constants:
        print("\nderived constants (printed value in brackets where the paper prints one):")
        for k, v in constants.items():
            extra = f"  [printed {printed[k]}]" if k in printed else ""
            print(f"  {k:>15} = {v:.10g}{extra}")
    print("\nparameters used:")
    for k, v in values.items():
        print(f"  {k:>15} = {v:.10g}")
    print("\ncontrol law (nominal values):")
    print(f"  u_es = {law['u_es']}")
    print(f"  u_di = {law['u_di']}")
    if args.latex:
        print("\nLaTeX:")
        for k, v in law["latex"].items():
            print(f"  {k} = {v}")
    return 0 if report.passed else 1
