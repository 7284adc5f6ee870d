"""``idapbc export SYSTEM --controller C --lang c --out DIR``: write the controller as C99.

The files are :func:`idapbc.control.compiled_law.export_c`'s ``controller.h`` and ``controller.c``; their
comment carries the realised scenario (every default filled in) that produced the constants.
"""

from __future__ import annotations

from idapbc.cli.options import HelpFormatter, Option, add_options, controller_option, gain_options

OPTIONS = [
    controller_option(),
    *gain_options(),
    Option(("--lang",), None, "target language (only c: C99 with math.h)", "c", {"choices": ["c"], "default": "c"}),
    Option(("--out",), None, "output directory (created)", None, {"required": True}),
    Option(("--json",), None, "print the written paths and the scenario as one JSON object", None,
           {"action": "store_true", "default": False}),
]


def register(sub) -> None:
    from idapbc.core.registry import systems

    p = sub.add_parser("export", help="write a controller as C code", description=__doc__,
                       formatter_class=HelpFormatter)
    p.add_argument("system", help=f"a registered system ({', '.join(systems())}) or a .toml model file")
    add_options(p, OPTIONS)
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import sys

    from idapbc.cli.scenario_args import scenario_from_args
    from idapbc.control.compiled_law import export_c

    # the scenario options export does not offer keep their defaults
    for name in ("scenario", "friction", "joint_friction", "param", "x0", "xi0", "theta_hat0", "t1", "solver",
                 "rtol", "atol", "max_steps", "samples"):
        setattr(args, name, None)
    realised = scenario_from_args(args).realise()
    comment = realised.scenario.to_json(sort_keys=True)
    paths = export_c(realised.controller, args.out, scenario_comment=comment)
    if args.json:
        sys.stdout.write(json.dumps({"files": list(paths), "scenario": realised.scenario.to_dict()}) + "\n")
    else:
        for path in paths:
            print(f"wrote {path}")
    return 0
