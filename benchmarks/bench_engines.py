#!/usr/bin/env python
"""The batch engines of ``simulate_batch`` on the same problem, interleaved in one process.

Problem (as benchmarks/bench_acrobot.py): zoo ``acrobot``, controller ``ida-pbc``, no friction,
q1(0) ~ U[-1, 1] (seed 0), q2 = p = 0, t in [0, 20], rtol 1e-8, atol 1e-10, 201 samples.
Every engine runs through the full ``simulate_batch`` call (integration, u, H, Hd at every
sample, statuses, NumPy arrays on the host): ``jax`` is ``jax.vmap`` of diffrax's
``diffeqsolve`` on the fused, folded field, sharded over the CPU devices; ``c`` is the
generated C engine (OpenMP over trajectories; ``c-simdW`` where the SIMD integrator runs).
The machine is shared, so each repeat times every engine back to back (interleaved, the order
rotating) and the figures of merit are the per-repeat ratios against the first engine named;
the medians over the repeats are reported with the load average before and after.

    python benchmarks/bench_engines.py [--n 2000] [--repeats 3] [--solver dopri5] [--engines jax,c]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import numpy as np

import idapbc

idapbc.configure()  # first: 64-bit floats, one CPU device per core
import jax  # noqa: E402

import idapbc.sim.batch as batch  # noqa: E402
from idapbc import Plant  # noqa: E402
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
    ap.add_argument("--solver", default="dopri5", choices=("tsit5", "dopri5"))
    ap.add_argument("--engines", default="jax,c", help="comma-separated simulate_batch engines (first: the reference)")
    args = ap.parse_args()
    engines = [e.strip() for e in args.engines.split(",") if e.strip()]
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

    first, out = {}, {}
    for engine in engines:
        t = time.perf_counter()
        out[engine] = run(engine)
        first[engine] = time.perf_counter() - t
    print("first call (compile + run): " + ", ".join(f"{e} {first[e]:.2f} s" for e in engines))
    print("engine labels: " + ", ".join(f"{e} -> {out[e].engine}" for e in engines))
    ref = out[engines[0]]
    for e in engines[1:]:
        b = out[e]
        n_diff = int(np.sum(ref.steps != b.steps))
        dy = float(np.nanmax(np.abs(ref.y - b.y)))
        print(f"agreement {e} vs {engines[0]}: {n_diff} of {args.n} step counts differ (by at most "
              f"{int(np.abs(ref.steps - b.steps).max())}; mean {ref.steps.mean():.1f} per trajectory), "
              f"max |dy| = {dy:.2e}, all success {bool(ref.success.all() and b.success.all())}")
    times: dict[str, list[float]] = {e: [] for e in engines}
    for r in range(args.repeats):
        k = r % len(engines)
        for engine in engines[k:] + engines[:k]:  # rotate the order
            t = time.perf_counter()
            run(engine)
            times[engine].append(time.perf_counter() - t)
        print(f"repeat {r + 1}: " + ", ".join(f"{e} {times[e][-1]:.3f} s" for e in engines) + f"  (load {loadavg()})")
    med = {e: statistics.median(v) for e, v in times.items()}
    print("median: " + ", ".join(f"{e} {med[e]:.3f} s = {args.n / med[e]:.0f} traj/s" for e in engines))
    for e in engines[1:]:
        ratios = [a / b for a, b in zip(times[engines[0]], times[e])]
        print(f"speed-up {e} over {engines[0]}: median {statistics.median(ratios):.2f} "
              f"(min {min(ratios):.2f}, max {max(ratios):.2f})")
    print(f"load average after: {loadavg()}")


if __name__ == "__main__":
    main()
