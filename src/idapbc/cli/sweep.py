"""``idapbc sweep SYSTEM``: Monte-Carlo / grid robustness sweeps (resumable, chunked).

Integrates many closed loops with sampled plant parameters and initial states; writes chunk
files, results.npz, summary.json and plots to --out.  Examples::

    idapbc sweep acrobot --controller ida-pbc --param friction=0:4 --n 2000 --out runs/friction
    idapbc sweep acrobot --x0-range q1=-3:3 --x0-range q2=-3:3 --grid --n 900 --out runs/basin
    idapbc sweep acrobot ... --out runs/friction --resume     # after an interruption
    idapbc sweep acrobot ... --scheduler local:2              # chunks as tasks on 2 Dask workers

--scheduler local:N starts an embedded Dask LocalCluster with N worker processes;
--scheduler tcp://HOST:PORT uses a running Dask scheduler (needs: pip install 'idapbc[dask]';
see docs/scale.md).  Results are bit-identical to the in-process default.

Exit status: 0 when the sweep finished (whatever the success rate), 2 on bad input or a
refused resume (``idapbc: error: ...``).
"""

from __future__ import annotations

from idapbc.cli.options import (
    HelpFormatter,
    add_options,
    c_engine,
    configure_jax,
    engine_option,
    sweep_options,
    system_options,
)
from idapbc.cli.scenario_args import scenario_from_args


def options():
    return system_options(sweep=True) + sweep_options() + [engine_option()]


def register(sub) -> None:
    from idapbc.core.registry import systems

    p = sub.add_parser("sweep", help="Monte-Carlo or grid robustness sweep (resumable, chunked)",
                       description=__doc__, formatter_class=HelpFormatter)
    p.add_argument("system", nargs="?", default=None,
                   help=f"a registered system ({', '.join(systems())}) or a .toml model file (default: the --scenario's)")
    add_options(p, options())
    p.add_argument("--scheduler", default=None, metavar="local:N|tcp://HOST:PORT",
                   help="run the chunks as Dask tasks: an embedded LocalCluster of N workers, or an existing "
                        "scheduler (default: in this process)")
    p.set_defaults(func=run)


def _ranges(args):
    from idapbc.runs.sweep_spec import parse_range

    params = tuple(parse_range(t, "params") for t in (args.param or []))
    x0_ranges = tuple(parse_range(t, "x0_ranges") for t in (args.x0_range or []))
    return params, x0_ranges


def _spec(args, scenario: dict, params, x0_ranges):
    from dataclasses import replace

    from idapbc.runs.sweep_spec import SweepSpec

    spec = SweepSpec(scenario, n=args.n if args.n is not None else 1000,
                     seed=args.seed if args.seed is not None else 0, grid=args.grid,
                     chunk_size=args.chunk_size if args.chunk_size is not None else 500, params=params,
                     x0_ranges=x0_ranges)
    tuning = {k: getattr(args, k) for k in ("tol", "band") if getattr(args, k) is not None}
    return replace(spec, **tuning) if tuning else spec


def build_spec(args):
    """(SweepSpec, SweepContext) from parsed arguments: the realised scenario plus ranges."""
    from idapbc.runs.sweep_spec import SweepContext

    realised = scenario_from_args(args, sweep=True).realise()
    params, x0_ranges = _ranges(args)
    return _spec(args, realised.scenario.to_dict(), params, x0_ranges), SweepContext.from_realised(realised)


def build_spec_c(args, engine: str):
    """``--engine c|auto``: ``((SweepSpec, SweepContext, compute), None)`` from the C engine's
    cached plan (no JAX, no SymPy when warm), or ``(None, reason)`` when JAX should run the sweep
    (:func:`idapbc.cli.options.c_engine`)."""
    from idapbc.runs import c_plan, c_sweep

    params, x0_ranges = _ranges(args)
    plan, why = c_engine(engine, lambda: c_plan.cli_plan(scenario_from_args(args, sweep=True),
                                                            varying=[r.name for r in params]))
    if plan is None:
        return None, why
    return (_spec(args, plan.scenario, params, x0_ranges), c_sweep.sweep_context(plan),
            c_sweep.ChunkEngine(plan)), None


def _fast_exit() -> None:
    """At interpreter exit, freeze the objects the sweep left (``gc.freeze``) so that the
    finalisation's garbage collections do not trace them: 0.1-0.2 s of a warm C sweep's
    process once matplotlib is loaded (measured: end of ``main`` to process exit).  Only
    cyclic garbage left at exit goes uncollected (the OS frees it; every file the sweep writes
    is closed by then).  Registered once; nothing changes before exit."""
    global _FAST_EXIT
    if not _FAST_EXIT:
        import atexit
        import gc

        atexit.register(gc.freeze)
        _FAST_EXIT = True


_FAST_EXIT = False


def run(args) -> int:
    import json
    import os
    import sys

    from idapbc.core.fileio import json_default, safe_text
    from idapbc.runs.scheduler import parse_scheduler

    scheduler = parse_scheduler(args.scheduler)  # a bad string fails before any heavy work
    engine = getattr(args, "engine", "jax")
    built = note = None
    if engine != "jax":
        built, note = build_spec_c(args, engine)  # with --scheduler the workers get the plan with each task
        if built is not None and not scheduler.distributed:  # a warm C sweep in process: no JAX, no Dask
            _fast_exit()
        if built is None:
            configure_jax(args)
    jax_cache = None
    if built is None and not args.no_cache:
        from idapbc.core._jax import enable_persistent_cache

        jax_cache = enable_persistent_cache()
    from idapbc.runs.sweep import run_sweep
    from idapbc.runs.sweep_report import format_summary

    spec, ctx, compute = built if built is not None else (*build_spec(args), None)
    summary = run_sweep(args.out, spec, ctx, resume=args.resume, progress=not args.no_progress,
                        plots=not args.no_plots,
                        scheduler=scheduler, jax_cache=jax_cache, compute=compute, engine_note=note)
    if args.json:
        sys.stdout.write(json.dumps(summary, allow_nan=False, default=json_default) + "\n")
    else:
        print(safe_text(format_summary(summary)))
        print(safe_text(f"  summary: {os.path.join(args.out, 'summary.json')}"))
    return 0
