#!/usr/bin/env python
"""Where one ``idapbc simulate`` process spends its time, phase by phase (run it twice: the
first run fills ``$IDAPBC_CACHE_DIR``, the second shows the warm phases).

    IDAPBC_CACHE_DIR=/tmp/c python benchmarks/bench_phases.py
"""

import os
import time

t0 = time.perf_counter()
os.environ.setdefault("EQX_ON_ERROR", "nan")  # as the CLI does (see docs/scale.md)
import idapbc  # noqa: E402

t1 = time.perf_counter()
idapbc.configure(persistent_cache=True)
t2 = time.perf_counter()
from idapbc.runs.scenario import Scenario  # noqa: E402

sc = Scenario("acrobot", controller="ida-pbc", x0=(3.141592653589793, 0, 0, 0), t1=20.0)
_, _, design, _ = sc.load_system()
t3 = time.perf_counter()
r = sc.realise()
t4 = time.perf_counter()
sol = r.simulate()
t5 = time.perf_counter()
sol = r.simulate()
t6 = time.perf_counter()
rows = [("import idapbc", t1 - t0), ("configure() (imports JAX)", t2 - t1),
        ("design (SymPy derivation, or artefact-cache load)", t3 - t2),
        ("realise: plant + controller (numeric report)", t4 - t3),
        ("first simulate (tracing + compilation or cache load)", t5 - t4), ("second simulate (the integration)", t6 - t5)]
for name, dt in rows:
    print(f"| {name} | {dt:.3f} s |")
print(f"| total | {t6 - t0:.3f} s |  (status {sol.status.label})")
