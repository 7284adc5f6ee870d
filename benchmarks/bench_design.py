#!/usr/bin/env python
"""Ablations behind the batch engine's design (benchmarks/README.md quotes this output).

Same problem as bench_acrobot.py (Acrobot, ida-pbc, q1 ~ U[-1, 1], 20 s, dopri5, rtol 1e-8,
atol 1e-10, 201 samples).  Each line is the bare integration program (no u/H/Hd), best of
``--repeats``, in trajectories per second, varying one design choice at a time:

* plain ``jax.vmap`` of diffrax (``engine="diffrax"``), 1 and all devices;
* the lane engine with the stages unrolled (XLA fuses each stage's sines into every consumer);
* the fused field with all parameters as arguments vs the non-varying ones folded;
* the ``lax.cond`` barrier around the transcendental leaves on/off;
* lanes per device, lane refill (lanes = all samples of a shard: no refill), devices 1 vs all.

    python benchmarks/bench_design.py [--n 4000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

import idapbc

idapbc.configure()  # 64-bit floats, one CPU device per core
import jax  # noqa: E402

import idapbc.sim._lanes as _lanes  # noqa: E402
import idapbc.sim.batch as batch  # noqa: E402
from idapbc import Plant  # noqa: E402
from idapbc.control.controllers import make_controller  # noqa: E402
from idapbc.runs import zoo  # noqa: E402
from idapbc.sim.runner import SolverOptions  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    entry = zoo.get("acrobot")
    design = entry.design()
    ctrl = make_controller("ida-pbc", design)
    plant = Plant.of(entry.model())
    opts = SolverOptions("dopri5", 1e-8, 1e-10, 200_000, 1e6, 201).validate()
    rng = np.random.default_rng(0)
    N = a.n
    x0 = np.zeros((N, 4))
    x0[:, 0] = rng.uniform(-1, 1, N)
    params = np.tile(plant.parameter_vector(), (N, 1))
    devs = jax.local_devices()
    tab = _lanes.tableau("dopri5")

    def timed(fn, n):
        jax.block_until_ready(fn())
        best = float("inf")
        for _ in range(a.repeats):
            t = time.perf_counter()
            jax.block_until_ready(fn())
            best = min(best, time.perf_counter() - t)
        return n / best

    def lane_rate(fused, P, lanes, ndev, barrier=True, unroll=False, n=N):
        d = devs[:ndev]
        per = -(-n // ndev)
        run = _lanes.lane_program(fused.columns, 4, P, tab, opts, min(lanes, per), 201, barrier=barrier)
        if unroll:
            run = _unrolled_program(fused.columns, P, tab, opts, min(lanes, per))
        if ndev > 1:
            from jax.sharding import Mesh
            from jax.sharding import PartitionSpec as PS
            mesh = Mesh(np.array(d), ("d",))
            run = jax.shard_map(run, mesh=mesh, in_specs=(PS("d"), PS("d"), PS(), PS(), PS("d")),
                                out_specs=(PS("d"), PS("d")), check_vma=False)
        fn = jax.jit(run)
        m = per * ndev
        ys = np.concatenate([x0[:n], np.repeat(x0[n - 1:n], m - n, 0)])
        ps = np.concatenate([params[:n], np.repeat(params[n - 1:n], m - n, 0)])[:, :P] if P else np.zeros((m, 0))
        nv = np.array([(n - k + ndev - 1) // ndev for k in range(ndev)])
        return timed(lambda: fn(ys, ps, np.float64(0), np.float64(20), nv), n)

    folded = batch.fused_loop(plant, ctrl, ())
    generic = batch.fused_loop(plant, ctrl, None)
    nd = len(devs)
    lines = []

    def add(label, rate):
        lines.append((label, rate))
        print(f"{label:72s} {rate:9.0f} traj/s", flush=True)

    print(f"N = {N}, {nd} device(s) {devs[0].platform}; bare integration programs, best of {a.repeats}")
    n_small = min(N, 1000)
    for k in (1, nd):
        prog, _ = batch._program(folded, opts, "diffrax", -(-n_small // k) * k, devs[:k], None)
        m = -(-n_small // k) * k
        ys = np.concatenate([x0[:n_small], np.repeat(x0[:1], m - n_small, 0)])
        ps = np.zeros((m, 0))  # every parameter folded, as in the lane rows
        add(f"jax.vmap(diffrax) on the fused field, N = {n_small}, {k} device(s)",
            timed(lambda prog=prog, ys=ys, ps=ps, k=k:
                  prog(ys, ps, np.float64(0), np.float64(20), np.ones(k, np.int64)), n_small))
    add(f"lanes, stages unrolled (no fori_loop), 256 lanes, N = {n_small}, 1 device",
        lane_rate(folded, 0, 256, 1, unroll=True, n=n_small))
    add("lanes, all 9 parameters as arguments, barrier, 256 lanes, 1 device", lane_rate(generic, 9, 256, 1))
    add("lanes, parameters folded, no barrier, 256 lanes, 1 device", lane_rate(folded, 0, 256, 1, barrier=False))
    for lanes in (16, 64, 256, 1024):
        add(f"lanes, parameters folded, barrier, {lanes} lanes, 1 device", lane_rate(folded, 0, lanes, 1))
    add("lanes, folded, barrier, lanes = N (no refill), 1 device", lane_rate(folded, 0, N, 1))
    if nd > 1:
        add(f"lanes, folded, barrier, 256 lanes per device, {nd} devices", lane_rate(folded, 0, 256, nd))
        add(f"lanes, folded, barrier, lanes = N/{nd} (no refill), {nd} devices", lane_rate(folded, 0, N, nd))
    add("lanes, 1 lane, one trajectory (no barrier)", lane_rate(folded, 0, 1, 1, barrier=False, n=1))
    return 0


def _unrolled_program(columns, P, tab, opts, W):
    """The lane program with its 6 stages written out (what a direct port looks like)."""
    import idapbc.sim._lanes as b

    orig = b.lax.fori_loop

    def unrolled(lo, hi, body, init):
        if (lo, hi) == (0, 6):
            c = init
            for i in range(6):
                c = body(i, c)
            return c
        return orig(lo, hi, body, init)

    run = b.lane_program(columns, 4, P, tab, opts, W, 201, barrier=False)

    def wrapped(*args):
        b.lax.fori_loop = unrolled
        try:
            return run(*args)
        finally:
            b.lax.fori_loop = orig

    return wrapped


if __name__ == "__main__":
    sys.exit(main())
