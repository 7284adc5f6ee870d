"""``idapbc design MODEL``: synthesise an IDA-PBC for a model file with only [system] and [parameters].

Method ``constant-md`` (``auto`` picks it; the only one implemented for general models): the
constant-Md synthesis of :mod:`idapbc.design.synthesis` (n = 2, m = 1).  Every root of the
direction conditions is reported with its feasibility (Md > 0; can Vd have a minimum at q_e?).
The first feasible root is used; if none is, the command exits 2 with the reasons.

Default gains (override with ``--gain k_z=... --gain kv=...``): ``k_z`` is twice the smallest value
for which Hess Vd(q_e) > 0; ``kv`` is the value of a log grid 0.01..1000 that maximises the decay
rate min(-Re lambda) of the closed loop linearised at (q_e, 0).  The written model file adds a
``[design]`` table (explicit Md and Vd) that ``idapbc verify`` certifies.
"""

from __future__ import annotations

from .options import HelpFormatter, Option, add_options

GAIN_NAMES = ("k_z", "kv")

OPTIONS = [
    Option(("--qe",), None, "target equilibrium q_e, comma-separated", "the origin"),
    Option(("--method",), None, "synthesis method: auto | constant-md | acosta2005 (not implemented)", "auto",
           {"choices": ("auto", "constant-md", "acosta2005"), "default": "auto"}),
    Option(("--gain",), None, "override a default gain, NAME=VALUE (k_z, kv); repeatable", None,
           {"action": "append", "metavar": "NAME=VALUE"}),
    Option(("--out",), None, "write the model file with its [design] here", "print it"),
    Option(("--json",), None, "print one JSON object (roots, choices, gains, eigenvalues, the model file)", None,
           {"action": "store_true", "default": False}),
]


def register(sub) -> None:
    p = sub.add_parser("design", help="synthesise an IDA-PBC for a model file (constant Md)",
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
    derived = not isinstance(md11, sp.Symbol)  # a root of the direction condition, else a free entry
    Md = design.Md
    rows = [[("md11" if derived and (i, j) == (0, 0) else str(Md[i, j])) for j in range(Md.shape[1])]
            for i in range(Md.shape[0])]
    lines = ["", "# Synthesised by `idapbc design` (constant-Md method, idapbc.design.synthesis); see its JSON summary.",
             "[design]", f"name = {_toml_str(design.name)}",
             "Md = [" + ", ".join("[" + ", ".join(_toml_str(e) for e in r) + "]" for r in rows) + "]",
             f"Vd = {_toml_str(str(design.Vd))}", 'Kv = [["kv"]]',
             "q_e = [" + ", ".join(repr(float(v)) for v in design.q_e) + "]"]
    if derived:
        lines += ["", "[design.derived]", f"md11 = {_toml_str(str(md11))}"]
    docs = {p.name: p.description for p in design.parameters}
    for p in design.parameters:
        lines += ["", f"[design.parameters.{p.name}]", f"value = {float(p.value)!r}",
                  f"description = {_toml_str(docs[p.name])}", f"source = {_toml_str(summary['rules'].get(p.name, p.source))}"]
        if p.name in ("k_z", "kv"):
            lines.append('kind = "positive"')
    return "\n".join(lines) + "\n"


def run(args) -> int:
    import dataclasses
    import json
    import sys
    import tomllib

    import numpy as np

    from ..design.synthesis import diagnose, linearised_matrix, synthesise, tune_kv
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
    for k in gains:
        if k not in GAIN_NAMES:
            raise SimulationInputError(f"--gain: unknown gain {k!r}; the synthesis's gains are {', '.join(GAIN_NAMES)}")
    method = "constant-md" if args.method == "auto" else args.method
    summary: dict = {"model": args.model, "system": system.name, "method": method, "method_requested": args.method}

    def root_dicts(diags):
        return [{"md11": str(d.m1), "direction": [str(w) for w in d.direction], "kappa": str(d.kappa),
                 "feasible": d.feasible, "free_entries": {str(k): v for k, v in d.choice.items()},
                 "reason": d.reason} for d in diags]

    try:
        if method == "acosta2005":
            synthesise(system, method=method)  # raises: not implemented
        diags = diagnose(system, q_e=q_e)
        summary["roots"] = root_dicts(diags)
        design = synthesise(system, q_e=q_e, method=method, k_z=gains.get("k_z"))
    except DesignError as exc:
        if args.json:
            summary.update(feasible=False, reason=str(exc))
            sys.stdout.write(json.dumps(summary, default=json_default) + "\n")
        raise
    rules = {"k_z": "user (--gain)" if "k_z" in gains else "default: twice the smallest k_z with Hess Vd(q_e) > 0",
             "k_lin": "fixed by grad Vd(q_e) = 0", "kv": "user (--gain)" if "kv" in gains else
             "default: maximises the decay rate of the linearised closed loop (log grid 0.01..1000)"}
    kv = gains.get("kv")
    if kv is None:
        kv, _ = tune_kv(design)
    elif not kv > 0:
        raise SimulationInputError(f"--gain: kv must be > 0, got {kv:g}")
    design = dataclasses.replace(design, parameters=tuple(
        dataclasses.replace(p, value=float(kv)) if p.name == "kv" else p for p in design.parameters))
    eig = np.linalg.eigvals(linearised_matrix(design))
    chosen = next(i for i, d in enumerate(diags) if d.feasible)
    summary.update(
        feasible=True, chosen_root=chosen, md11=str(design.constant("md11")), q_e=list(design.q_e),
        Md=[[str(e) for e in row] for row in design.Md.tolist()], Vd=str(design.Vd),
        parameters=design.values(), constants=design.constant_values(), rules=rules,
        linearised_eigenvalues=[[float(e.real), float(e.imag)] for e in sorted(eig, key=lambda e: (e.real, e.imag))],
        decay_rate=float(-eig.real.max()))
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
        report = sys.stdout if args.out else sys.stderr
        for i, d in enumerate(diags):
            mark = "chosen" if i == chosen else ("feasible" if d.feasible else "infeasible")
            print(f"root {i}: md11 = {d.m1} [{mark}]" + ("" if d.feasible else f": {d.reason}"), file=report)
        for k, v in design.values().items():
            print(f"  {k} = {v:.6g}" + (f"  ({rules[k]})" if k in rules else ""), file=report)
        print(f"  linearised decay rate {summary['decay_rate']:.4g} 1/s; numeric check "
              f"{'passed' if check.passed else 'FAILED'}", file=report)
        if args.out:
            print(f"wrote {args.out}", file=report)
        else:
            sys.stdout.write(model_text)
    return 0 if check.passed else 1
