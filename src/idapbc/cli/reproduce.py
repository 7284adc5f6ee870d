"""``idapbc reproduce acrobot | disk-on-disk | zoo | estimation | all``: the paper's experiments and the zoo systems
(figures, metrics, report)."""

from __future__ import annotations

from .options import HelpFormatter, Option, add_options

OPTIONS = [
    Option(("--out",), "out", "output directory", "results", {"default": "results"}),
    Option(("--reading",), "reading", "reading of 'the unknown friction was fixed to r/2' (§6.2)", "plant-half",
           {"default": "plant-half", "choices": ["plant-half", "fixed-estimate"]}),
    Option(("--quick",), "quick", "smaller studies (for tests)", None, {"action": "store_true", "default": False}),
]


def register(sub) -> None:
    p = sub.add_parser("reproduce", help="reproduce the paper's experiments (figures, metrics, report)",
                       description=__doc__, formatter_class=HelpFormatter)
    p.add_argument("experiment", choices=["acrobot", "disk-on-disk", "zoo", "estimation", "all"],
                   help="which experiment (zoo: the issue-11 systems, one figure each; estimation: the issue-12 "
                   "estimators (DREM, gradient, concurrent); all: every experiment and the combined report)")
    add_options(p, OPTIONS)
    p.set_defaults(func=run)


def run(args) -> int:
    import os

    if args.experiment == "acrobot":
        from ..experiments import acrobot

        payload = acrobot.run(args.out, reading=args.reading, quick=args.quick)
    elif args.experiment == "disk-on-disk":
        from ..experiments import disk_on_disk

        payload = disk_on_disk.run(args.out, quick=args.quick)
    elif args.experiment == "zoo":
        from ..experiments import zoo

        payload = zoo.run(args.out, quick=args.quick)
    elif args.experiment == "estimation":
        from ..experiments import estimation

        res = estimation.run(args.out, quick=args.quick)
        print(f"wrote {os.path.join(args.out, 'estimation.md')}, metrics.json and figures ({res['elapsed_s']:.0f} s)")
        for c in res["claims"]:
            print(f"  {c['id']:<64} {c['verdict']}")
        return 0
    else:
        from ..experiments.report import claim_lines, run_all

        summary = run_all(args.out, quick=args.quick, reading=args.reading)
        print(f"wrote {os.path.join(args.out, 'report.md')} and report.html "
              f"({summary['metadata']['wall_time_s']} s)")
        print("\n".join(claim_lines(summary)))
        return 0
    print(f"wrote {os.path.join(args.out, 'report.md')}, metrics.json and figures "
          f"({payload['metadata']['wall_time_s']} s)")
    for c in payload["claims"]:
        print(f"  {c['id']:<42} {c['short']:<52} {c['verdict']}")
    return 0
