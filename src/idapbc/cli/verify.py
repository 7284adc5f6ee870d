"""``idapbc verify SYSTEM``: check an IDA-PBC design (matching equations, equilibrium).

Besides the local checks (eqs. 5-10), a global analysis of Vd finds every critical point of
Vd in a box by a multi-start root search on grad Vd and classifies it by its Hessian; when
another minimum has Vd <= Vd(q_e), or Vd is lower on the box boundary, the report warns that
q_e is only a local minimum (``vd_analysis`` in --json; docs/outcomes.md).  Default box:
|q_i - q_e,i| <= 4 pi for angles, <= 10 for other coordinates.

With --u-max U, the catch basin under that torque bound: the largest sublevel set {Hd <= c}
of the classical IDA-PBC loop (eqs. 4, 7-10) on the nominal plant without friction that holds
no other critical point of Vd and on which |u_i| <= U_i (``catch_basin`` in --json;
docs/basin.md).
"""

from __future__ import annotations

import math

from idapbc.cli.options import HelpFormatter, Option, add_options
from idapbc.core import defaults as D
from idapbc.errors import SimulationInputError

#: Check of design.verify whose line the global analysis qualifies.
LOCAL_MIN_CHECK = "Vd strict minimum at q_e"

OPTIONS = [
    Option(("--json",), None, "print one JSON object instead of text", None, {"action": "store_true", "default": False}),
    Option(("--latex",), None, "also print the control law in LaTeX", None, {"action": "store_true", "default": False}),
    Option(("--samples",), "samples", "random states for the numerical residual checks", D.VERIFY_SAMPLES,
           {"type": int, "default": D.VERIFY_SAMPLES}),
    Option(("--seed",), "seed", "seed of the random states", D.SEED, {"type": int, "default": D.SEED}),
    Option(("--box",), None, "search box of the global Vd analysis, NAME=LO:HI per coordinate, comma-separated "
           "(e.g. q1=-12:12,q2=-12:12); coordinates not named keep the default", "|q_i - q_e,i| <= 4 pi for "
           "angles, <= 10 otherwise", {"metavar": "NAME=LO:HI,..."}),
    Option(("--box-scale",), None, "multiply the default box half-widths by this factor", 1.0,
           {"type": float, "metavar": "F"}),
    Option(("--starts",), None, "Sobol starts of the multi-start root search on grad Vd (plus a 17-per-axis "
           "grid for n <= 3)", 1024, {"type": int, "metavar": "N"}),
    Option(("--no-vd-analysis",), None, "skip the global analysis of Vd", None,
           {"action": "store_true", "default": False}),
    Option(("--u-max",), None, "torque bound: report the catch basin, the largest sublevel set of Hd certified "
           "to hold no other critical point of Vd and to need |u_i| <= U_i (one value, or one per actuated input)",
           None, {"metavar": "U[,U...]"}),
]


def parse_box(design, text: str | None, scale: float | None) -> tuple:
    """The search box from --box / --box-scale (default :func:`default_box`)."""
    from idapbc.design.critical_points import ANGLE_HALF_WIDTH, LINEAR_HALF_WIDTH, default_box

    s = design.system
    scale = 1.0 if scale is None else float(scale)
    if not (math.isfinite(scale) and scale > 0):
        raise SimulationInputError(f"--box-scale: must be a positive number, got {scale}")
    box = list(default_box(design, [scale * (ANGLE_HALF_WIDTH if a else LINEAR_HALF_WIDTH) for a in s.angles]))
    names = [v.name for v in s.q]
    for item in (text or "").split(","):
        if not item.strip():
            continue
        name, sep, rng = item.partition("=")
        name = name.strip()
        if not sep or name not in names:
            raise SimulationInputError(f"--box: expected NAME=LO:HI with NAME one of {', '.join(names)}, "
                                       f"got {item!r}")
        try:
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise SimulationInputError(f"--box: {name}: expected LO:HI (two numbers), got {rng!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
            raise SimulationInputError(f"--box: {name}: need finite LO < HI, got {rng!r}")
        box[names.index(name)] = (lo, hi)
    return tuple(box)


def qualify_local_minimum(report, analysis):
    """The report with the "Vd strict minimum at q_e" line saying, when Vd has a lower
    minimum (or is lower on the box boundary), that q_e is only a local minimum."""
    from dataclasses import replace

    from idapbc.design.verification import VerificationReport

    if analysis is None or analysis.global_minimum_at_target:
        return report
    lower = analysis.lower_minima
    if lower:
        where = "; ".join("q = (" + ", ".join(f"{v:.4f}" for v in p.q) + f") with Vd = {p.Vd:.6g}" for p in lower)
        extra = (f"ONLY A LOCAL MINIMUM: {len(lower)} lower minimum(s) of Vd in the box "
                 f"(Vd(q_e) = {analysis.Vd_qe:.6g}): {where}")
    else:
        extra = (f"ONLY A LOCAL MINIMUM: Vd on the box boundary reaches {analysis.box_min['Vd']:.6g} < "
                 f"Vd(q_e) = {analysis.Vd_qe:.6g} (Vd may be unbounded below)")
    checks = tuple(replace(c, detail="; ".join(d for d in (c.detail, extra) if d)) if c.name == LOCAL_MIN_CHECK
                   else c for c in report.checks)
    return VerificationReport(report.subject, checks)


def parse_u_max(text: str, m: int) -> tuple:
    """--u-max: one positive finite number, or one per actuated input."""
    from idapbc.cli.parsing import floats

    values = floats(text, "--u-max")
    if not values or len(values) not in (1, m):
        want = "one bound" if m == 1 else f"one bound or {m} (one per actuated input)"
        raise SimulationInputError(f"--u-max: give {want}, got {len(values)} values")
    if any(v <= 0 for v in values):
        raise SimulationInputError(f"--u-max: every bound must be positive, got {text!r}")
    return tuple(values * m if len(values) == 1 else values)


def catch_basin_report(design, analysis, u_max: tuple):
    """The catch basin of classical IDA-PBC on the nominal plant without friction, or the reason
    there is none (:class:`idapbc.analysis.basin_torque.CatchBasin`)."""
    from idapbc.analysis.basin_torque import CatchBasin, catch_basin
    from idapbc.control.controllers import make_controller
    from idapbc.errors import DesignError

    try:
        controller = make_controller("ida-pbc", design)
    except DesignError as exc:
        return CatchBasin(False, f"the design fails verification ({str(exc).splitlines()[0]})", "ida-pbc", u_max)
    return catch_basin(controller, u_max=u_max, analysis=analysis)


def mjcf_note(path: str, design, passed: bool) -> str:
    """Two lines for an MJCF system: which design ``verify`` applied, and why."""
    gains = ", ".join(f"{p.name} = {float(p.value):g}" for p in design.parameters)
    fitted = ", ".join(f"{k} = {v:.4g}" for k, v in design.system.values().items() if k in ("c1", "c2", "c3", "c4", "c5"))
    return (f"design: {design.name} with the paper's §6.2 gains ({gains}), applied to the Acrobot form fitted to "
            f"the MJCF ({fitted}): an MJCF file gets the library's Acrobot design, derived for the paper's arm\n"
            f"(verify checks a design, it does not make one; `idapbc design {path} --out designed.toml` synthesises "
            f"one for this geometry{'' if passed else ', or says why none exists'})\n")


def register(sub) -> None:
    from idapbc.core.registry import systems

    p = sub.add_parser("verify", help="verify an IDA-PBC design (matching equations, equilibrium)",
                       description=__doc__, formatter_class=HelpFormatter)
    p.add_argument("system", help=f"a registered system ({', '.join(systems())}) or a .toml model file")
    add_options(p, OPTIONS)
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import sys

    import sympy as sp

    from idapbc.core.fileio import json_default, safe_text
    from idapbc.model.sources import is_mjcf, is_model_file
    from idapbc.runs.scenario import Scenario

    scenario = Scenario.from_model_file(args.system) if is_model_file(args.system) else Scenario(args.system)
    from idapbc.core import cache

    name, _, design, sysdef = scenario.load_system()
    u_max = None if args.u_max is None else parse_u_max(args.u_max, design.system.m)
    if u_max is not None and args.no_vd_analysis:
        raise SimulationInputError("--u-max: the catch basin needs the global analysis of Vd; drop --no-vd-analysis")

    def build():
        if args.seed < 0:
            raise SimulationInputError(f"--seed: must be a non-negative integer, got {args.seed}")
        report = design.verify(samples=args.samples, seed=args.seed)
        single = design.system.m == 1
        from idapbc.core.symbolic import printable  # bounded: a dense 4x4 M gives a law of 120 000 operations

        law = {"u_es": printable(design.numeric(design.u_es)[0] if single else design.numeric(design.u_es)),
               "u_di": printable(design.numeric(design.u_di)[0] if single else design.numeric(design.u_di)),
               "latex": {k: printable(v, sp.latex) for k, v in
                         (("u_es", design.u_es), ("u_di", design.u_di), ("Vd", design.Vd))}}
        return report, design.constant_values(), dict(design.printed), law, design.values()

    # the numeric report and printed law are cached beside the design (same key parts + samples, seed)
    parts = {"system": name, "design_parameters": scenario.to_dict().get("design_parameters"),
             "sha256": sysdef["hash"], "samples": args.samples, "seed": args.seed}
    report, constants, printed, law, values = cache.cached("verify-result", parts, build)
    analysis = None
    if not args.no_vd_analysis:
        from idapbc.design.critical_points import analyse_vd

        starts = 1024 if args.starts is None else args.starts
        if not 1 <= starts <= 1_000_000:
            raise SimulationInputError(f"--starts: must be an integer in [1, 1000000], got {starts}")
        analysis = analyse_vd(design, parse_box(design, args.box, args.box_scale), starts=starts)
        report = qualify_local_minimum(report, analysis)
    catch = None if u_max is None else catch_basin_report(design, analysis, u_max)
    residuals = {c.name: {"symbolic": c.symbolic, "numeric_worst": c.numeric_worst, "worst_state": c.worst_state,
                          "passed": c.passed} for c in report.checks}
    if args.json:
        sys.stdout.write(json.dumps(
            {"system": name, "design": design.name, "passed": report.passed, "scenario": scenario.to_dict(),
             "samples": args.samples, "seed": args.seed, "constants": constants, "printed": printed,
             "parameters": values, "residuals": residuals, "checks": report.to_dict()["checks"],
             "control_law": law, "vd_analysis": None if analysis is None else analysis.to_dict(),
             "warnings": [] if analysis is None else list(analysis.warnings),
             "catch_basin": None if catch is None else catch.to_dict()}, allow_nan=False, default=json_default) + "\n")
        return 0 if report.passed else 1
    if is_mjcf(args.system):
        print(safe_text(mjcf_note(args.system, design, report.passed)))
    print(safe_text(report.format()))
    if analysis is not None:
        print("\nglobal analysis of Vd (eq. 5 asks only for a local minimum at q_e):")
        print(analysis.format())
    if catch is not None:
        print("\ncatch basin (the classical IDA-PBC law, eqs. 7-10, on the nominal plant without friction):")
        print(safe_text(catch.format()))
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
