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

The written model file adds a ``[design]`` table (explicit Md, Vd, and J2 and box where the
method has them) that ``idapbc verify`` certifies.
"""

from __future__ import annotations

from .options import HelpFormatter, Option, add_options

GAIN_NAMES = ("k_z", "kv")
ACOSTA_GAINS = ("kappa", "m0", "k_z", "kv")

OPTIONS = [
    Option(("--qe",), None, "target equilibrium q_e, comma-separated", "the origin"),
    Option(("--method",), None, "synthesis method: auto | constant-md | acosta2005 (Md(q))", "auto",
           {"choices": ("auto", "constant-md", "acosta2005"), "default": "auto"}),
    Option(("--ode",), None, "acosta2005: solve the kinetic-energy ODE symbolically (sp.dsolve), numerically "
           "(solve_ivp + polynomial fits; the design is then checked numerically, not proven), or auto: "
           "symbolic, numeric where SymPy finds no closed form", "auto",
           {"choices": ("auto", "symbolic", "numeric"), "default": "auto"}),
    Option(("--gain",), None, "override a default gain, NAME=VALUE (k_z, kv; acosta2005 also kappa, m0); "
           "repeatable", None,
           {"action": "append", "metavar": "NAME=VALUE"}),
    Option(("--out",), None, "write the model file with its [design] here", "print it"),
    Option(("--json",), None, "print one JSON object (roots, choices, gains, eigenvalues, the model file)", None,
           {"action": "store_true", "default": False}),
]


def register(sub) -> None:
    p = sub.add_parser("design", help="synthesise an IDA-PBC for a model file (constant Md or Md(q))",
                       description=__doc__, formatter_class=HelpFormatter)
    p.add_argument("model", help="a .toml model file with [system] and [parameters] (no [design])")
    add_options(p, OPTIONS)
    p.set_defaults(func=run)


def _toml_str(text: str) -> str:
    import json

    return json.dumps(text)  # a JSON string of printable text is a TOML basic string


def design_table(design, summary: dict) -> str:
    """The ``[design]`` table of a synthesised design, in the model-file format (docs/model-files.md)."""
    import sympy as sp

    md11 = design.Md[0, 0]
    coords = set(design.system.q)
    # constant Md: md11 is a root of the direction condition (a derived constant), else a free entry
    derived = not isinstance(md11, sp.Symbol) and not (md11.free_symbols & coords)
    Md = design.Md
    rows = [[("md11" if derived and (i, j) == (0, 0) else str(Md[i, j])) for j in range(Md.shape[1])]
            for i in range(Md.shape[0])]
    method = summary.get("method", "constant-md")
    where = "idapbc.design.acosta" if method == "acosta2005" else "idapbc.design.synthesis"
    lines = ["", f"# Synthesised by `idapbc design` ({method} method, {where}); see its JSON summary.",
             "[design]", f"name = {_toml_str(design.name)}",
             "Md = [" + ", ".join("[" + ", ".join(_toml_str(e) for e in r) + "]" for r in rows) + "]",
             f"Vd = {_toml_str(str(design.Vd))}", f"Kv = [[{_toml_str(str(design.Kv[0, 0]))}]]",
             "q_e = [" + ", ".join(repr(float(v)) for v in design.q_e) + "]"]
    if any(e != 0 for e in design.J2):
        lines.append("J2 = [" + ", ".join("[" + ", ".join(_toml_str(str(e)) for e in design.J2.row(i)) + "]"
                                         for i in range(design.J2.rows)) + "]")
    if getattr(design, "box", ()):
        lines.append("box = [" + ", ".join(f"[{lo!r}, {hi!r}]" for lo, hi in design.box) + "]"
                     "  # the design holds on this coordinate box")
    if derived:
        lines += ["", "[design.derived]", f"md11 = {_toml_str(str(md11))}"]
    if getattr(design, "tolerance", None) is not None:  # design.acosta_numeric.NumericDesign
        lines += ["", "# Md and Vd contain polynomial fits of numeric solutions: `idapbc verify` checks the matching",
                  "# equations on a grid (numeric, not a proof), at these parameter values only.",
                  "[design.numeric]", f"tolerance = {design.tolerance!r}",
                  f"note = {_toml_str('fits: ' + ', '.join(design.fits))}"]
    docs = {p.name: p.description for p in design.parameters}
    for p in design.parameters:
        lines += ["", f"[design.parameters.{p.name}]", f"value = {float(p.value)!r}",
                  f"description = {_toml_str(docs[p.name])}",
                  f"source = {_toml_str(summary['rules'].get(p.name, p.source))}"]
        if p.kind == "positive" or p.name in ("k_z", "kv"):
            lines.append('kind = "positive"')
    return "\n".join(lines) + "\n"


def _root_dicts(diags):
    return [{"md11": str(d.m1), "direction": [str(w) for w in d.direction], "kappa": str(d.kappa),
             "feasible": d.feasible, "free_entries": {str(k): v for k, v in d.choice.items()},
             "reason": d.reason} for d in diags]


def _constant_md(system, q_e, gains, summary, method):
    """The constant-Md design, or None with ``summary["constant_md"]`` saying why (``auto`` only)."""
    from ..design.synthesis import diagnose, synthesise, tune_kv
    from ..errors import DesignError, SimulationInputError

    try:
        diags = diagnose(system, q_e=q_e)
    except DesignError as exc:
        if method == "constant-md":
            raise
        summary["constant_md"] = {"feasible": False, "reason": str(exc)}
        return None
    summary["roots"] = _root_dicts(diags)
    if method == "auto" and not any(d.feasible for d in diags):
        from ..design.synthesis import _acrobot_hint

        reasons = "; ".join(f"root md11 = {d.m1}: {d.reason}" for d in diags)
        summary["constant_md"] = {"feasible": False,
                                  "reason": f"no feasible root: {reasons}{_acrobot_hint(system)}"}
        return None
    extra = sorted(set(gains) - set(GAIN_NAMES))
    if extra:
        raise SimulationInputError(f"--gain: {', '.join(extra)} are acosta2005 gains, but the constant-Md method "
                                   "was used; give --method acosta2005 to use them")
    design = synthesise(system, q_e=q_e, method="constant-md", k_z=gains.get("k_z"))
    kv = gains.get("kv")
    if kv is None:
        kv, _ = tune_kv(design)
    import dataclasses

    design = dataclasses.replace(design, parameters=tuple(
        dataclasses.replace(p, value=float(kv)) if p.name == "kv" else p for p in design.parameters))
    summary["rules"] = {
        "k_z": "user (--gain)" if "k_z" in gains else "default: twice the smallest k_z with Hess Vd(q_e) > 0",
        "k_lin": "fixed by grad Vd(q_e) = 0", "kv": "user (--gain)" if "kv" in gains else
        "default: maximises the decay rate of the linearised closed loop (log grid 0.01..1000)"}
    summary["chosen_root"] = next(i for i, d in enumerate(diags) if d.feasible)
    summary["md11"] = str(design.constant("md11"))
    summary["_diags"] = diags
    return design


def run(args) -> int:
    import json
    import sys
    import tomllib

    import numpy as np

    from ..design.acosta import acosta_design
    from ..design.synthesis import linearised_matrix
    from ..errors import DesignError, SimulationInputError
    from ..fileio import atomic_write_text, json_default
    from ..modelfile import load_model, loads_model
    from .options import assignments, floats

    bundle = load_model(args.model)
    with open(args.model, "rb") as fh:
        text = fh.read().decode("utf-8")
    if "design" in tomllib.loads(text):
        raise DesignError(f"{args.model}: already has a [design] table; give a model with only [system] and "
                          "[parameters] (and optionally [simulation]) to synthesise one")
    system = bundle.system
    q_e = floats(args.qe, "--qe") if args.qe else None
    gains = assignments(args.gain, "--gain")
    known = GAIN_NAMES if args.method == "constant-md" else ACOSTA_GAINS if args.method == "acosta2005" else \
        tuple(dict.fromkeys(GAIN_NAMES + ACOSTA_GAINS))
    for k in gains:
        if k not in known:
            raise SimulationInputError(f"--gain: unknown gain {k!r}; the synthesis's gains are {', '.join(known)}")
    summary: dict = {"model": args.model, "system": system.name, "method": args.method,
                     "method_requested": args.method}

    def fail(exc):
        if args.json:
            summary.pop("_diags", None)
            summary.update(feasible=False, reason=str(exc))
            sys.stdout.write(json.dumps(summary, default=json_default) + "\n")

    report = None
    try:
        design = None
        if args.method in ("auto", "constant-md"):
            design = _constant_md(system, q_e, gains, summary, args.method)
        if design is None:
            summary["method"] = "acosta2005"
            try:
                design, report = acosta_design(system, q_e=q_e, gains=gains, ode=args.ode)
            except DesignError as exc:
                if "constant_md" not in summary:
                    raise
                raise DesignError(f"no IDA-PBC for {system.name}: constant Md: {summary['constant_md']['reason']}; "
                                  f"Md(q) (acosta2005): {exc}") from None
            summary["rules"] = report.rules
            summary["acosta2005"] = report.as_dict()
        else:
            summary["method"] = "constant-md"
    except (DesignError, SimulationInputError) as exc:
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
        if args.out:
            print(f"wrote {args.out}", file=out)
        else:
            sys.stdout.write(model_text)
    return 0 if check.passed else 1
