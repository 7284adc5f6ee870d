#!/usr/bin/env python
"""Cold and warm start of ``idapbc sweep``: what the persistent compilation cache saves.

Runs the same sweep as separate processes (each one pays imports, the SymPy design and
controller, tracing and XLA compilation or a cache hit, the integration, the files):

* ``no cache``: ``--no-cache`` (every run compiles);
* ``cold``: an empty cache directory (``IDAPBC_CACHE_DIR``), which the run fills;
* ``warm``: the same directory again (compiled programs are loaded from disk).

    python benchmarks/bench_startup.py [--n 2000] [--repeats 2]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time


def run(args, env) -> float:
    t = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "idapbc.cli"] + args, env=env, capture_output=True, text=True)
    elapsed = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"sweep failed ({r.returncode}): {r.stderr[-2000:]}")
    return elapsed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args(argv)
    work = tempfile.mkdtemp(prefix="idapbc-startup-")
    base = ["sweep", "acrobot", "--controller", "ida-pbc", "--param", "friction=0:4", "--n", str(a.n),
            "--no-progress"]
    try:
        rows = {"no cache": [], "cold": [], "warm": []}
        for k in range(a.repeats):
            cache = os.path.join(work, f"cache{k}")
            env = dict(os.environ, IDAPBC_CACHE_DIR=cache)
            rows["no cache"].append(run(base + ["--out", os.path.join(work, f"n{k}"), "--no-cache"], env))
            rows["cold"].append(run(base + ["--out", os.path.join(work, f"c{k}")], env))
            rows["warm"].append(run(base + ["--out", os.path.join(work, f"w{k}")], env))
        # the share of a run that is not startup: the integration itself, timed in-process
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import idapbc.sim.batch"], check=True)
        imports = time.perf_counter() - t
        print(f"idapbc sweep acrobot --param friction=0:4 --n {a.n} (wall time of the whole process, best of "
              f"{a.repeats}):")
        for name, ts in rows.items():
            print(f"  {name:9s} {min(ts):6.2f} s   (runs: {', '.join(f'{x:.2f}' for x in ts)})")
        print(f"  (python -c 'import idapbc.sim.batch' alone: {imports:.2f} s)")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
