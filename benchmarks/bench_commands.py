#!/usr/bin/env python
"""Wall time of every ``idapbc`` command, cold and warm, against a SciPy one-trajectory script.

Every command runs as its own process (imports, SymPy design, tracing, compilation, files).
``cold``: an empty ``IDAPBC_CACHE_DIR`` (the run fills the artefact and compilation caches);
``warm``: the same directory again.  The baseline is a generated stand-alone SciPy script that
integrates the same Acrobot closed loop (IDA-PBC, x0 = (pi, 0, 0, 0), 20 s, RK45, rtol 1e-8,
atol 1e-10, 201 samples; the right-hand side printed by SymPy as plain ``math`` code), imports
included; it is run in the same loop as the commands, so each ratio is taken under the same
load.  The same script run with ``K`` integrates K trajectories and prints the time per
trajectory without imports (the "SciPy per trajectory" of the sweep target), once with that
``math`` right-hand side and once with a NumPy one (``numpy`` functions, an array returned, as
``sympy.lambdify`` gives: the issue's stated baseline, and the slower of the two).  ``simulate`` and
``sweep`` are also run with ``--engine c`` (idapbc.sim.engine_c).  ``--scale N ...`` adds warm
``sweep --engine c`` runs of the C reference's problem (DOPRI5, q1(0) ~ U[-1, 1], no friction)
against benchmarks/dopri5_ref.c on the sweep's own initial states, 2 threads, in the same loop.

    python benchmarks/bench_commands.py [--repeats 2] [--sweep-n 2000] [--no-reproduce] [--scale 10000 100000]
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
    from sympy.printing.numpy import NumPyPrinter

    import idapbc

    idapbc.configure()
    import idapbc.sim.batch as batch
    from idapbc import Plant
    from idapbc.control.controllers import make_controller
    from idapbc.runs import zoo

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
    # the baseline: "a NumPy right-hand side" (numpy functions, an array returned), as lambdify gives
    npp = NumPyPrinter({"fully_qualified_modules": True})
    body_np = [f"    {', '.join(str(s) for s in states)}, = y"]
    body_np += [f"    {a} = {npp.doprint(b)}" for a, b in subs]
    body_np += [f"    return numpy.array([{', '.join(npp.doprint(e) for e in red)}])"]
    with open(path, "w") as fh:
        fh.write("import math\nimport numpy\nimport numpy as np\nfrom scipy.integrate import solve_ivp\n\n\ndef rhs(t, y):\n"
                 + "\n".join(body) + "\n\n\ndef rhs_np(t, y):\n" + "\n".join(body_np)
                 + "\n\n\nsol = solve_ivp(rhs, (0.0, 20.0), [math.pi, 0.0, 0.0, 0.0], "
                 "method='RK45', rtol=1e-8, atol=1e-10, t_eval=np.linspace(0.0, 20.0, 201))\n"
                 "print(sol.status, sol.nfev, sol.y[:, -1].tolist())\n"
                 "if len(__import__('sys').argv) > 1:  # K more trajectories, q1(0) ~ U[-1, 1]: time per trajectory\n"
                 "    import time\n"
                 "    K = int(__import__('sys').argv[1])\n"
                 "    q1 = np.random.default_rng(0).uniform(-1, 1, K)\n"
                 "    t0 = time.perf_counter()\n"
                 "    for q in q1:\n"
                 "        solve_ivp(rhs, (0.0, 20.0), [q, 0.0, 0.0, 0.0], method='RK45', rtol=1e-8, atol=1e-10,\n"
                 "                  t_eval=np.linspace(0.0, 20.0, 201))\n"
                 "    print('per_trajectory_s', (time.perf_counter() - t0) / K)\n"
                 "    t0 = time.perf_counter()\n"
                 "    for q in q1:\n"
                 "        solve_ivp(rhs_np, (0.0, 20.0), [q, 0.0, 0.0, 0.0], method='RK45', rtol=1e-8, atol=1e-10,\n"
                 "                  t_eval=np.linspace(0.0, 20.0, 201))\n"
                 "    print('per_trajectory_numpy_s', (time.perf_counter() - t0) / K)\n")


def run(cmd, env, want_stdout: bool = False):
    t = time.perf_counter()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if r.returncode not in (0,):
        raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr[-2000:]}")
    return (dt, r.stdout) if want_stdout else dt


def build_reference(work: str) -> str:
    """benchmarks/dopri5_ref.c with the Acrobot IDA-PBC right-hand side (as bench_acrobot.py builds it)."""
    sys.path.insert(0, HERE)
    import bench_acrobot as ba  # configures JAX in this (driver) process only

    entry = ba.zoo.get("acrobot")
    plant = ba.Plant.of(entry.model())
    states, exprs = ba.closed_loop(plant, ba.make_controller("ida-pbc", entry.design()))
    return ba.build_c(states, exprs)


def reference(exe: str, x0s, work: str) -> tuple[float, float]:
    """(integration seconds printed by the reference, whole-process wall seconds), 2 threads."""
    import numpy as np

    x0_path, out_path = os.path.join(work, "x0.bin"), os.path.join(work, "out.bin")
    np.ascontiguousarray(x0s, dtype=np.float64).tofile(x0_path)
    t = time.perf_counter()
    r = subprocess.run([exe, x0_path, str(len(x0s)), "1e-08", "1e-10", "20.0", "201", "2", out_path], check=True,
                       capture_output=True, text=True)
    return float(r.stdout.split()[0].split("=")[1]), time.perf_counter() - t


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
    ap.add_argument("--scipy-k", type=int, default=10, help="trajectories for the SciPy per-trajectory time")
    ap.add_argument("--scale", type=int, nargs="*", default=[], help="sweep sizes against the C reference")
    ap.add_argument("--only-c", action="store_true", help="only the --engine c rows (and the baseline)")
    ap.add_argument("--src", default=SRC, help="the idapbc source tree the commands run (default: this checkout's; "
                    "another tree, e.g. a `git archive` of an older commit, gives a before/after in the same way)")
    a = ap.parse_args(argv)
    work = tempfile.mkdtemp(prefix="idapbc-commands-")
    base_py = os.path.join(work, "scipy_one_trajectory.py")
    scipy_script(base_py)
    cli = [sys.executable, "-m", "idapbc.cli"]
    env0 = dict(os.environ, PYTHONPATH=os.pathsep.join([os.path.abspath(a.src), os.environ.get("PYTHONPATH", "")]))
    print(f"idapbc source: {os.path.abspath(a.src)}")
    env0.pop("IDAPBC_NO_CACHE", None)
    sweep = ["sweep", "acrobot", "--controller", "ida-pbc", "--param", "friction=0:4", "--n", str(a.sweep_n),
             "--no-progress", "--out", "{out}"]
    commands = [("--help", ["--help"], False), ("--version", ["--version"], False),
                ("verify acrobot", ["verify", "acrobot", "--json"], True),
                ("simulate (issue 15 command)", SIM, True),
                (f"sweep --n {a.sweep_n}", sweep, True)]
    if a.only_c:
        commands = [("--help", ["--help"], False)]
    commands += [("simulate (issue 15 command) --engine c", SIM + ["--engine", "c"], True),
                 (f"sweep --n {a.sweep_n} --engine c", sweep + ["--engine", "c"], True),
                 (f"sweep --n {a.sweep_n} --engine c --no-plots", sweep + ["--engine", "c", "--no-plots"], True)]
    scale_args = ["sweep", "acrobot", "--controller", "ida-pbc", "--solver", "dopri5", "--x0-range", "q1=-1:1",
                  "--t1", "20", "--no-progress", "--engine", "c", "--chunk-size", "5000"]
    for n in a.scale:
        commands.append((f"sweep --n {n} --engine c (C reference's problem)", scale_args + ["--n", str(n), "--out",
                                                                                          "{out}"], True))
    ref_exe = build_reference(work) if a.scale else None
    ref_rows: dict = {}
    scipy_per: list = []
    scipy_np: list = []
    if not a.no_reproduce and not a.only_c:
        commands.append(("reproduce all --quick", ["reproduce", "all", "--quick", "--out", "{out}"], True))
    rows = {name: {"cold": [], "warm": []} for name, _, _ in commands}
    baseline = []
    print(f"load average before: {loadavg()}")
    try:
        for k in range(a.repeats):
            env = dict(env0, IDAPBC_CACHE_DIR=os.path.join(work, f"cache{k}"))
            baseline.append(run([sys.executable, base_py], env))
            _, text = run([sys.executable, base_py, str(a.scipy_k)], env, want_stdout=True)
            scipy_per.append(float(text.split("per_trajectory_s")[1].split()[0]))
            scipy_np.append(float(text.split("per_trajectory_numpy_s")[1].split()[0]))
            for name, args, cached in commands:
                for phase in ("cold", "warm") if cached else ("cold",):
                    out = os.path.join(work, f"out-{k}-{phase}-{len(rows[name][phase])}-{abs(hash(name))}")
                    rows[name][phase].append(run(cli + [x.replace("{out}", out) for x in args], env))
                    if ref_exe and "reference's problem" in name and phase == "warm":
                        import numpy as np

                        x0s = np.load(os.path.join(out, "results.npz"))["x0"]
                        ref_rows.setdefault(name, []).append(reference(ref_exe, x0s, work))
            baseline.append(run([sys.executable, base_py], env))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    b = min(baseline)
    print(f"load average after: {loadavg()}")
    print(f"SciPy one-trajectory script (imports included): best {b:.2f} s of {len(baseline)}")
    sp1 = min(scipy_per)
    spn = min(scipy_np)
    print(f"SciPy per trajectory (no imports, {a.scipy_k} trajectories): best {sp1 * 1e3:.1f} ms with a `math` "
          f"right-hand side, {spn * 1e3:.1f} ms with a NumPy one (the issue's baseline)")
    print("| command | cold [s] | warm [s] | warm / SciPy script |")
    print("| --- | ---: | ---: | ---: |")
    for name, r in rows.items():
        cold = min(r["cold"])
        warm = min(r["warm"]) if r["warm"] else cold
        print(f"| `idapbc {name}` | {cold:.2f} | {warm:.2f} | {warm / b:.1f}x |")
    for name, r in rows.items():
        if name.startswith("sweep --n"):
            n = int(name.split()[2])
            warm = min(r["warm"])
            print(f"{name}: warm {warm / n * 1e3:.3f} ms per trajectory = {sp1 / (warm / n):.0f}x SciPy per trajectory "
                  f"(math RHS), {spn / (warm / n):.0f}x (NumPy RHS)")
    for name, refs in ref_rows.items():
        warm = min(rows[name]["warm"])
        integ, whole = min(x[0] for x in refs), min(x[1] for x in refs)
        print(f"{name}: warm whole process {warm:.2f} s; C reference (2 threads) integration {integ:.2f} s, "
              f"whole process {whole:.2f} s; C / idapbc = {integ / warm:.2f} (integration), {whole / warm:.2f} "
              "(whole process)")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"baseline_s": baseline, "scipy_per_trajectory_s": scipy_per,
                       "scipy_numpy_per_trajectory_s": scipy_np, "rows": rows,
                       "reference": ref_rows}, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
