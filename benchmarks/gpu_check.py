#!/usr/bin/env python
"""GPU check of the JAX batch engine (run by gpu_check.sh; a few minutes on one GPU).

Every call names ``engine="jax"``: the default, ``auto``, runs the C engine on the host CPU
wherever a compiler is found, which is not what this script measures.

1. the devices JAX sees (a GPU is expected; on CPU the script still runs and says so);
2. agreement: simulate_batch on the GPU against simulate() for a few Acrobot samples
   (friction varying), worst difference of the sampled states, same step counts;
3. throughput of simulate_batch (dopri5, rtol 1e-8, 20 s, 201 samples, full outputs) and of
   its bare integration program (``jax.vmap`` of diffrax) for N = 1 000, 10 000, 100 000, 1 000 000 (best of 2, compilation
   separate), each checked against simulate() on its first, middle and last trajectory; a size
   that fails (e.g. out of GPU memory) is reported with its error and the next one still runs;
4. a failure is data: one diverging sample among succeeding ones.
Writes gpu_check.json next to the printed report when --out is given.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np


def best(fn, repeats=2):
    out, t_best = None, float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        t_best = min(t_best, time.perf_counter() - t)
    return t_best, out


def save(out, report) -> None:
    if out:
        os.makedirs(out, exist_ok=True)
        tmp = os.path.join(out, ".gpu_check.json.tmp")
        with open(tmp, "w") as fh:
            json.dump(report, fh, indent=2)
        os.replace(tmp, os.path.join(out, "gpu_check.json"))


def throughput(plant, ctrl, entry, fused, opts, xs) -> dict:
    """Time simulate_batch and its bare integration program on ``xs``; check three rows against simulate()."""
    n = len(xs)
    t = time.perf_counter()
    batch.simulate_batch(plant, ctrl, xs, 20.0, solver="dopri5", engine="jax")
    first = time.perf_counter() - t
    t_full, sol = best(lambda xs=xs: batch.simulate_batch(plant, ctrl, xs, 20.0, solver="dopri5", engine="jax"))
    rows = sorted({0, n // 2, n - 1})
    worst = 0.0
    for i in rows:
        ref = simulate(Plant.of(entry.model()), ctrl, xs[i], 20.0, solver="dopri5", engine="jax")
        worst = max(worst, float(np.nanmax(np.abs(ref.x - sol.y[i]))))
    succeeded = int(sol.success.sum())
    del sol
    devs = jax.local_devices()
    m = -(-n // len(devs)) * len(devs)
    prog, _ = batch._program(fused, opts, m, devs)
    ys = np.concatenate([xs, np.repeat(xs[-1:], m - n, 0)])
    nv = np.array([(n - k + len(devs) - 1) // len(devs) for k in range(len(devs))])
    jax.block_until_ready(prog(ys, np.zeros((m, 0)), np.float64(0), np.float64(20), nv))
    t_eng, _ = best(lambda prog=prog, ys=ys, m=m, nv=nv:
                    jax.block_until_ready(prog(ys, np.zeros((m, 0)), np.float64(0), np.float64(20), nv)))
    row = {"n": n, "first_call_s": first, "simulate_batch_s": t_full, "traj_per_s": n / t_full,
           "engine_s": t_eng, "engine_traj_per_s": n / t_eng, "rows_checked": rows, "worst_abs_diff": worst, "ok": succeeded}
    print(f"N = {n:7d}: simulate_batch {t_full:8.3f} s ({n / t_full:9.0f} traj/s), engine only {t_eng:8.3f} s "
          f"({n / t_eng:9.0f} traj/s), first call {first:.1f} s, {succeeded}/{n} succeeded; rows {rows} against simulate(): {worst:.2e}")
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="directory for gpu_check.json")
    ap.add_argument("--n", type=int, nargs="*", default=[1000, 10000, 100000, 1000000], help="batch sizes to time")
    ap.add_argument("--dry-run", action="store_true",
                    help="tiny sizes (N = 16), to check on a CPU that the script runs against this idapbc")
    a = ap.parse_args(argv)
    if a.dry_run:
        a.n = [16]
    global batch, jax, Plant, Status, simulate, zoo, make_controller, SolverOptions
    import idapbc

    idapbc.configure()  # 64-bit floats, one CPU device per core; before any other JAX use
    import jax

    import idapbc.sim.batch as batch
    from idapbc import Plant, Status, simulate
    from idapbc.control.controllers import make_controller
    from idapbc.runs import zoo
    from idapbc.sim.runner import SolverOptions
    report = {"devices": [str(d) for d in jax.devices()], "platform": jax.devices()[0].platform,
              "jax": jax.__version__}
    print("devices:", report["devices"])
    if report["platform"] == "cpu":
        print("warning: no GPU visible to JAX (install jax[cuda12]); the numbers below are CPU numbers")
    entry = zoo.get("acrobot")
    design = entry.design()
    ctrl = make_controller("ida-pbc", design)
    plant = Plant.of(entry.model())

    # 2. agreement with simulate()
    rng = np.random.default_rng(0)
    x0 = np.zeros((6, 4))
    x0[:, 0] = rng.uniform(-1, 1, 6)
    fr = np.linspace(0.0, 3.0, 6)
    b = batch.simulate_batch(plant, ctrl, x0, 20.0, param_values={"friction": fr}, solver="dopri5", engine="jax")
    worst, same_steps = 0.0, True
    for i in range(6):
        ref = simulate(Plant.of(entry.model(), friction=fr[i]), ctrl, x0[i], 20.0, solver="dopri5", engine="jax")
        worst = max(worst, float(np.nanmax(np.abs(ref.x - b.y[i]))))
        same_steps &= int(ref.steps) == int(b.steps[i])
    report["agreement"] = {"worst_abs_diff": worst, "same_step_counts": bool(same_steps)}
    print(f"agreement with simulate(): worst |x difference| {worst:.3e}, identical step counts: {same_steps}")

    # 4. failure is data
    xs = np.array([[0.5, 0, 0, 0], [0.5, 0, 30.0, 0], [0.2, 0, 0, 0]])
    d = batch.simulate_batch(plant, ctrl, xs, 10.0, divergence=50.0, engine="jax")
    ok = list(d.status) == [Status.SUCCESS, Status.DIVERGED, Status.SUCCESS]
    report["failure_is_data"] = bool(ok)
    print(f"diverging sample reported on its own: {ok} ({[s.label for s in d.status]})")

    # 3. throughput
    opts = SolverOptions("dopri5").validate()
    fused = batch.fused_loop(plant, ctrl, ())
    report["throughput"] = []
    failed = False
    for n in a.n:
        xs = np.zeros((n, 4))
        xs[:, 0] = rng.uniform(-1, 1, n)
        try:
            row = throughput(plant, ctrl, entry, fused, opts, xs)
        except Exception as exc:  # e.g. RESOURCE_EXHAUSTED at 10^6 trajectories: a finding, not a crash
            row = {"n": n, "error": f"{type(exc).__name__}: {str(exc).splitlines()[0][:300]}"}
            print(f"N = {n:6d}: failed: {row['error']}")
        report["throughput"].append(row)
        worst = max(worst, row.get("worst_abs_diff", 0.0))
        failed |= "error" in row
        save(a.out, report)  # after every size: a time-out keeps what was measured
    save(a.out, report)
    return 0 if (worst < 1e-8 and ok and not failed) else 1


if __name__ == "__main__":
    sys.exit(main())
