"""``idapbc design MODEL``: synthesise an IDA-PBC for a model file with only [system] and [parameters].

Methods (n = 2, one input):

* ``constant-md``: the constant-Md synthesis of :mod:`idapbc.design.synthesis`.  Every root of
  the direction conditions is reported with its feasibility (Md > 0; can Vd have a minimum at
  q_e?).  The first feasible root is used; if none is, the command exits 2 with the reasons.
  Default gains (override with ``--gain k_z=... --gain kv=...``): ``k_z`` is twice the smallest
  value for which Hess Vd(q_e) > 0; ``kv`` is the value of a log grid 0.01..1000 that maximises
  the decay rate min(-Re lambda) of the closed loop linearised at (q_e, 0).
* ``acosta2005``: Md(q_r) and J2(q, p) for M depending only on the unactuated coordinate q_r
  (Acosta, Ortega, Astolfi & Mahindrakar 2005; :mod:`idapbc.design.acosta`).  The free choice is
  the characteristic slope u = n_a/n_r = lambda M_rr/M_ra (lambda = -3 first, then others); the
  design holds on a declared coordinate box.  Gains kappa, m0, k_z, kv (``--gain``) default to the
  point of a grid that maximises the linearised decay rate.  ``--ode`` picks how the kinetic-energy
  ODE is solved: ``auto`` (default) tries ``sp.dsolve`` and SymPy's quadratures and falls back to
  the numeric path where they find no closed form (:mod:`idapbc.design.acosta_numeric`: solve_ivp,
  polynomial fits written into the file, a ``[design.numeric]`` table, residuals checked on a
  grid, "numeric, not a proof"); ``symbolic`` refuses instead; ``numeric`` skips dsolve.
* ``auto`` (default): constant-md when a root is feasible, else acosta2005; the JSON summary keeps
  the constant-Md diagnosis.

``--potential`` picks the family of Phi(z), the free part of Vd (constant-md only):

* ``quadratic`` (default): Phi = k_lin (z - z_e) + k_z (z - z_e)^2/2; gains k_z, kv.
* ``swing-up``: Phi = k_lin (z - z_e) + k0 cos(z - z_e) + ku (z - z_e)^2/2, the family of the
  paper's Acrobot Vd (§6.1, eq. 57; z scaled so that its coefficient of the unactuated coordinate
  is 1).  Gains k0, ku, kv: by default the curvature Phi''(z_e) = ku - k0 is twice its smallest
  admissible value (the rule of k_z), split as the paper's k0 : ku = -350 : 10; kv is tuned as
  for quadratic.  Override with ``--gain k0=... --gain ku=...``.

k_lin is fixed by grad Vd(q_e) = 0.  The defaults are those of
:func:`idapbc.design.synthesis.synthesise`: the same call gives the same design.

MODEL may be an MJCF file (.xml, needs MuJoCo): a two-link chain actuated at the elbow is
imported in the paper's Acrobot form (c1..c5 fitted, :func:`idapbc.model.plants.mujoco.as_acrobot`),
any other planar chain as imported; the written file is a TOML model file.

The written model file adds a ``[design]`` table (explicit Md, Vd, and J2 and box where the
method has them) that ``idapbc verify`` certifies, and, unless the model has one, a
``[simulation]`` table: x0 is q_e displaced on the first coordinate by the largest of 0.3, 0.2, 0.1,
0.05, 0.02, 0.01, 0.005 (rad or m), at rest, whose Vd(q0) is below the lowest other critical value
of Vd and its minimum on the box boundary (the Vd analysis of ``idapbc verify``): Hd, non-increasing,
then keeps the state near q_e; t1 is ten
time constants of the slowest mode of the closed loop linearised at (q_e, 0), rounded up to 5 s
(10 s at least, 1000 s at most).  A comment in the file says so.

When no method works, the command exits 2.  A single reason is one line; several (each root of
the constant-Md method, each method of ``auto``) are a headline and one reason per line, each the
method's own, the last saying what would make a design possible.
"""

from __future__ import annotations

from idapbc.cli.design_simulation import simulation_table
from idapbc.cli.design_toml import _mjcf_model, _toml_keys, design_table
from idapbc.cli.options import HelpFormatter, Option, add_options

GAIN_NAMES = ("k_z", "kv")
ACOSTA_GAINS = ("kappa", "m0", "k_z", "kv")
#: The Phi families and their gains (idapbc.design.synthesis.POTENTIALS; kept here so that --help
#: imports no SymPy).
POTENTIAL_GAINS = {"quadratic": ("k_z",), "swing-up": ("k0", "ku")}

OPTIONS = [
    Option(("--qe",), None, "target equilibrium q_e, comma-separated", "the origin"),
    Option(("--method",), None, "synthesis method: auto | constant-md | acosta2005 (Md(q))", "auto",
           {"choices": ("auto", "constant-md", "acosta2005"), "default": "auto"}),
    Option(("--ode",), None, "acosta2005: solve the kinetic-energy ODE symbolically (sp.dsolve), numerically "
           "(solve_ivp + polynomial fits; the design is then checked numerically, not proven), or auto: "
           "symbolic, numeric where SymPy finds no closed form", "auto",
           {"choices": ("auto", "symbolic", "numeric"), "default": "auto"}),
    Option(("--potential",), None, "family of Phi(z), the free part of Vd (constant-md): quadratic = k_lin (z - z_e) "
           "+ k_z (z - z_e)^2/2 (gains k_z, kv); swing-up = k_lin (z - z_e) + k0 cos(z - z_e) + ku (z - z_e)^2/2, "
           "the paper's Acrobot family (gains k0, ku, kv; default ku - k0 = twice its smallest admissible value, "
           "split as the paper's k0 : ku = -350 : 10)", "quadratic", {"default": "quadratic", "metavar": "FAMILY"}),
    Option(("--gain",), None, "override a default gain, NAME=VALUE (k_z, kv; swing-up k0, ku, kv; acosta2005 "
           "kappa, m0, k_z, kv); repeatable", None,
           {"action": "append", "metavar": "NAME=VALUE"}),
    Option(("--out",), None, "write the model file with its [design] here", "print it"),
    Option(("--json",), None, "print one JSON object (roots, choices, gains, eigenvalues, the model file)", None,
           {"action": "store_true", "default": False}),
]


def register(sub) -> None:
    p = sub.add_parser("design", help="synthesise an IDA-PBC for a model file (constant Md or Md(q))",
                       description=__doc__, formatter_class=HelpFormatter)
    p.add_argument("model", help="a .toml model file with [system] and [parameters] (no [design]), or an MJCF "
                   "(.xml) file")
    add_options(p, OPTIONS)
    p.set_defaults(func=run)


def _root_dicts(diags):
    return [{"md11": str(d.m1), "direction": [str(w) for w in d.direction], "kappa": str(d.kappa),
             "feasible": d.feasible, "free_entries": {str(k): v for k, v in d.choice.items()},
             "reason": d.reason} for d in diags]


def _constant_md(system, q_e, gains, summary, method, potential):
    """The constant-Md design, or None with ``summary["constant_md"]`` saying why (``auto``; for
    ``constant-md`` the DesignError is raised, and ``run`` prints the refusal, one reason per root
    when the roots were diagnosed)."""
    from idapbc.design.synthesis import diagnose, gain_rules, synthesise
    from idapbc.errors import DesignError, SimulationInputError

    try:
        diags = diagnose(system, q_e=q_e)
    except DesignError as exc:
        summary["constant_md"] = {"feasible": False, "reason": str(exc)}
        if method == "constant-md":
            raise
        return None
    summary["roots"] = _root_dicts(diags)
    summary["_diags"] = diags
    if not any(d.feasible for d in diags):
        from idapbc.design.synthesis import _acrobot_hint

        reasons = "; ".join(f"root md11 = {d.m1}: {d.reason}" for d in diags)
        summary["constant_md"] = {"feasible": False,
                                  "reason": f"no feasible root: {reasons}{_acrobot_hint(system)}"}
        if method == "auto":
            return None
        raise DesignError(f"no constant-Md IDA-PBC for {system.name}: {summary['constant_md']['reason']}")
    own = POTENTIAL_GAINS[potential] + ("kv",)
    extra = sorted(set(gains) - set(own))
    if extra:
        other = sorted(k for k in extra if any(k in g for f, g in POTENTIAL_GAINS.items() if f != potential))
        if other:
            raise SimulationInputError(f"--gain: {', '.join(other)}: gain(s) of another Phi family; with "
                                       f"--potential {potential} the gains are {', '.join(own)}")
        raise SimulationInputError(f"--gain: {', '.join(extra)} are acosta2005 gains, but the constant-Md method "
                                   "was used; give --method acosta2005 to use them")
    design = synthesise(system, q_e=q_e, method="constant-md", gains=gains, potential=potential)
    summary["rules"] = gain_rules(potential, gains)
    summary["chosen_root"] = next(i for i, d in enumerate(diags) if d.feasible)
    summary["md11"] = str(design.constant("md11"))
    return design


def _factor_line(system) -> tuple[str, str] | None:
    """(condition, what to try) for the Acrobot family (idapbc.design.synthesis._acrobot_hint), or None."""
    import numpy as np

    names = set(system.parameter_names)
    if not ({"c1", "c2", "c3", "c4", "c5"} <= names and list(system.G) == [0, 1]):
        return None
    v = system.values()
    r1, r2 = np.sqrt(v["c1"]), np.sqrt(v["c2"])
    a, b = r2 - r1, v["c4"] * r2 - v["c5"] * r1
    cond = (f"constant Md (Acrobot family) needs (sqrt c2 - sqrt c1)(c4 sqrt c2 - c5 sqrt c1) > 0; here the "
            f"factors are {a:.4g} and {b:.4g} (c1 = {v['c1']:.4g}, c2 = {v['c2']:.4g}, c4/c5 = "
            f"{v['c4'] / v['c5']:.4g}, sqrt(c1/c2) = {r1 / r2:.4g})")
    fix = ("try: an arm whose two factors have the same sign, i.e. c1 < c2 with c4/c5 > sqrt(c1/c2), or c1 > c2 "
           "with c4/c5 < sqrt(c1/c2) (more inertia or mass in the lower link); or write a [design] by hand "
           "(docs/model-files.md)")
    return cond, fix


def refusal_lines(system, q_e, summary: dict, acosta_reason: str | None) -> list[str]:
    """The refusal of ``idapbc design`` when no method gives a design: a headline, then one reason per
    line (each the method's own), the last line what would make a design possible."""
    qe = "(" + ", ".join(f"{v:g}" for v in (q_e if q_e is not None else (0.0,) * system.n)) + ")"
    tried = "neither constant Md nor Md(q) (acosta2005) gives one" if acosta_reason else \
        "the constant-Md method gives none"
    lines = [f"no IDA-PBC for {system.name} at q_e = {qe}: {tried}"]
    diags = summary.get("_diags")
    if diags:
        lines += [f"constant Md, root md11 = {d.m1}: {d.reason}" for d in diags]
    elif "constant_md" in summary:
        lines.append(f"constant Md: {summary['constant_md']['reason']}")
    factors = _factor_line(system) if diags else None
    if factors:
        lines.append(factors[0])
    if acosta_reason:
        lines.append(f"Md(q) (acosta2005): {acosta_reason}")
    text = " ".join(lines)
    if factors:
        lines.append(factors[1])
    elif "cannot be an equilibrium" in text:
        lines.append("try: a q_e with G_perp grad V(q_e) = 0 (--qe), where the unactuated force vanishes")
    else:
        lines.append("try: another q_e (--qe), or write a [design] table by hand (docs/model-files.md)")
    return lines


def _refuse(lines: list[str]) -> int:
    import sys

    from idapbc.core.fileio import safe_text

    print("idapbc: error: " + safe_text(lines[0]), file=sys.stderr)
    for line in lines[1:]:
        print("  " + safe_text(line), file=sys.stderr)
    return 2


def run(args) -> int:
    import json
    import sys

    import numpy as np

    from idapbc.cli.parsing import assignments, floats
    from idapbc.core.fileio import atomic_write_text, json_default
    from idapbc.design.acosta import acosta_design
    from idapbc.design.modelfile import load_model, loads_model
    from idapbc.design.synthesis import linearised_matrix
    from idapbc.errors import DesignError, SimulationInputError
    from idapbc.model.sources import file_hash, is_mjcf

    if args.potential not in POTENTIAL_GAINS:
        raise SimulationInputError(f"--potential: unknown family {args.potential!r}; the families are "
                                   f"{', '.join(POTENTIAL_GAINS)} (see 'idapbc design --help')")
    source = None
    if is_mjcf(args.model):
        file_hash(args.model)  # refuses a FIFO, a device or a directory before MuJoCo reads it
        text, source = _mjcf_model(args.model)
        bundle = loads_model(text, source=args.model)
    else:
        bundle = load_model(args.model)
        with open(args.model, "rb") as fh:
            text = fh.read().decode("utf-8")
        if "design" in _toml_keys(text):
            raise DesignError(f"{args.model}: already has a [design] table; give a model with only [system] and "
                              "[parameters] (and optionally [simulation]) to synthesise one")
    system = bundle.system
    q_e = floats(args.qe, "--qe") if args.qe else None
    gains = assignments(args.gain, "--gain")
    own = POTENTIAL_GAINS[args.potential] + ("kv",)
    known = own if args.method == "constant-md" else ACOSTA_GAINS if args.method == "acosta2005" else \
        tuple(dict.fromkeys(own + ACOSTA_GAINS))
    for k in gains:
        if k not in known:
            raise SimulationInputError(f"--gain: unknown gain {k!r}; the synthesis's gains are {', '.join(known)}"
                                       + ("" if args.potential == "swing-up" or k not in ("k0", "ku") else
                                          " (k0, ku are the gains of --potential swing-up)"))
    if args.method == "acosta2005" and args.potential != "quadratic":
        raise SimulationInputError(f"--potential {args.potential}: applies to the constant-Md method; acosta2005 "
                                   "builds its own quadratic Phi (drop --potential or give --method constant-md)")
    summary: dict = {"model": args.model, "system": system.name, "method": args.method,
                     "method_requested": args.method, "potential": args.potential}
    if source is not None:
        summary["mjcf"] = source

    def fail(exc, lines=None):
        if args.json:
            summary.pop("_diags", None)
            summary.update(feasible=False, reason=" ".join(lines) if lines else str(exc))
            if lines:
                summary["reasons"] = lines[1:]
            sys.stdout.write(json.dumps(summary, default=json_default) + "\n")

    report = None
    try:
        design = None
        if args.method in ("auto", "constant-md"):
            design = _constant_md(system, q_e, gains, summary, args.method, args.potential)
        if design is None:
            summary["method"] = "acosta2005"
            try:
                if args.potential != "quadratic":
                    raise DesignError(f"not tried: acosta2005 builds its own quadratic Phi, not the "
                                      f"{args.potential} family (drop --potential {args.potential} to try it)")
                design, report = acosta_design(system, q_e=q_e,
                                               gains={k: v for k, v in gains.items() if k in ACOSTA_GAINS},
                                               ode=args.ode)
            except DesignError as exc:
                if "constant_md" not in summary:
                    raise
                lines = refusal_lines(system, q_e, summary, str(exc))
                fail(exc, lines)
                return _refuse(lines)
            summary["rules"] = report.rules
            summary["acosta2005"] = report.as_dict()
        else:
            summary["method"] = "constant-md"
    except (DesignError, SimulationInputError) as exc:
        if isinstance(exc, DesignError) and summary.get("_diags") and args.method == "constant-md":
            # every root infeasible: one reason per root (a single reason stays one line)
            lines = refusal_lines(system, q_e, summary, None)
            fail(exc, lines)
            return _refuse(lines)
        fail(exc)
        raise
    diags = summary.pop("_diags", None)
    eig = np.linalg.eigvals(linearised_matrix(design))
    summary.update(
        feasible=True, q_e=list(design.q_e),
        Md=[[str(e) for e in row] for row in design.Md.tolist()], Vd=str(design.Vd),
        parameters=design.values(), constants=design.constant_values(),
        linearised_eigenvalues=[[float(e.real), float(e.imag)] for e in sorted(eig, key=lambda e: (e.real, e.imag))],
        decay_rate=float(-eig.real.max()))
    if report is not None:
        assert design.J2 is not None  # set by IDAPBCDesign.__post_init__
        summary.update(J2=str(design.J2[0, 1]), box=[list(b) for b in design.box])
    rules = summary["rules"]
    model_text = text.rstrip("\n") + "\n" + design_table(design, summary)
    if bundle.x0 is None and bundle.t1 is None and "simulation" not in _toml_keys(text):
        sim_text, summary["simulation"] = simulation_table(design, summary["decay_rate"])
        model_text += sim_text
    else:
        summary["simulation"] = {"x0": None if bundle.x0 is None else list(bundle.x0), "t1": bundle.t1,
                                 "x0_rule": "kept from the model file", "t1_rule": "kept from the model file"}
    check = loads_model(model_text, source=args.out or "<design>").design.verify(symbolic=False, samples=64)
    summary["numeric_check_passed"] = check.passed
    if args.out:
        atomic_write_text(args.out, model_text)
        summary["out"] = args.out
    if args.json:
        summary["model_file"] = model_text
        sys.stdout.write(json.dumps(summary, allow_nan=False, default=json_default) + "\n")
    else:
        out = sys.stdout if args.out else sys.stderr
        if source is not None:
            print(f"MJCF: {source}", file=out)
        if "constant_md" in summary:
            print(f"constant Md: infeasible: {summary['constant_md']['reason']}", file=out)
        for i, d in enumerate(diags or []):
            mark = "chosen" if i == summary["chosen_root"] else ("feasible" if d.feasible else "infeasible")
            print(f"root {i}: md11 = {d.m1} [{mark}]" + ("" if d.feasible else f": {d.reason}"), file=out)
        if report is not None:
            for a in report.attempts:
                print(f"acosta2005, lambda = {a.ratio}: {a.reason}", file=out)
            print(f"  N = {list(report.n)}, z = {report.z}; box {[list(b) for b in design.box]}", file=out)
        for k, v in design.values().items():
            print(f"  {k} = {v:.6g}" + (f"  ({rules[k]})" if k in rules else ""), file=out)
        print(f"  linearised decay rate {summary['decay_rate']:.4g} 1/s; numeric check "
              f"{'passed' if check.passed else 'FAILED'}", file=out)
        sim = summary["simulation"]
        print(f"  [simulation] {sim['x0_rule']}; {sim['t1_rule']}", file=out)
        if args.out:
            print(f"wrote {args.out}", file=out)
        else:
            sys.stdout.write(model_text)
    return 0 if check.passed else 1
