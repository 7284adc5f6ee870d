"""``idapbc simulate SYSTEM`` (or ``--scenario FILE``): simulate one closed loop."""

from __future__ import annotations

from .options import HelpFormatter, Option, add_options, scenario_from_args, system_options

OUTPUT_OPTIONS = [
    Option(("--out",), None, "directory for figures, trajectory.csv and solution.json", "no files"),
    Option(("--json",), None, "print one JSON object (status, t, x, u, Hd, ..., scenario)", None,
           {"action": "store_true", "default": False}),
    Option(("--plant",), None, "who steps the plant: model (the library's integrator) or mujoco (MuJoCo steps "
           "an MJCF system; the controller runs at --sample-period or the MuJoCo timestep)", "model",
           {"choices": ["model", "mujoco"], "default": "model"}),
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
    if getattr(args, "plant", "model") == "mujoco":
        return run_mujoco(args, realised)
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
    if args.json:
        out = sol.to_dict()
        out["scenario"] = scenario
        out["files"] = files
        sys.stdout.write(json.dumps(out, allow_nan=False, default=json_default) + "\n")
    else:
        print(f"{sol.system} / {sol.controller}: {sol.status.label} ({sol.message})")
        print(f"  final state {dict(zip(sol.columns, np.round(sol.x[-1], 6).tolist()))}")
        print(f"  storage {sol.Hd[0]:.6g} -> {sol.Hd[-1]:.6g}; {sol.steps} steps "
              f"({sol.options.solver}, rtol {sol.options.rtol:g}, atol {sol.options.atol:g})")
        for f in files:
            print(f"  wrote {f}")
    return 0 if sol.success else 3


def run_mujoco(args, realised) -> int:
    """``--plant mujoco``: MuJoCo steps the MJCF plant (:func:`idapbc.plants.mujoco.simulate_mujoco`)."""
    import json
    import sys

    import numpy as np

    from ..errors import SimulationInputError
    from ..fileio import json_default, jsonable
    from ..outcome import classify
    from ..results import input_metrics
    from ..scenario import file_hash, is_mjcf, load_mjcf_cached

    sc = realised.scenario
    if not is_mjcf(sc.system):
        raise SimulationInputError(f"system: --plant mujoco needs an MJCF (.xml) system, got {sc.system!r}")
    if sc.noise_std > 0 or sc.params or any(sc.friction or ()):
        raise SimulationInputError("--plant: the MuJoCo plant takes its values from the MJCF; drop --param, "
                                   "--friction and --noise-std")
    from ..plants.mujoco import simulate_mujoco

    mm = load_mjcf_cached(sc.system, file_hash(sc.system))
    ms = simulate_mujoco(mm, realised.controller, realised.x0, realised.t1, dt=sc.sample_period, xi0=realised.xi0)
    finite = bool(np.all(np.isfinite(ms.x)))
    status = "success" if finite and ms.t[-1] >= realised.t1 - ms.dt else "nonfinite"
    design = realised.controller.design
    out = classify(ms.t, ms.x, ms.Hd, design.q_e, design.system.angles, status=status, design=design)
    inputs = input_metrics(ms.t, ms.u, mm.plant.u_max if mm.plant.u_max else realised.plant.u_max)
    inputs["saturated_fraction"] = ms.saturated  # MuJoCo clamps ctrl itself: counted per period
    res = {"status": status, "plant": "mujoco", "system": realised.system_name,
           "controller": realised.controller.key, "columns": ms.columns, "t": ms.t, "x": ms.x, "u": ms.u,
           "u_commanded": ms.u_commanded, "H": ms.H, "Hd": ms.Hd, "inputs": inputs, "contacts": ms.contacts,
           "sample_period": ms.dt, "outcome": out.to_dict(), "scenario": sc.to_dict()}
    if args.json:
        sys.stdout.write(json.dumps(jsonable(res), allow_nan=False, default=json_default) + "\n")
    else:
        print(f"{res['system']} / {res['controller']} on MuJoCo: {status}, verdict {out.verdict} "
              f"(final error {out.final_error:.3g}); peak |u| {inputs['peak_abs_u']:.4g}; {ms.contacts} contact periods")
    return 0 if status == "success" else 3
