"""``idapbc bench realaigym --robot pendubot``: run our entry on the RealAIGym benchmark.

The entry is the energy swing-up with the certified IDA-PBC catch
(:mod:`idapbc.runs.realaigym.entry`, docs/realaigym.md), simulated by the benchmark's reference
harness (NumPy, RK4 at 2 ms, 10 s).  ``--criteria nominal`` (default) runs the simulation v2
leaderboard's protocol and prints each criterion, the v2 score, success, and the time and state
of the handover to the catch; ``robustness`` runs the 722 runs of the robustness v2 families
(several minutes); ``all`` does both.  The first run computes the certified catch region (about
a minute and a half) and stores it in the artefact cache.  Examples::

    idapbc bench realaigym --robot pendubot
    idapbc bench realaigym --robot pendubot --criteria all --json

Exit status 0 whatever the score (read it from the output), 2 on bad input.
"""

from __future__ import annotations

from idapbc.cli.options import HelpFormatter, Option, add_options

BENCHMARKS = ("realaigym",)
CRITERIA = ("nominal", "robustness", "all")


def options() -> list[Option]:
    return [
        Option(("--robot",), None, "pendubot | acrobot (the acrobot is refused: no catch design yet)", "pendubot",
               {"choices": ("pendubot", "acrobot"), "default": "pendubot"}),
        Option(("--criteria",), None, "nominal (simulation v2) | robustness (robustness v2 families) | all",
               "nominal", {"choices": CRITERIA, "default": "nominal"}),
        Option(("--seed",), None, "seed of the robustness runs' noise and perturbations", 0, {"type": int, "default": 0}),
        Option(("--json",), None, "print one JSON object", None, {"action": "store_true", "default": False}),
    ]


def register(sub) -> None:
    p = sub.add_parser("bench", help="run our entry on a benchmark (RealAIGym)", description=__doc__,
                       formatter_class=HelpFormatter)
    p.add_argument("benchmark", choices=BENCHMARKS, help="the benchmark (realaigym)")
    add_options(p, options())
    p.set_defaults(func=run)


def _fmt_state(sw: dict) -> str:
    q, qd = sw["q"], sw["qd"]
    return (f"q = ({q[0]:+.4f}, {q[1]:+.4f}) rad, qd = ({qd[0]:+.4f}, {qd[1]:+.4f}) rad/s "
            f"(upright = 0), Hd = {sw['hd']:.5g}")


def run(args) -> int:
    import json
    import sys

    from idapbc.runs.realaigym import entry as E

    E.check_robot(args.robot)  # one-line refusal for the acrobot before any set-up
    out: dict = {"benchmark": "realaigym", "robot": args.robot}
    ent = E.PendubotEntry()
    _s, _d, _c, region, region_text = E.catch_parts()
    out["catch_region"] = {"c": region.c, "u_max": E.U_MAX}
    if args.criteria in ("nominal", "all"):
        out["nominal"] = E.run_nominal(args.robot, entry=ent).to_dict()
    if args.criteria in ("robustness", "all"):
        rob = E.run_robustness(args.robot, seed=args.seed, entry=ent)
        out["robustness"] = {"families": rob["families"], "score": rob.get("score"), "runs": rob["runs"],
                             "wall_s": rob["wall_s"]}
    if args.json:
        sys.stdout.write(json.dumps(out) + "\n")
        return 0
    print(f"RealAIGym {args.robot}: energy swing-up + IDA-PBC catch")
    print("  " + region_text.splitlines()[0])
    if "nominal" in out:
        n = out["nominal"]
        c = n["criteria"]
        print("simulation v2 (nominal):")
        for key, label, unit in (("swingup_time", "swing-up time", "s"), ("energy", "energy", "J"),
                                 ("max_torque", "max. torque", "N m"), ("integrated_torque", "integrated torque", "N m s"),
                                 ("torque_cost", "torque cost", "N^2 m^2 s"),
                                 ("torque_smoothness", "torque smoothness", "N m"),
                                 ("velocity_cost", "velocity cost", "rad^2/s")):
            print(f"  {label:18s} {c[key]:.6g} {unit}")
        print(f"  {'success':18s} {'yes' if n['success'] else 'no'}")
        print(f"  {'score (v2)':18s} {n['score_v2']:.4f}")
        sw = n["switch"]
        print(f"  {'handover':18s} " + ("none (the swing-up never entered the certified region)" if sw is None else
                                        f"t = {sw['t']:.3f} s, {_fmt_state(sw)}"))
        print(f"  {'final state':18s} {'within' if n['final_state_at_goal'] else 'outside'} the robustness "
              f"benchmark's goal tolerance; run {n['wall_s']:.2f} s")
    if "robustness" in out:
        r = out["robustness"]
        print(f"robustness v2 ({r['runs']} runs, {r['wall_s']:.0f} s):")
        for fam, v in r["families"].items():
            print(f"  {fam:18s} {100 * v:.1f} %")
        if r["score"] is not None:
            print(f"  {'score':18s} {r['score']:.3f}")
    return 0
