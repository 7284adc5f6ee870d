#!/usr/bin/env python
"""The C engine's integration: SIMD across lanes (``c-simd8`` / ``c-simd4``) against the scalar
engine (``c``) and the hand-written reference benchmarks/dopri5_ref.c, back to back.

Problem (the reference's, benchmarks/bench_acrobot.py): zoo ``acrobot``, ``ida-pbc``, no
friction, DOPRI5, q1(0) ~ U[-1, 1] (seeded), q2 = p = 0, t in [0, 20], rtol 1e-8, atol 1e-10,
201 samples, N = 10 000 by default.  Integration only: ``CLoop.run`` in this process (samples,
final states, statuses; no u/H/Hd, metrics or files), the reference's own printed integration
time.  Each repeat runs every variant at 1 and 2 threads in turn; the best of ``--repeats`` is
reported with the load average before and after.

Also (``--friction``) the Tsit5 friction sweep problem of ``idapbc sweep acrobot --controller
ida-pbc --param friction=0:4 --n 2000 --engine c`` (friction a varying parameter: one value per
lane), and the variants that locate the limits (one thread, interleaved with the plain run): the
field evaluated twice per stage (its share of a step) and 2 samples instead of 201 (the dense
output's share).

    python benchmarks/bench_c_simd.py                  # the table (about 2 minutes)
    python benchmarks/bench_c_simd.py --n 2000 --repeats 2 --friction
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "src"))

from idapbc.native import toolchain  # noqa: E402
from idapbc.sim import engine_c  # noqa: E402
from idapbc.sim.solution import solver_options  # noqa: E402

T1, RTOL, ATOL, SAMPLES = 20.0, 1e-8, 1e-10, 201


def loadavg() -> float:
    try:
        return float(open("/proc/loadavg").read().split()[0])
    except OSError:  # pragma: no cover
        return float("nan")


def variants(loop) -> dict:
    """The loop as each variant this machine can run: ``c``, ``c-simd4``, ``c-simd8``."""
    out = {}
    for label in ("c", "c-simd4", "c-simd8"):
        v = engine_c.CLoop(**{k: val for k, val in loop.__dict__.items() if not k.startswith("_")})
        try:
            v.use(label)
        except engine_c.CEngineUnavailable as exc:
            print(f"  {label}: not on this machine ({exc})")
            continue
        out[label] = v
    return out


def time_run(loop, x0, prm, opts, threads, t1=T1):
    t = time.perf_counter()
    out = loop.run(x0, prm, 0.0, t1, opts, threads=threads)
    return time.perf_counter() - t, out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-reference", action="store_true", help="skip benchmarks/dopri5_ref.c")
    ap.add_argument("--friction", action="store_true", help="also the Tsit5 friction sweep problem (N = 2000)")
    args = ap.parse_args(argv)

    import idapbc
    from idapbc.runs.scenario import Scenario

    idapbc.configure(x64=True)
    r = Scenario(system="acrobot", controller="ida-pbc", t1=T1).realise()
    rng = np.random.default_rng(0)
    x0 = np.zeros((args.n, 4))
    x0[:, 0] = rng.uniform(-1.0, 1.0, args.n)
    opts = solver_options(0.0, T1, solver="dopri5", rtol=RTOL, atol=ATOL, max_steps=200_000, divergence=1e6,
                          samples=SAMPLES)
    loop = engine_c.generate(r.plant, r.controller, "dopri5")
    vs = variants(loop)
    exe = None
    if not args.no_reference:
        sys.path.insert(0, HERE)
        import bench_acrobot as ba

        states, exprs = ba.closed_loop(r.plant, r.controller)
        exe = ba.build_c(states, exprs)
    model = ""
    if os.path.exists("/proc/cpuinfo"):
        model = open("/proc/cpuinfo").read().split("model name")[1].split("\n")[0].strip(": \t")
    print(f"machine: {platform.machine()} {model}, {os.cpu_count()} CPUs; variants: {', '.join(vs)}")
    for v in vs.values():  # warm (pages, OpenMP pool)
        v.run(x0[:64], None, 0.0, T1, opts, threads=2)
    load0 = loadavg()
    best: dict = {}
    outs: dict = {}
    for _ in range(args.repeats):
        for threads in (1, 2):
            for label, v in vs.items():
                s, out = time_run(v, x0, None, opts, threads)
                best[(label, threads)] = min(best.get((label, threads), np.inf), s)
                outs[label] = out
            if exe:
                s, y_end, steps, status = ba.run_c(exe, x0, threads)
                best[("ref", threads)] = min(best.get(("ref", threads), np.inf), s)
                outs["ref"] = {"y_end": y_end, "steps": steps, "code": status}
    load1 = loadavg()
    print(f"\nacrobot / ida-pbc, DOPRI5, N = {args.n}, integration only, best of {args.repeats}; "
          f"load average {load0:.2f} -> {load1:.2f}")
    print("| variant | 1 thread [s] | 2 threads [s] | 2-thread speed-up | x scalar C (1 / 2 thr.) | "
          "x C reference (1 / 2 thr.) | max abs x(t1) - ref | steps = ref |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    names = list(vs) + (["ref"] if exe else [])
    for label in names:
        t1_, t2_ = best[(label, 1)], best[(label, 2)]
        sc = (best[("c", 1)] / t1_, best[("c", 2)] / t2_) if "c" in vs else (np.nan, np.nan)
        rf = (best[("ref", 1)] / t1_, best[("ref", 2)] / t2_) if exe else (np.nan, np.nan)
        if exe and label != "ref":
            d = np.abs(outs[label]["y_end"] - outs["ref"]["y_end"]).max()
            same = int(np.sum(outs[label]["steps"].astype(int) == outs["ref"]["steps"]))
            agree = f"{d:.1e} | {same}/{args.n}"
        else:
            agree = "- | -"
        print(f"| {label} | {t1_:.3f} | {t2_:.3f} | {t1_ / t2_:.2f} | {sc[0]:.2f} / {sc[1]:.2f} | "
              f"{rf[0]:.2f} / {rf[1]:.2f} | {agree} |")

    # --- where the time goes: the field alone, and the dense output's share
    print("\nlimits (1 thread, best of the repeats):")
    # the field's share of a step: the same library with the field evaluated twice per stage
    # (into a scratch array, then copied over: the same numbers, one more field per stage; a
    # compiler barrier between the two keeps GCC from merging the inlined scalar copies)
    few = solver_options(0.0, T1, solver="dopri5", rtol=RTOL, atol=ATOL, max_steps=200_000, divergence=1e6, samples=2)
    for label, v in vs.items():
        w = v.lanes
        twice = engine_c.CLoop(**{k: val for k, val in v.__dict__.items() if not k.startswith("_")})
        if w:
            call = "rhs_v((const double(*)[W])yi, (const double(*)[W])P, f1);"
            extra = (' __asm__ __volatile__("" : : "g"(yi) : "memory");'
                     " rhs_v((const double(*)[W])yi, (const double(*)[W])P, f1x); memcpy(f1, f1x, sizeof f1);")
            decl = "double dtv[W] __attribute__((aligned(64)));"
            assert call in v.simd_tail and decl in v.simd_tail
            twice.simd_tail = v.simd_tail.replace(call, call + extra).replace(decl, decl + " double f1x[DIM][W];")
            src, target = f"{twice.source}\n#define W {w}\n{twice.simd_tail}", toolchain._SIMD_TARGETS[w][0]
        else:
            call = "rhs(yi, prm, f1);"
            decl = "double y[DIM], y1[DIM],"
            assert call in v.source and decl in v.source
            extra = (' __asm__ __volatile__("" : : "g"(yi) : "memory");'
                     " rhs(yi, prm, f1x); memcpy(f1, f1x, sizeof f1);")
            twice.source = v.source.replace(call, call + extra).replace(
                decl, "double f1x[DIM]; " + decl)
            src, target = twice.source, ()
        twice._lib, twice._lanes = toolchain.load_library(src, target), w
        base = dbl = few_s = np.inf
        for _ in range(args.repeats):  # interleaved: the same load for the three
            base = min(base, time_run(v, x0, None, opts, 1)[0])
            s2, o2 = time_run(twice, x0, None, opts, 1)
            dbl = min(dbl, s2)
            few_s = min(few_s, time_run(v, x0, None, few, 1)[0])
        assert np.array_equal(o2["y_end"], outs[label]["y_end"])
        print(f"  {label}: {base:.3f} s; the field twice per stage {dbl:.3f} s (the field: about "
              f"{100 * (dbl - base) / base:.0f}% of the run); 2 samples instead of {SAMPLES}: {few_s:.3f} s "
              f"(the dense output and its stores: about {100 * (base - few_s) / base:.0f}%)")
    if args.friction:
        rf = Scenario(system="acrobot", controller="ida-pbc").realise()
        o = rf.options
        N = 2000
        fl = engine_c.generate(rf.plant, rf.controller, o.get("solver", "tsit5"), varying=("friction",))
        fv = variants(fl)
        xs = np.tile(np.concatenate([np.ravel(rf.x0), np.ravel(rf.xi0)]), (N, 1))
        prm = np.random.default_rng(0).uniform(0.0, 4.0, (N, 1))
        fo = solver_options(0.0, float(rf.t1), solver=o.get("solver", "tsit5"), rtol=o["rtol"], atol=o["atol"],
                            max_steps=o["max_steps"], divergence=o["divergence"], samples=o["samples"])
        fb: dict = {}
        fout: dict = {}
        l0 = loadavg()
        for _ in range(args.repeats):
            for threads in (1, 2):
                for label, v in fv.items():
                    s, out = time_run(v, xs, prm, fo, threads, float(rf.t1))
                    fb[(label, threads)] = min(fb.get((label, threads), np.inf), s)
                    fout[label] = out
        print(f"\nfriction sweep problem (Tsit5, t1 {rf.t1:g}, rtol {o['rtol']:g}, {o['samples']} samples, "
              f"friction ~ U[0, 4] per lane), N = {N}, best of {args.repeats}; load {l0:.2f} -> {loadavg():.2f}; "
              f"mean steps {fout['c']['steps'].mean():.0f}")
        print("| variant | 1 thread [s] | 2 threads [s] | x scalar C (1 / 2 thr.) | max abs x(t1) - scalar | "
              "steps = scalar |")
        print("| --- | ---: | ---: | ---: | ---: | ---: |")
        for label in fv:
            a, b = fb[(label, 1)], fb[(label, 2)]
            d = np.abs(fout[label]["y_end"] - fout["c"]["y_end"]).max()
            same = int(np.sum(fout[label]["steps"] == fout["c"]["steps"]))
            print(f"| {label} | {a:.3f} | {b:.3f} | {fb[('c', 1)] / a:.2f} / {fb[('c', 2)] / b:.2f} | {d:.1e} | "
                  f"{same}/{N} |")
    return 0


def _timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


if __name__ == "__main__":
    raise SystemExit(main())
