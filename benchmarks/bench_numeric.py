"""Cost of one call of a step-wise controller, Acrobot IDA-PBC (and the adaptive ones).

Measures, in the same process, microseconds per call of
  * ``controller.numeric("c")``      (SymPy C + ctypes),
  * ``controller.numeric("python")`` (flat Python, scalar math calls),
  * ``design.u_function(backend="numpy")`` and ``design.u_function()`` (JAX, the old route),
  * ``controller.discrete(dt).step(q, qdot)`` (p = M qdot, the law, RK4 of xi).
Best of ``--repeat`` timings of ``--number`` calls each, at a fixed random state.

    python benchmarks/bench_numeric.py [--number 20000] [--repeat 7]
"""

from __future__ import annotations

import argparse
import os
import platform
import timeit

import numpy as np

import idapbc

if hasattr(idapbc, "configure"):
    idapbc.configure()

from idapbc.control.controllers import make_controller  # noqa: E402
from idapbc.control.stepper import NumericController  # noqa: E402
from idapbc.native.codegen import c_compiler  # noqa: E402
from idapbc.runs import zoo  # noqa: E402


def best(fn, number, repeat, setup="pass"):
    return min(timeit.repeat(fn, setup=setup, number=number, repeat=repeat)) / number * 1e6


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--number", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    N, R = args.number, args.repeat
    rng = np.random.default_rng(0)
    rows = []
    for system, name in (("acrobot", "ida-pbc"), ("acrobot", "adaptive-friction"),
                         ("disk-on-disk", "adaptive-potential-st")):
        entry = zoo.get(system)
        opts = dict(zoo.defaults(system, name))
        if name.startswith("adaptive-potential"):
            opts["uncertain"] = entry.uncertain
        ctrl = make_controller(name, entry.design(), **opts)
        n, k = ctrl.system.n, ctrl.n_states
        q, p = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
        xi = ctrl.default_xi0() + rng.uniform(-0.1, 0.1, k)
        label = f"{system} {name}"
        backends = (["c"] if c_compiler() else []) + ["python"]
        for b in backends:
            f = ctrl.numeric(b)
            f(q, p, xi)
            rows.append((label, f"numeric('{b}')" + (" (extension)" if b == "c" else ""),
                         best(lambda f=f, q=q, p=p, xi=xi: f(q, p, xi), N, R)))
            if b == "c":
                g = NumericController(ctrl, "c")
                g.bind_ctypes()
                rows.append((label, "numeric('c') through ctypes",
                             best(lambda g=g, q=q, p=p, xi=xi: g(q, p, xi), N, R)))
        if name == "ida-pbc":
            d = ctrl.design
            un = d.u_function(backend="numpy")
            rows.append((label, "design.u_function(backend='numpy')",
                         best(lambda un=un, q=q, p=p: un(q, p), N // 10, R)))
            uj = d.u_function()
            uj(q, p)
            rows.append((label, "design.u_function() (JAX, eager)",
                         best(lambda uj=uj, q=q, p=p: uj(q, p), max(N // 100, 20), R)))
        st = ctrl.discrete(0.01)
        qdot = rng.uniform(-1, 1, n)
        st.step(q, qdot)
        # reset before each timing: at a held state xi would otherwise grow without bound
        rows.append((label, "discrete(0.01).step(q, qdot)",
                     best(lambda st=st, q=q, qdot=qdot: st.step(q, qdot), N // 10, R, st.reset)))
    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.2f}; Python {platform.python_version()}, NumPy {np.__version__}")
    print("| controller | call | us per call |")
    print("| --- | --- | ---: |")
    for label, call, us in rows:
        print(f"| {label} | `{call}` | {us:.2f} |")


if __name__ == "__main__":
    main()
