#!/usr/bin/env python
"""Wall time of every ``idapbc`` command, cold and warm, against a SciPy one-trajectory script.

Every command runs as its own process (imports, SymPy design, tracing, compilation, files).
``cold``: an empty ``IDAPBC_CACHE_DIR`` (the run fills the artefact and compilation caches);
``warm``: the same directory again.  The baseline is a generated stand-alone SciPy script that
integrates the same Acrobot closed loop (IDA-PBC, x0 = (pi, 0, 0, 0), 20 s, RK45, rtol 1e-8,
atol 1e-10, 201 samples; the right-hand side printed by SymPy as plain ``math`` code), imports
included; it is run in the same loop as the commands, so each ratio is taken under the same
load.  Phases of a warm ``simulate`` are timed in-process (``--phases``).

    python benchmarks/bench_commands.py [--repeats 2] [--sweep-n 2000] [--no-reproduce]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SRC = os.path.join(os.path.dirname(HERE), "src")

SIM = ["simulate", "acrobot", "--controller", "ida-pbc", "--x0", "3.141592653589793,0,0,0", "--t1", "20", "--json"]


def scipy_script(path: str) -> None:
    """Write the baseline: the closed loop's right-hand side as plain Python (no SymPy at run time)."""
    import sympy as sp

    import idapbc

    idapbc.configure()
    import idapbc.batch as batch
    from idapbc import Plant, zoo
    from idapbc.controllers import make_controller

    entry = zoo.get("acrobot")
    plant = Plant.of(entry.model())
    ctrl = make_controller("ida-pbc", entry.design())
    args, exprs = batch.closed_loop_expressions(plant, ctrl)
    dim = 2 * plant.system.n + ctrl.n_states
    values = dict(zip(plant.parameter_symbols, plant.parameter_vector()))
    exprs = [sp.sympify(e).xreplace({s: sp.Float(v) for s, v in values.items()}) for e in exprs]
    states = args[:dim]
    subs, red = sp.cse(exprs)
    body = [f"    {', '.join(str(s) for s in states)}, = y"]
    body += [f"    {a} = {sp.pycode(b, fully_qualified_modules=True)}" for a, b in subs]
    body += [f"    return [{', '.join(sp.pycode(e, fully_qualified_modules=True) for e in red)}]"]
    with open(path, "w") as fh:
        fh.write("import math\nimport numpy as np\nfrom scipy.integrate import solve_ivp\n\n\ndef rhs(t, y):\n"
                 + "\n".join(body) + "\n\n\nsol = solve_ivp(rhs, (0.0, 20.0), [math.pi, 0.0, 0.0, 0.0], "
                 "method='RK45', rtol=1e-8, atol=1e-10, t_eval=np.linspace(0.0, 20.0, 201))\n"
                 "print(sol.status, sol.nfev, sol.y[:, -1].tolist())\n")


def run(cmd, env) -> float:
    t = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if r.returncode not in (0,):
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr[-2000:]}")
    return dt


def loadavg() -> str:
    try:
        return open("/proc/loadavg").read().split()[0]
    except OSError:
        return "?"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--sweep-n", type=int, default=2000)
    ap.add_argument("--no-reproduce", action="store_true", help="skip 'reproduce all --quick' (minutes)")
    ap.add_argument("--json", default=None, help="also write the rows here")
    a = ap.parse_args(argv)
    work = tempfile.mkdtemp(prefix="idapbc-commands-")
    base_py = os.path.join(work, "scipy_one_trajectory.py")
    scipy_script(base_py)
    cli = [sys.executable, "-m", "idapbc.cli"]
    env0 = dict(os.environ, PYTHONPATH=os.pathsep.join([SRC, os.environ.get("PYTHONPATH", "")]))
    env0.pop("IDAPBC_NO_CACHE", None)
    commands = [("--help", ["--help"], False), ("--version", ["--version"], False),
                ("verify acrobot", ["verify", "acrobot", "--json"], True),
                ("simulate (issue 15 command)", SIM, True),
                (f"sweep --n {a.sweep_n}", ["sweep", "acrobot", "--controller", "ida-pbc", "--param", "friction=0:4",
                                            "--n", str(a.sweep_n), "--no-progress", "--out", "{out}"], True)]
    if not a.no_reproduce:
        commands.append(("reproduce all --quick", ["reproduce", "all", "--quick", "--out", "{out}"], True))
    rows = {name: {"cold": [], "warm": []} for name, _, _ in commands}
    baseline = []
    print(f"load average before: {loadavg()}")
    try:
        for k in range(a.repeats):
            env = dict(env0, IDAPBC_CACHE_DIR=os.path.join(work, f"cache{k}"))
            baseline.append(run([sys.executable, base_py], env))
            for name, args, cached in commands:
                for phase in ("cold", "warm") if cached else ("cold",):
                    out = os.path.join(work, f"out-{k}-{phase}-{len(rows[name][phase])}-{abs(hash(name))}")
                    rows[name][phase].append(run(cli + [x.replace("{out}", out) for x in args], env))
            baseline.append(run([sys.executable, base_py], env))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    b = min(baseline)
    print(f"load average after: {loadavg()}")
    print(f"SciPy one-trajectory script (imports included): best {b:.2f} s of {len(baseline)}")
    print("| command | cold [s] | warm [s] | warm / SciPy script |")
    print("| --- | ---: | ---: | ---: |")
    for name, r in rows.items():
        cold = min(r["cold"])
        warm = min(r["warm"]) if r["warm"] else cold
        print(f"| `idapbc {name}` | {cold:.2f} | {warm:.2f} | {warm / b:.1f}x |")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"baseline_s": baseline, "rows": rows}, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
