"""``idapbc simulate SYSTEM`` (or ``--scenario FILE``): simulate one closed loop."""

from __future__ import annotations

from .options import HelpFormatter, Option, add_options, scenario_from_args, system_options

OUTPUT_OPTIONS = [
    Option(("--out",), None, "directory for figures, trajectory.csv and solution.json", "no files"),
    Option(("--json",), None, "print one JSON object (status, t, x, u, Hd, ..., scenario)", None,
           {"action": "store_true", "default": False}),
]


def options() -> list[Option]:
    return system_options(sweep=False) + OUTPUT_OPTIONS


def register(sub) -> None:
    p = sub.add_parser("simulate", help="simulate a closed loop", description=__doc__, formatter_class=HelpFormatter)
    p.add_argument("system", nargs="?", default=None,
                   help="zoo name (acrobot, disk-on-disk) or a .toml model file (default: the --scenario's)")
    add_options(p, options())
    p.set_defaults(func=run)


def run(args) -> int:
    import json
    import os
    import sys

    import numpy as np

    from ..fileio import atomic_write_text, json_default

    realised = scenario_from_args(args).realise()
    sol = realised.simulate()
    scenario = realised.scenario.to_dict()
    files = []
    if args.out:
        from ..plotting import plot_solution

        os.makedirs(args.out, exist_ok=True)
        csv_path = os.path.join(args.out, "trajectory.csv")
        sol.to_csv(csv_path)
        files = [csv_path] + plot_solution(sol, args.out)
        atomic_write_text(os.path.join(args.out, "solution.json"),
                          json.dumps(dict(sol.to_dict(), scenario=scenario), allow_nan=False, default=json_default))
    estimation = realised.estimation_summary(sol)  # None without --estimator
    if args.json:
        out = sol.to_dict()
        out["scenario"] = scenario
        if estimation is not None:
            out["estimation"] = estimation
        out["files"] = files
        sys.stdout.write(json.dumps(out, allow_nan=False, default=json_default) + "\n")
    else:
        print(f"{sol.system} / {sol.controller}: {sol.status.label} ({sol.message})")
        print(f"  final state {dict(zip(sol.columns, np.round(sol.x[-1], 6).tolist()))}")
        print(f"  storage {sol.Hd[0]:.6g} -> {sol.Hd[-1]:.6g}; {sol.steps} steps "
              f"({sol.options.solver}, rtol {sol.options.rtol:g}, atol {sol.options.atol:g})")
        if estimation is not None:
            print(f"  {estimation['estimator']} ({estimation['mode']}) estimate of {', '.join(estimation['unknowns'])}: "
                  f"{estimation['estimate_initial']} -> {estimation['estimate_final']} (true {estimation.get('true')}); "
                  f"max |{estimation['excitation']}| {estimation['excitation_max_abs']:.3g}")
        for f in files:
            print(f"  wrote {f}")
    return 0 if sol.success else 3
