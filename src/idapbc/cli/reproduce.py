"""``idapbc reproduce acrobot | disk-on-disk | zoo | estimation | all``: the paper's experiments, the zoo
systems and the estimators (figures, metrics, report).

``all`` (about 4 minutes on a 2-core machine) prints one line per finished stage with an estimate
of the time left, keeps the experiments an interrupted run into the same folder had completed, and
writes report.md and report.html.  ``--noise-levels`` adds the full estimation noise study: every
estimator setting under noise, and the estimate error against the noise level, the filter bandwidth
and the filter order over 8 seeds (about 20 more minutes on 2 cores).
"""

from __future__ import annotations

from idapbc.cli.options import HelpFormatter, Option, add_options

OPTIONS = [
    Option(("--out",), "out", "output directory", "results", {"default": "results"}),
    Option(("--reading",), "reading", "reading of 'the unknown friction was fixed to r/2' (§6.2)", "plant-half",
           {"default": "plant-half", "choices": ["plant-half", "fixed-estimate"]}),
    Option(("--quick",), "quick", "smaller studies (for tests)", None, {"action": "store_true", "default": False}),
    Option(("--noise-levels",), "noise_levels",
           "estimation and all: the full noise study: every estimator setting under noise, and the estimate error "
           "against the noise level, the filter bandwidth and the filter order over 8 seeds (about 20 more minutes "
           "on 2 cores)", None,
           {"action": "store_true", "default": False}),
    Option(("--no-resume",), "no_resume", "all: run every experiment again, even those an earlier run into --out "
           "completed", None, {"action": "store_true", "default": False}),
    Option(("--no-progress",), "no_progress", "no progress lines on stderr", None,
           {"action": "store_true", "default": False}),
    Option(("--jobs",), "jobs", "all: experiments run side by side in this many processes (default: 2 where two "
           "cores are available, else 1)", None, {"type": int, "default": None}),
]


def register(sub) -> None:
    p = sub.add_parser("reproduce", help="reproduce the paper's experiments (figures, metrics, report)",
                       description=__doc__, formatter_class=HelpFormatter)
    p.add_argument("experiment", choices=["acrobot", "disk-on-disk", "zoo", "estimation", "all"],
                   help="which experiment (zoo: seven systems beyond the paper's two, one figure each; estimation: "
                   "estimators whose estimate converges (DREM, gradient, concurrent learning); all: every experiment "
                   "and the combined report)")
    add_options(p, OPTIONS)
    p.set_defaults(func=run)


def _check_out(out: str) -> None:
    import os

    from idapbc.errors import OutputError

    if os.path.lexists(out) and not os.path.isdir(out):
        raise OutputError(f"--out {out} exists and is not a directory; give a folder for the figures and the report")


def run(args) -> int:
    import os

    from idapbc.experiments.common import Progress

    _check_out(args.out)
    if args.noise_levels and args.experiment not in ("estimation", "all"):
        from idapbc.errors import OptionError

        raise OptionError(f"--noise-levels applies to reproduce estimation and reproduce all, not {args.experiment}")
    if args.jobs is not None and (args.experiment != "all" or not 1 <= args.jobs <= 16):
        from idapbc.errors import OptionError

        raise OptionError("--jobs applies to reproduce all and takes 1 to 16 processes" if args.experiment == "all"
                          else f"--jobs applies to reproduce all, not {args.experiment}")
    if args.no_resume and args.experiment != "all":
        from idapbc.errors import OptionError

        raise OptionError("--no-resume applies to reproduce all (single experiments always run afresh)")
    show = not args.no_progress
    if args.experiment == "all":
        from idapbc.experiments.report import claim_lines, run_all

        summary = run_all(args.out, quick=args.quick, reading=args.reading, progress=show,
                          resume=not args.no_resume, noise_levels=args.noise_levels, jobs=args.jobs)
        print(f"wrote {os.path.join(args.out, 'report.md')} and report.html "
              f"({summary['metadata']['wall_time_s']} s)")
        print("\n".join(claim_lines(summary)))
        return 0
    if args.experiment == "acrobot":
        from idapbc.experiments import acrobot

        bar = Progress([("acrobot", 1.0)] * acrobot.STAGES, enabled=show)
        payload = acrobot.run(args.out, reading=args.reading, quick=args.quick, progress=bar)
    elif args.experiment == "disk-on-disk":
        from idapbc.experiments import disk_on_disk

        bar = Progress([("disk-on-disk", 1.0)] * disk_on_disk.STAGES, enabled=show)
        payload = disk_on_disk.run(args.out, quick=args.quick, progress=bar)
    elif args.experiment == "zoo":
        from idapbc.experiments import zoo

        bar = Progress([("zoo", 1.0)] * zoo.STAGES, enabled=show)
        payload = zoo.run(args.out, quick=args.quick, progress=bar)
    else:
        from idapbc.experiments import estimation

        bar = Progress([("estimation", 1.0)] * estimation.STAGES + [("estimation", 12.0)] * args.noise_levels,
                       enabled=show)
        res = estimation.run(args.out, quick=args.quick, noise_levels_study=args.noise_levels, progress=bar)
        print(f"wrote {os.path.join(args.out, 'estimation.md')}, metrics.json and figures ({res['elapsed_s']:.0f} s)")
        for c in res["claims"]:
            print(f"  {c['id']:<64} {c['verdict']}")
        return 0
    print(f"wrote {os.path.join(args.out, 'report.md')}, metrics.json and figures "
          f"({payload['metadata']['wall_time_s']} s)")
    for c in payload["claims"]:
        print(f"  {c['id']:<42} {c['short']:<52} {c['verdict']}")
    return 0
