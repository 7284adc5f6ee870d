#!/usr/bin/env python
"""Cold and warm ``idapbc simulate`` with the exported programs (idapbc.sim.exported) against the
traced path and the SciPy one-trajectory script, interleaved in one loop (best of ``--repeats``).

Rows: ``export`` (default JAX engine), ``traced`` (``IDAPBC_NO_EXPORT=1``, as before the
export), ``--engine c`` and, with ``--before SRC``, another checkout's ``src`` (e.g. the main
branch) on its own cache.  Cold: an empty ``IDAPBC_CACHE_DIR`` for every run; warm: the same
directory again.  Checks that the export's ``--json`` equals the traced path's.

    python benchmarks/bench_export.py [--repeats 3] [--before /path/to/other/src] [--no-cold]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SRC = os.path.join(os.path.dirname(HERE), "src")
sys.path.insert(0, HERE)

from bench_commands import SIM, scipy_script  # noqa: E402


def timed(cmd, env) -> tuple[float, str]:
    t = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr[-2000:]}")
    return dt, r.stdout


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--before", default=None, help="another checkout's src directory, timed alongside")
    ap.add_argument("--no-cold", action="store_true", help="warm rows only")
    a = ap.parse_args()
    work = tempfile.mkdtemp(prefix="idapbc-bench-export-")
    script = os.path.join(work, "scipy_one.py")
    scipy_script(script)
    cli = [sys.executable, "-m", "idapbc.cli"] + SIM
    base = {k: v for k, v in os.environ.items() if k not in ("IDAPBC_NO_EXPORT", "IDAPBC_NO_CACHE")}
    rows = {"scipy script": ([sys.executable, script], dict(base), None),
            "export": (cli, dict(base, PYTHONPATH=SRC), "export"),
            "traced (IDAPBC_NO_EXPORT=1)": (cli, dict(base, PYTHONPATH=SRC, IDAPBC_NO_EXPORT="1"), "traced"),
            "--engine c": (cli + ["--engine", "c"], dict(base, PYTHONPATH=SRC), "c")}
    if a.before:
        rows["before (" + a.before + ")"] = (cli, dict(base, PYTHONPATH=a.before), "before")
    warm_dirs = {tag: os.path.join(work, f"warm-{tag}") for _, _, tag in rows.values() if tag}
    best = {(n, w): float("inf") for n in rows for w in ("cold", "warm")}
    outs = {}
    try:
        for cmd, env, tag in rows.values():  # fill the warm caches
            if tag:
                timed(cmd, dict(env, IDAPBC_CACHE_DIR=warm_dirs[tag]))
        for _ in range(a.repeats):
            for name, (cmd, env, tag) in rows.items():
                if tag and not a.no_cold:
                    cold = tempfile.mkdtemp(dir=work)
                    dt, _ = timed(cmd, dict(env, IDAPBC_CACHE_DIR=cold))
                    best[name, "cold"] = min(best[name, "cold"], dt)
                    shutil.rmtree(cold, ignore_errors=True)
                dt, out = timed(cmd, dict(env, IDAPBC_CACHE_DIR=warm_dirs[tag]) if tag else env)
                best[name, "warm"] = min(best[name, "warm"], dt)
                outs[name] = out
        with open("/proc/loadavg") as fh:
            load = fh.read().split()[:3]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    ref = best["scipy script", "warm"]
    print(f"best of {a.repeats}, load average {' '.join(load)}")
    print("| command | cold | warm | warm / SciPy script |")
    print("|---|---|---|---|")
    for name, (_, _, tag) in rows.items():
        cold = f"{best[name, 'cold']:.2f} s" if tag and not a.no_cold else "-"
        print(f"| {name} | {cold} | {best[name, 'warm']:.2f} s | {best[name, 'warm'] / ref:.2f}x |")
    same = outs["export"] == outs["traced (IDAPBC_NO_EXPORT=1)"]
    print(f"export --json identical to the traced path: {same}")
    if not same:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
