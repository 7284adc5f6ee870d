"""``idapbc simulate SYSTEM`` (or ``--scenario FILE``): simulate one closed loop.

After the run the outcome verdict (converged, settled_elsewhere, diverging, oscillating,
not_settled, failed) and the certificate monitor (measured dH/dt against the claimed
dissipation, storage rise) are printed first (``outcome`` and ``certificate`` in --json;
definitions in docs/outcomes.md).

Exit status: 0 when the solver finished, whatever the verdict (read it from the output),
3 when the solver stopped early; with --strict, 4 when the verdict is not ``converged`` or
the certificate is violated.
"""

from __future__ import annotations

from idapbc.cli.options import (
    ENGINE_CHOICES,
    HelpFormatter,
    Option,
    add_options,
    c_engine,
    configure_jax,
    engine_option,
    system_options,
)
from idapbc.cli.scenario_args import scenario_from_args
from idapbc.errors import SimulationInputError

OUTPUT_OPTIONS = [
    Option(("--out",), None, "directory for figures, trajectory.csv and solution.json", "no files"),
    Option(("--json",), None, "print one JSON object (verdict first, then solver_status, outcome, certificate, "
           "t, x, u, storage, storage_name, ..., scenario, engine)", None, {"action": "store_true", "default": False}),
    Option(("--strict",), None, "exit with status 4 when the verdict is not 'converged' or the certificate "
           "is violated", None, {"action": "store_true", "default": False}),
    Option(("--plant",), None, "who steps the plant: model (the library's integrator) or mujoco (MuJoCo steps "
           "an MJCF system; the controller runs at --sample-period or the MuJoCo timestep)", "model",
           {"choices": ["model", "mujoco"], "default": "model"}),
]


def options() -> list[Option]:
    return system_options(sweep=False) + OUTPUT_OPTIONS + [engine_option(registered=True)]


def register(sub) -> None:
    from idapbc.core.registry import systems

    p = sub.add_parser("simulate", help="simulate a closed loop", description=__doc__, formatter_class=HelpFormatter)
    p.add_argument("system", nargs="?", default=None,
                   help=f"a registered system ({', '.join(systems())}) or a .toml model file "
                   "(default: the --scenario's)")
    add_options(p, options())
    p.set_defaults(func=run)


def run(args) -> int:
    scenario = scenario_from_args(args)
    engine = getattr(args, "engine", "jax")
    note = None
    if engine not in ENGINE_CHOICES:  # a registered engine: prepare, integrate, assemble, then the same summary
        return run_registered(args, scenario, engine)
    if engine != "jax":
        code, note = run_c(args, scenario, engine)
        if code is not None:
            return code
        configure_jax(args)  # the C engine does not apply (auto) or cannot build: JAX, as without --engine
    if getattr(args, "plant", "model") == "model":
        from idapbc.runs import jax_plan

        ran = jax_plan.run_cli(scenario)  # the exported programs (idapbc.sim.exported); warm: no tracing, no SymPy
        if ran is not None:
            plan, sol, summary = ran
            warn_at_rest_at_target(plan.scenario.get("x0"), plan.q_e)
            return emit(args, sol, summary, plan.scenario, lambda: jax_plan.realise(plan), None, engine=("jax", note))
    realised = scenario.realise()
    warn_at_rest_at_target(realised.x0, realised.controller.design.q_e)
    if getattr(args, "plant", "model") == "mujoco":
        return run_mujoco(args, realised)
    sol = realised.simulate(engine="jax")  # auto tried the C engine already (run_c); this path is JAX's
    from idapbc.analysis.summary import run_summary

    summary = run_summary(sol, realised.controller, realised.plant)
    return emit(args, sol, summary, realised.scenario.to_dict(), lambda: realised,
                realised.estimation_summary(sol), engine=("jax", note))  # estimation: None without --estimator


def run_registered(args, scenario, engine: str) -> int:
    """``--engine KEY`` of an engine registered with :func:`idapbc.register_engine`."""
    from idapbc.analysis.summary import run_summary

    if getattr(args, "plant", "model") != "model":
        raise SimulationInputError(f"--engine {engine}: a registered engine integrates the model; "
                                   "drop --plant or use --engine jax")
    configure_jax(args)
    realised = scenario.realise()
    warn_at_rest_at_target(realised.x0, realised.controller.design.q_e)
    sol = realised.simulate(engine=engine)
    summary = run_summary(sol, realised.controller, realised.plant)
    return emit(args, sol, summary, realised.scenario.to_dict(), lambda: realised,
                realised.estimation_summary(sol), engine=(sol.engine, None))


def warn_at_rest_at_target(x0, q_e) -> bool:
    """One line on stderr when the run starts at q_e with zero momentum: the closed loop is then at
    rest at its target from t = 0, and the run can only report "converged from t = 0".  Returns
    whether it warned."""
    import sys

    if x0 is None or q_e is None or len(x0) < 2 * len(q_e):
        return False
    n = len(q_e)
    if any(abs(float(x0[i]) - float(q_e[i])) > 1e-12 for i in range(n)) or any(float(v) != 0.0 for v in x0[n:2 * n]):
        return False
    hint = ",".join(f"{float(q_e[0]) + 0.3:g}" if i == 0 else f"{float(v):g}" for i, v in enumerate(x0))
    print(f"idapbc: warning: x0 is q_e with zero momentum: the loop starts at rest at its target and can only "
          f"report \"converged from t = 0\"; give --x0 to start elsewhere (e.g. --x0 {hint})", file=sys.stderr)
    return True


def run_c(args, scenario, engine: str) -> tuple[int | None, str | None]:
    """``--engine c|auto``: ``(exit status, None)`` of the run on the cached generated C (no JAX on
    a warm cache), or ``(None, reason)`` when JAX should run it instead (auto and unsupported, or no
    working C compiler: with a note; :func:`idapbc.cli.options.c_engine`)."""
    from idapbc.runs import c_plan
    from idapbc.sim import engine_c

    if getattr(args, "plant", "model") == "mujoco":
        if engine == "c":
            raise engine_c.CEngineUnsupported(f"plant: {engine_c._SUPPORTS}; use --engine jax")
        return None, "--plant mujoco: MuJoCo steps the plant"
    plan, why = c_engine(engine, lambda: c_plan.cli_plan(scenario))
    if plan is None:
        return None, why
    sol, summary = c_plan.run_plan(plan)
    warn_at_rest_at_target(plan.scenario.get("x0"), plan.q_e)
    return emit(args, sol, summary, plan.scenario, lambda: c_plan._realise(plan), None, engine=(plan.loop.engine_label, None)), \
        None


def emit(args, sol, summary, scenario: dict, realised, estimation, engine=("jax", None)) -> int:
    """Print (and with --out write) one run; the exit status.  ``realised()`` gives the realised
    scenario (only --out needs it: the figures' units and q_e); ``engine`` is ``(the engine that
    ran, why --engine c|auto fell back to JAX or None)``, recorded as ``engine`` (and
    ``engine_fallback``) in the JSON."""
    used, why = engine
    recorded = {"engine": used, **({"engine_fallback": why} if why else {})}
    import json
    import os
    import sys

    import numpy as np

    from idapbc.core.fileio import atomic_write_text, json_default, safe_text

    outcome, certificate = summary["outcome"], summary["certificate"]
    files = []
    if args.out:
        from idapbc.analysis.plotting import plot_solution

        _out_dir(args.out)
        csv_path = os.path.join(args.out, "trajectory.csv")
        sol.to_csv(csv_path)
        r = realised()
        files = [csv_path] + plot_solution(sol, args.out, system=r.plant.system, q_e=r.controller.design.q_e)
        atomic_write_text(os.path.join(args.out, "solution.json"),
                          json.dumps(dict(_verdict_first(sol.to_dict(), outcome), outcome=outcome, certificate=certificate,
                                          scenario=scenario, **recorded), allow_nan=False, default=json_default))
    if args.json:
        out = _verdict_first(sol.to_dict(), outcome)
        out["outcome"] = outcome
        out["certificate"] = certificate
        out["scenario"] = scenario
        out.update(recorded)
        if estimation is not None:
            from idapbc.control.estimation.summary import estimation_block

            out["estimation"] = estimation_block(estimation, sol.t)
        out["files"] = files
        sys.stdout.write(json.dumps(out, allow_nan=False, default=json_default) + "\n")
    else:
        print(safe_text(f"{sol.system} / {sol.controller}: {summary['text']}"))
        print(f"  solver: {sol.status.label} ({sol.message})")
        if certificate.get("certificate_holds") is False or certificate.get("certificate_holds") is None:
            print(f"  {'FLAG: ' if certificate.get('violated_from') is not None else ''}{certificate.get('message')}")
        for note in certificate.get("notes", []):
            print(safe_text(f"  note: {note}"))
        print(f"  final state {dict(zip(sol.columns, np.round(sol.x[-1], 6).tolist()))}")
        inputs = sol.input_metrics()
        if inputs.get("u_max") is not None:  # a torque-limited run: how hard the limit bit
            print(f"  input: peak |u| {inputs['peak_abs_u']:.4g} (limit {', '.join(f'{v:g}' for v in inputs['u_max'])}), "
                  f"RMS {inputs['rms_u']:.4g}; clipped at the limit in {100 * inputs['saturated_fraction']:.1f}% of "
                  "the samples")
        print(f"  storage {sol.storage_name} {sol.Hd[0]:.6g} -> {sol.Hd[-1]:.6g}; {sol.steps} steps "
              f"({sol.options.solver}, rtol {sol.options.rtol:g}, atol {sol.options.atol:g}; engine {used})")
        if estimation is not None:
            print(f"  {estimation['estimator']} ({estimation['mode']}) estimate of {', '.join(estimation['unknowns'])}: "
                  f"{estimation['estimate_initial']} -> {estimation['estimate_final']} (true {estimation.get('true')}); "
                  f"max |{estimation['excitation']}| {estimation['excitation_max_abs']:.3g}")
        for f in files:
            print(f"  wrote {f}")
    if not sol.success:
        return 3
    if args.strict and (summary["outcome"]["verdict"] != "converged" or certificate.get("certificate_holds") is False):
        return 4
    return 0


def _out_dir(path: str) -> None:
    """Create ``--out`` (or refuse it in one line: a file, a dangling symlink or a device in the way)."""
    import os

    from idapbc.errors import OutputError

    try:
        os.makedirs(path, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"--out: cannot use {path!r} as the output directory ({exc.strerror or exc})") from None
    if not os.path.isdir(path):
        raise OutputError(f"--out: {path!r} is not a directory")


def _verdict_first(d: dict, outcome: dict) -> dict:
    """The run's JSON with the controller's verdict as its first field and the solver's status
    (``Solution.to_dict()``'s ``status``: did the integration finish) renamed ``solver_status``."""
    return {"verdict": outcome["verdict"], "solver_status": d.pop("status"), **d}


def run_mujoco(args, realised) -> int:
    """``--plant mujoco``: MuJoCo steps the MJCF plant (:func:`idapbc.model.plants.mujoco_sim.simulate_mujoco`)."""
    import json
    import sys

    import numpy as np

    from idapbc.analysis.outcome import classify
    from idapbc.core.fileio import json_default, jsonable
    from idapbc.errors import SimulationInputError
    from idapbc.model.sources import file_hash, is_mjcf, load_mjcf_cached
    from idapbc.sim.results import input_metrics

    sc = realised.scenario
    if not is_mjcf(sc.system):
        raise SimulationInputError(f"system: --plant mujoco needs an MJCF (.xml) system, got {sc.system!r}")
    if sc.noise_std > 0 or sc.params or any(sc.friction or ()):
        raise SimulationInputError("--plant: the MuJoCo plant takes its values from the MJCF; drop --param, "
                                   "--friction and --noise-std")
    from idapbc.model.plants.mujoco_sim import simulate_mujoco

    mm = load_mjcf_cached(sc.system, file_hash(sc.system))
    if sc.u_max is not None:  # MuJoCo clamps the input itself: a limit it does not apply is refused, not recorded
        have = np.maximum(-mm.u_limits[:, 0], mm.u_limits[:, 1])  # MuJoCo's ctrlrange x gear
        want = np.broadcast_to(np.asarray(sc.u_max, float), have.shape)
        if not np.allclose(want, have):
            shown = ", ".join("none" if np.isinf(v) else f"{v:g}" for v in have)
            raise SimulationInputError(
                f"--u-max: MuJoCo applies the MJCF's actuator limits ({shown} N m, ctrlrange times gear), not "
                f"{', '.join(f'{v:g}' for v in want)}; drop --u-max, or set ctrlrange in the MJCF")
    ms = simulate_mujoco(mm, realised.controller, realised.x0, realised.t1, dt=sc.sample_period, xi0=realised.xi0)
    finite = bool(np.all(np.isfinite(ms.x)))
    status = "success" if finite and ms.t[-1] >= realised.t1 - ms.dt else "nonfinite"
    design = realised.controller.design
    out = classify(ms.t, ms.x, ms.Hd, design.q_e, design.system.angles, status=status, design=design)
    inputs = input_metrics(ms.t, ms.u, mm.plant.u_max if mm.plant.u_max else realised.plant.u_max)
    inputs["saturated_fraction"] = ms.saturated  # MuJoCo clamps ctrl itself: counted per period
    res = {"verdict": out.verdict, "solver_status": status, "plant": "mujoco", "system": realised.system_name,
           "controller": realised.controller.key, "columns": ms.columns, "t": ms.t, "x": ms.x, "u": ms.u,
           "u_commanded": ms.u_commanded, "H": ms.H, "Hd": ms.Hd, "inputs": inputs, "contacts": ms.contacts,
           "sample_period": ms.dt, "outcome": out.to_dict(), "scenario": sc.to_dict()}
    files = []
    if args.out:
        files = _write_mujoco_run(args.out, res)
    res["files"] = files
    if args.json:
        sys.stdout.write(json.dumps(jsonable(res), allow_nan=False, default=json_default) + "\n")
    else:
        print(f"{res['system']} / {res['controller']} on MuJoCo: {status}, verdict {out.verdict} "
              f"(final error {out.final_error:.3g}); peak |u| {inputs['peak_abs_u']:.4g} N m, saturated "
              f"{100 * inputs['saturated_fraction']:.1f}% of the periods; {ms.contacts} contact periods")
        for f in files:
            print(f"  wrote {f}")
    return 0 if status == "success" else 3


def _write_mujoco_run(out_dir: str, res: dict) -> list[str]:
    """``--out`` of a MuJoCo run: ``trajectory.csv`` (t, the state, the applied u) and ``solution.json``."""
    import json
    import os

    import numpy as np

    from idapbc.core.fileio import atomic_write_text, json_default, jsonable
    from idapbc.errors import OutputError

    _out_dir(out_dir)
    u = np.asarray(res["u"], float).reshape(len(res["t"]), -1)
    cols = ["t", *res["columns"], *(f"u{i + 1}" for i in range(u.shape[1]))]
    rows = np.column_stack([np.asarray(res["t"], float), np.asarray(res["x"], float), u])
    csv = ",".join(cols) + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n"
    paths = [os.path.join(out_dir, "trajectory.csv"), os.path.join(out_dir, "solution.json")]
    try:
        atomic_write_text(paths[0], csv)
        atomic_write_text(paths[1], json.dumps(jsonable(res), allow_nan=False, default=json_default))
    except OSError as exc:
        raise OutputError(f"--out: cannot write into {out_dir!r} ({exc.strerror or exc})") from None
    return paths
