#!/usr/bin/env python
"""The batch engine decision: lane engine vs ``jax.vmap`` of diffrax on the SAME fused, folded field.

Problem (as benchmarks/bench_acrobot.py): zoo ``acrobot``, controller ``ida-pbc``, no friction,
q1(0) ~ U[-1, 1] (seed 0), q2 = p = 0, t in [0, 20], rtol 1e-8, atol 1e-10, 201 samples.
Both engines run through ``simulate_batch`` (same fused field from ``idapbc.control.compile.fused_field``
with every plant parameter folded, same sharding over the CPU devices, same post-processing of
u, H, Hd), in one process.  The machine is shared, so each repeat times both engines back to
back (interleaved, the order alternating) and the figure of merit is the per-repeat ratio;
the medians over the repeats are reported with the load average before and after.

    python benchmarks/bench_engines.py [--n 2000] [--repeats 3] [--solver dopri5]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import jax  # noqa: E402
import numpy as np

import idapbc.sim.batch as batch  # noqa: E402  (first: one CPU device per core)
from idapbc import Plant
from idapbc.control.controllers import make_controller  # noqa: E402
from idapbc.runs import zoo  # noqa: E402

T1, RTOL, ATOL, SAMPLES = 20.0, 1e-8, 1e-10, 201


def loadavg() -> str:
    try:
        return " ".join(open("/proc/loadavg").read().split()[:3])
    except OSError:  # pragma: no cover
        return "n/a"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--solver", default="dopri5", choices=batch.LANE_SOLVERS)
    args = ap.parse_args()
    entry = zoo.get("acrobot")
    design = entry.design()
    plant = Plant.of(entry.model())
    ctrl = make_controller("ida-pbc", design)
    rng = np.random.default_rng(0)
    X0 = np.zeros((args.n, 4))
    X0[:, 0] = rng.uniform(-1.0, 1.0, args.n)
    devs = jax.local_devices()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"{len(devs)} JAX devices ({devs[0].platform}), jax {jax.__version__}")
    print(f"problem: acrobot/ida-pbc, N = {args.n}, t1 = {T1}, {args.solver}, rtol {RTOL}, atol {ATOL}, "
          f"{SAMPLES} samples; load average before: {loadavg()}")

    def run(engine):
        return batch.simulate_batch(plant, ctrl, X0, T1, solver=args.solver, rtol=RTOL, atol=ATOL,
                                    samples=SAMPLES, engine=engine)

    first = {}
    out = {}
    for engine in ("lanes", "diffrax"):
        t = time.perf_counter()
        out[engine] = run(engine)
        first[engine] = time.perf_counter() - t
    a, b = out["lanes"], out["diffrax"]
    same_steps = bool(np.array_equal(a.steps, b.steps))
    dy = float(np.nanmax(np.abs(a.y - b.y)))
    print(f"first call (compile + run): lanes {first['lanes']:.2f} s, diffrax {first['diffrax']:.2f} s")
    n_diff = int(np.sum(a.steps != b.steps))
    print(f"agreement: identical steps {same_steps} ({n_diff} of {args.n} differ, by at most "
          f"{int(np.abs(a.steps - b.steps).max())}; mean {a.steps.mean():.1f} per trajectory), "
          f"max |y_lanes - y_diffrax| = {dy:.2e}, all success {bool(a.success.all() and b.success.all())}")
    times = {"lanes": [], "diffrax": []}
    for r in range(args.repeats):
        order = ("lanes", "diffrax") if r % 2 == 0 else ("diffrax", "lanes")
        for engine in order:
            t = time.perf_counter()
            run(engine)
            times[engine].append(time.perf_counter() - t)
        print(f"repeat {r + 1}: lanes {times['lanes'][-1]:.3f} s, diffrax {times['diffrax'][-1]:.3f} s, "
              f"ratio {times['diffrax'][-1] / times['lanes'][-1]:.2f}  (load {loadavg()})")
    ratios = [d / la for d, la in zip(times["diffrax"], times["lanes"])]
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"median: lanes {med['lanes']:.3f} s = {args.n / med['lanes']:.0f} traj/s, diffrax vmap "
          f"{med['diffrax']:.3f} s = {args.n / med['diffrax']:.0f} traj/s; median ratio "
          f"{statistics.median(ratios):.2f} (min {min(ratios):.2f}, max {max(ratios):.2f})")
    print(f"load average after: {loadavg()}")


if __name__ == "__main__":
    main()
