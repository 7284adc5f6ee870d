#!/usr/bin/env python
"""Golden outputs of the documented ``idapbc`` commands: record them once, check later runs against them.

    python benchmarks/golden.py record [--only NAME] [--jobs N]   # writes benchmarks/golden/<name>.json
    python benchmarks/golden.py check  [--only NAME] [--jobs N]   # reruns and compares; exit 1 on a mismatch
    python benchmarks/golden.py list

Every command runs as ``sys.executable -m idapbc ...`` in a fresh scratch folder; this script imports
nothing from idapbc, so it keeps working when the package's modules move.  Input files are copied
into benchmarks/golden/inputs/ by ``record`` and read from there by ``check``, so a later layout of
the repository does not change what the commands see.  Set ``IDAPBC_CACHE_DIR`` to keep the runs'
caches apart from other work; idapbc keys its caches by a digest of its sources, so a changed checkout
recompiles everything and a warm cache does not hide a change.

Comparison (``check``): strings, booleans, integers, null and the JSON structure exactly; floats bit
for bit when the ``engine`` values found in the output equal the recorded ones, else to
``|a - b| <= ATOL + RTOL |b|`` (see RTOL below).  Keys listed in EXCLUDED are left out on both sides.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import fnmatch
import json
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
GOLDEN = HERE / "golden"
INPUTS = GOLDEN / "inputs"

# Tolerance when the engines differ (e.g. ``auto`` picks another C width, or JAX where no compiler is
# found).  Every command here integrates with the default step-size control, which keeps each step's
# local error below atol + rtol |x| with rtol = 1e-8, atol = 1e-10.  Two engines running the same
# tableau and controller take the same steps and differ by rounding (benchmarks/README.md); where a
# step is accepted by one and rejected by the other, the outputs can differ by up to what the
# controller allows, times the loop's error growth over the run.  RTOL = 100 x the engines' rtol
# leaves room for that growth over a few hundred steps and still catches a changed law, gain or
# tableau (they move outputs far more).  Values that converge to zero (final errors ~1e-10, storage
# rises ~1e-16) are relative noise: ATOL = 10 x the engines' atol covers them.  Not tuned to pass.
RTOL = 1e-6
ATOL = 1e-9

# Left out of the comparison on both sides: they differ between identical runs or machines.  No output
# read here carries cache hits or a digest of the code (that is in reproduce's .complete.json only).
# A pattern is matched against the end of a value's path (keys separated by ".", list items "[]").
EXCLUDED = {
    "wall_time_s": "wall-clock time of the run",
    "elapsed_s": "wall-clock time of the run",
    "date_utc": "timestamp of the run",
    "idapbc_version": "version string of the package under test",
    "metadata.python": "interpreter version of the machine",
    "metadata.platform": "kernel and libc of the machine",
    "metadata.versions": "versions of the installed packages",
    "metadata.jobs": "reproduce's default process count follows the number of free cores",
    "engine": "compared apart: it picks bit for bit or the tolerance, and a change is shown on the result line",
}

# Differences accepted since the outputs were recorded, each with its reason: (command pattern, path
# pattern, kind, reason).  kind "new key": an output key added since (the recorded keys still compare);
# "rounding": a float that moved within RTOL/ATOL where bit for bit was expected; "type": a number
# written as an int that was a float (or back), same value; "text": a message
# whose wording changed (its numbers are compared elsewhere in the output).  Any other difference fails.
# Paths are matched with list indices written as ".#" ($.runs[3].steps is $.runs.#.steps).  The outputs
# were recorded on the checking machine from the commit before the restructuring (2846a73); the same
# commit on another machine differs from them by rounding in LAPACK's eigenvalues, so record again
# when the machine changes.
_ENGINE = ("the zoo's runs now take the default engine (C where a compiler is found; JAX before): the same "
           "tableau and step-size control, agreement to rounding, so step counts move by a few and final errors "
           "near 1e-10 change in their leading digit")
ACCEPTED: list[tuple[str, str, str, str]] = [
    ("verify-*", "$.catch_basin", "new key", "verify now reports the torque-bounded catch basin (an added output)"),
    ("*", "$.scenario.estimator_gains.filter_order", "type",
     "an integer gain is now written as an integer (the registry's int type): 1.0 -> 1, the same value"),
    ("simulate-disk-drem", "*", "rounding",
     "the estimator's expressions are assembled by its registered class in another operation order: "
     "112 values move by at most 2.2e-16 relative (one rounding)"),
    ("sweep-acrobot-drem", "*", "rounding",
     "the same estimator rounding as simulate-disk-drem, which over a sweep of runs at rtol 1e-8 changes "
     "accepted steps: outputs move by at most 4e-8 relative (estimate errors near 1e-14 are noise)"),
    ("robustness-disk-friction", "$.confirm.*", "rounding",
     "the confirmation runs take the default engine (C where a compiler is found): at most 5.9e-13 relative"),
    ("verify-pendubot", "*.symbolic", "text",
     "the symbolic reduction of the Pendubot's kinetic-energy residual has a wall-clock budget "
     "(SYMBOLIC_TIMEOUT_S): on a loaded machine it stops and the residual is reported as zero at random points, "
     "not proven (never a false 'exact'); quiet, it is proven exact"),
    ("reproduce-all-quick", "*.why", "text", "the reasons name the modules where they now live (idapbc.analysis...)"),
    ("reproduce-all-quick", "*.where", "text", "the reasons name the modules where they now live (idapbc.control...)"),
    ("reproduce-all-quick", "*.measured", "text",
     "converged runs also report how far the storage rose (the verdict audit); " + _ENGINE),
    ("reproduce-all-quick", "*.outcome_text", "text",
     "converged runs also report how far the storage rose (the verdict audit); " + _ENGINE),
    ("reproduce-all-quick", "$.metrics.zoo.systems.*.runs.#.steps", "value", _ENGINE),
]

SHOW_ALL = False  # --all

# Commands of README.md and docs/ that are not here, and why:
#   sweep ... --scheduler local:2 | tcp://...        needs a Dask cluster (results are bit-identical to in-process)
#   sweep acrobot ... --n 100000 --chunk-size 5000    minutes; the --n 50 sweep below runs the same path
#   reproduce estimation --noise-levels               about 20 minutes on 2 cores
#   reproduce zoo | acrobot | disk-on-disk | estimation   each is a stage of ``reproduce all --quick`` below
#   verify robot.xml; simulate robot.xml --plant mujoco   needs the edited MJCF that tests/test_mujoco.py builds; no file in the docs
#   design .../dm_control/suite/acrobot.xml            needs dm_control's installed file (a path of the environment)
#   verify/simulate/sweep toy-oscillator              needs the plugin module whose code is on docs/extending.md
#   verify ell.toml (51 s), simulate ell.toml (about 2 min)   too slow; design-elliptic keeps the numeric design
#   verify acrobot --latex                            text output, no --json
#   simulate ... --out DIR, robustness ... --out DIR  figures and CSV; the --json output holds the same numbers
#   simulate inertia-wheel | vtol | pendubot | cart-pole --controller ida-pbc   run by reproduce's zoo stage
#   verify ball-and-beam | cart-pole | inertia-wheel --json   left out for time: verify runs on 3 systems and 3 files
#   simulate acrobot ... --estimator drem --x0 pi,0,0,0 --t1 20 --json   the defaults: the same run as simulate-acrobot-drem
#   simulate acrobot --controller ida-pbc --u-max 150; export ... adaptive-friction   one of each kind is kept


@dataclass
class Command:
    name: str
    args: str  # after ``idapbc``
    source: str  # the page that shows it
    needs: tuple[str, ...] = ()  # commands whose files this one reads
    inputs: tuple[str, ...] = ()  # files in benchmarks/golden/inputs/
    stdout_to: str | None = None  # also save stdout under this name in the scratch folder
    capture: tuple[str, ...] = ()  # written text files to record (relative to the scratch folder)
    kind: str = "json"  # json | error (exit status and the error line) | reproduce
    note: str = ""

    @property
    def argv(self) -> list[str]:
        return shlex.split(self.args)


# Where the documented command is heavier than needed, the sample count or horizon is smaller (note).
COMMANDS = [
    Command("verify-acrobot", "verify acrobot --json", "README.md"),
    Command("verify-vtol", "verify vtol --json", "docs/systems/vtol.md"),
    Command("verify-pendubot", "verify pendubot --json", "docs/systems/pendubot.md"),
    Command("verify-acrobot-toml", "verify acrobot.toml --json", "docs/model-files.md", inputs=("acrobot.toml",)),
    Command("design-my-arm", "design my-arm.toml --out my-arm-designed.toml --json", "docs/tutorials/own-system.md",
            inputs=("my-arm.toml",)),
    Command("verify-my-arm", "verify my-arm-designed.toml --json", "docs/tutorials/own-system.md",
            needs=("design-my-arm",)),
    Command("design-heavy", "design cart-pole-heavy.toml --out heavy-designed.toml --json",
            "docs/tutorials/own-system.md", inputs=("cart-pole-heavy.toml",)),
    Command("verify-heavy", "verify heavy-designed.toml --json", "docs/tutorials/own-system.md",
            needs=("design-heavy",)),
    Command("design-elliptic", "design cart-pole-elliptic.toml --method acosta2005 --ode numeric --out ell.toml --json",
            "docs/tutorials/own-system.md", inputs=("cart-pole-elliptic.toml",)),
    Command("simulate-acrobot-prop1", "simulate acrobot --controller adaptive-friction --friction 2 --json",
            "README.md", stdout_to="run.json"),
    Command("simulate-scenario-rerun", "simulate --scenario run.json --json", "README.md",
            needs=("simulate-acrobot-prop1",)),
    Command("simulate-acrobot-drem", "simulate acrobot --controller adaptive-friction --estimator drem --friction 2 --json",
            "README.md"),
    Command("simulate-acrobot-umax", "simulate acrobot --controller ida-pbc --u-max 300 --json", "README.md"),
    Command("simulate-acrobot-sampled-noise", "simulate acrobot --sample-period 0.01 --noise-std 1e-3 --noise-seed 3 --json",
            "docs/machines.md"),
    Command("simulate-acrobot-jax", "simulate acrobot --controller ida-pbc --x0 3.141592653589793,0,0,0 --t1 20 --engine jax --json",
            "docs/scale.md", note="the page times --engine c, which auto already picks elsewhere; jax covers the other engine"),
    Command("simulate-acrobot-toml", "simulate acrobot.toml --t1 2 --json", "docs/model-files.md", inputs=("acrobot.toml",)),
    Command("simulate-disk-prop3", "simulate disk-on-disk --controller adaptive-potential-st --theta-hat0 0.02385 --json",
            "README.md"),
    Command("simulate-disk-friction", "simulate disk-on-disk --controller ida-pbc --friction 0.01 --t1 100 --json",
            "docs/outcomes.md"),
    Command("simulate-disk-drem",
            "simulate disk-on-disk --controller adaptive-potential --estimator drem --theta-hat0 0.02385 --t1 60 --json",
            "docs/estimation.md"),
    Command("simulate-pendubot-prop1-ce", "simulate pendubot --controller adaptive-friction-ce --friction 0.5 --json",
            "docs/systems/pendubot.md", note="exit 3: the solver stops at max_steps, verdict failed (as the page says)"),
    Command("simulate-ball-and-beam-refused", "simulate ball-and-beam --controller adaptive-friction",
            "docs/systems/ball-and-beam.md", kind="error", note="exit 2 with one line: Md depends on q"),
    Command("simulate-my-arm", "simulate my-arm-designed.toml --x0 0.3,0,0,0 --t1 30 --json",
            "docs/tutorials/own-system.md", needs=("design-my-arm",)),
    Command("simulate-heavy", "simulate heavy-designed.toml --json", "docs/tutorials/own-system.md",
            needs=("design-heavy",)),
    Command("sweep-my-arm", "sweep my-arm-designed.toml --x0-range q1=-0.3:0.3 --n 4 --t1 30 --out runs/my-arm "
            "--no-plots --no-progress --json", "docs/tutorials/own-system.md", needs=("design-my-arm",)),
    Command("sweep-disk-friction-grid", "sweep disk-on-disk --param friction=0:0.02 --grid --n 5 --t1 100 --out runs/fr "
            "--no-plots --no-progress --json", "docs/outcomes.md"),
    Command("sweep-acrobot-friction", "sweep acrobot --controller ida-pbc --param friction=0:4 --n 50 --chunk-size 20 "
            "--out runs/friction --no-plots --no-progress --json", "README.md",
            note="--n 2000 in the docs; 50 in 3 chunks keeps the chunking"),
    Command("sweep-acrobot-friction-resume", "sweep acrobot --controller ida-pbc --param friction=0:4 --n 50 --chunk-size 20 "
            "--out runs/friction --resume --no-plots --no-progress --json", "docs/tutorials/sweeps.md",
            needs=("sweep-acrobot-friction",), note="every chunk is already stored: resumed, nothing computed"),
    Command("sweep-acrobot-drem", "sweep acrobot --controller adaptive-friction --estimator drem --param friction=1:3 "
            "--n 20 --out runs/est --no-plots --no-progress --json", "docs/estimation.md", note="--n 50 in the docs"),
    Command("sweep-acrobot-basin", "sweep acrobot --x0-range q1=-3:3 --x0-range q2=-3:3 --grid --n 25 --out runs/basin "
            "--no-plots --no-progress --json", "docs/tutorials/sweeps.md", note="--n 900 (30 x 30) in the docs; 5 x 5"),
    Command("robustness-disk-friction", "robustness disk-on-disk --controller ida-pbc --param friction --json", "README.md"),
    Command("robustness-my-arm", "robustness my-arm-designed.toml --controller ida-pbc --param friction --json",
            "docs/tutorials/own-system.md", needs=("design-my-arm",)),
    Command("export-acrobot", "export acrobot --controller ida-pbc --lang c --out ctrl --json", "README.md",
            capture=("ctrl/controller.h", "ctrl/controller.c")),
    Command("reproduce-all-quick", "reproduce all --quick --no-progress --out results", "docs/tutorials/reproduce.md",
            kind="reproduce", note="--quick: the smaller studies; about 2.5 min on 2 cores"),
]
BY_NAME = {c.name: c for c in COMMANDS}

# Where record takes each input from; the tutorial's model file is the MODEL string on its page.
INPUT_SOURCES = {
    "acrobot.toml": "src/idapbc/data/acrobot.toml",
    "cart-pole-heavy.toml": "tests/data/cart-pole-heavy.toml",
    "cart-pole-elliptic.toml": "tests/data/cart-pole-elliptic.toml",
    "my-arm.toml": "docs/tutorials/own-system.md",
}


def refresh_inputs() -> None:
    INPUTS.mkdir(parents=True, exist_ok=True)
    for name, rel in INPUT_SOURCES.items():
        text = (REPO / rel).read_text(encoding="utf-8")
        if rel.endswith(".md"):
            m = re.search(r"MODEL = '''\n(.*?)'''", text, re.S)
            if m is None:
                raise SystemExit(f"golden: no MODEL block in {rel}")
            text = m.group(1)
        (INPUTS / name).write_text(text, encoding="utf-8")


# ---------------------------------------------------------------------------------------------
# Running


@dataclass
class Run:
    command: Command
    exit_status: int | None = None
    output: object = None
    error: str | None = None  # why no output could be taken
    seconds: float = 0.0
    extra: dict = field(default_factory=dict)


def idapbc_argv(args: list[str]) -> list[str]:
    return [sys.executable, "-m", "idapbc", *args]


def normalise(value, subs: list[tuple[str, str]]):
    """Scratch, repository and cache paths as placeholders, so that paths compare across runs."""
    if isinstance(value, str):
        for old, new in subs:
            value = value.replace(old, new)
        return value
    if isinstance(value, list):
        return [normalise(v, subs) for v in value]
    if isinstance(value, dict):
        return {k: normalise(v, subs) for k, v in value.items()}
    return value


def markdown_tables(text: str, must_have: str) -> list[dict]:
    """Tables of a markdown report whose header has the column ``must_have``, in order, each with
    the headings above it (the report's title left out) and its rows as dicts."""
    tables: list[dict] = []
    headings: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        m = re.match(r"(#+) (.*)", lines[i])
        if m:
            level = len(m.group(1))
            headings = headings[: level - 1] + [""] * (level - 1 - len(headings)) + [m.group(2).strip()]
        cells = split_row(lines[i])
        if cells and must_have in cells and i + 1 < len(lines) and re.match(r"\|[-| :]+\|$", lines[i + 1].strip()):
            rows = []
            i += 2
            while i < len(lines) and lines[i].startswith("|"):
                rows.append(dict(zip(cells, split_row(lines[i]))))
                i += 1
            tables.append({"heading": " / ".join(h for h in headings[1:] if h), "rows": rows})
            continue
        i += 1
    return tables


def split_row(line: str) -> list[str] | None:
    line = line.strip()
    if not (line.startswith("|") and line.endswith("|")):
        return None
    return [c.strip() for c in re.split(r"(?<!\\)\|", line[1:-1])]


def reproduce_output(out: Path) -> dict:
    """The claims tables of report.md, summary.json and each experiment's metrics.json."""
    doc: dict = {"report_claims": markdown_tables((out / "report.md").read_text(encoding="utf-8"), "verdict")}
    doc["summary"] = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    doc["metrics"] = {p.parent.name: json.loads(p.read_text(encoding="utf-8")) for p in sorted(out.glob("*/metrics.json"))}
    return doc


def run_one(cmd: Command, work: Path, env: dict) -> Run:
    run = Run(cmd)
    for name in cmd.inputs:
        shutil.copyfile(INPUTS / name, work / name)
    start = time.monotonic()
    proc = subprocess.run(idapbc_argv(cmd.argv), cwd=work, env=env, capture_output=True, text=True, encoding="utf-8")
    run.seconds = time.monotonic() - start
    run.exit_status = proc.returncode
    subs = [(str(work), "<work>"), (str(REPO), "<repo>"), (env["IDAPBC_CACHE_DIR"], "<cache>")]
    if cmd.stdout_to:
        (work / cmd.stdout_to).write_text(proc.stdout, encoding="utf-8")
    try:
        if cmd.kind == "json":
            run.output = json.loads(proc.stdout)
        elif cmd.kind == "error":
            lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
            run.output = {"stdout": proc.stdout, "error_line": lines[-1] if lines else ""}
        else:
            run.output = reproduce_output(work / cmd.argv[cmd.argv.index("--out") + 1])
        if cmd.capture:
            run.output = {"json": run.output, "files": {p: (work / p).read_text(encoding="utf-8") for p in cmd.capture}}
        run.output = normalise(run.output, subs)
    except (ValueError, OSError) as e:
        tail = "\n".join(proc.stderr.splitlines()[-5:])
        run.error = f"{type(e).__name__}: {e}; stderr: {tail}"
    return run


def with_needs(names: list[str]) -> list[Command]:
    """The named commands and what they need, in list order (needs come first)."""
    wanted: set[str] = set()

    def add(n: str) -> None:
        if n not in BY_NAME:
            raise SystemExit(f"golden: no command {n!r} (see 'golden.py list')")
        if n not in wanted:
            wanted.add(n)
            for m in BY_NAME[n].needs:
                add(m)

    for n in names:
        add(n)
    return [c for c in COMMANDS if c.name in wanted]


def run_all(commands: list[Command], jobs: int, report) -> dict[str, Run]:
    env = dict(os.environ)
    env.setdefault("IDAPBC_CACHE_DIR", str(Path.home() / ".cache" / "idapbc"))
    # A fixed hash seed: set and dict orders that depend on str hashes (SymPy's printing among
    # them) are then the same in every run, so a difference comes from the code.
    env["PYTHONHASHSEED"] = "0"
    env.pop("IDAPBC_PLUGINS", None)
    runs: dict[str, Run] = {}
    with tempfile.TemporaryDirectory(prefix="idapbc-golden-") as tmp:
        work = Path(tmp)
        futures: dict[str, cf.Future] = {}

        def task(cmd: Command) -> Run:
            # Needs are submitted first and the pool is FIFO, so they are running or done here.
            for n in cmd.needs:
                dep = futures[n].result()
                if dep.error or dep.exit_status != 0:
                    run = Run(cmd, error=f"needs {n}, which failed")
                    report(run)
                    return run
            run = run_one(cmd, work, env)
            report(run)
            return run

        with cf.ThreadPoolExecutor(max_workers=jobs) as pool:
            for cmd in commands:
                futures[cmd.name] = pool.submit(task, cmd)
            for name, fut in futures.items():
                runs[name] = fut.result()
    return runs


# ---------------------------------------------------------------------------------------------
# Comparing


def engines(value) -> list:
    """Every ``engine`` value in a document, in order (the comparison mode depends on them)."""
    found: list = []
    if isinstance(value, dict):
        for k, v in value.items():
            if k == "engine" and not isinstance(v, (dict, list)):
                found.append(v)
            else:
                found.extend(engines(v))
    elif isinstance(value, list):
        for v in value:
            found.extend(engines(v))
    return found


def excluded(path: list[str]) -> bool:
    for pat in EXCLUDED:
        parts = pat.split(".")
        if len(parts) <= len(path) and all(fnmatch.fnmatchcase(a, b) for a, b in zip(path[-len(parts):], parts)):
            return True
    return False


def strip(value, path: list[str] | None = None):
    path = path or []
    if isinstance(value, dict):
        return {k: strip(v, path + [k]) for k, v in value.items() if not excluded(path + [k])}
    if isinstance(value, list):
        return [strip(v, path + ["[]"]) for v in value]
    return value


NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


def close(a: float, b: float) -> bool:
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    if math.isinf(a) or math.isinf(b):
        return a == b
    return abs(a - b) <= ATOL + RTOL * abs(b)


def last_digit(token: str) -> float:
    """One unit in the last printed digit of a number token (1.8e-08 -> 1e-09)."""
    mant, _, exp = token.lower().partition("e")
    decimals = len(mant.split(".")[1]) if "." in mant else 0
    return 10.0 ** (int(exp or 0) - decimals)


def close_text(a: str, b: str) -> bool:
    """Report text under the tolerance: equal apart from its numbers, each within RTOL/ATOL or
    one unit of its last printed digit (a value within RTOL can round to the neighbouring digit)."""
    if NUMBER.sub("#", a) != NUMBER.sub("#", b):
        return False
    for x, y in zip(NUMBER.findall(a), NUMBER.findall(b)):
        fx, fy = float(x), float(y)
        if x != y and not close(fx, fy) and abs(fx - fy) > max(last_digit(x), last_digit(y)) * (1 + 1e-12):
            return False
    return True


def fmt(v) -> str:
    s = json.dumps(v) if not isinstance(v, float) else repr(v)
    return s if len(s) <= 100 else s[:97] + "..."


def compare(old, new, exact: bool, path: str = "$", out: list | None = None) -> list[str]:
    """Differences between two documents as 'path: recorded -> now' lines."""
    out = [] if out is None else out
    if type(old) is not type(new):
        out.append(f"{path}: {fmt(old)} -> {fmt(new)} (type {type(old).__name__} -> {type(new).__name__})")
    elif isinstance(old, dict):
        for k in old:
            if k not in new:
                out.append(f"{path}.{k}: missing now")
            else:
                compare(old[k], new[k], exact, f"{path}.{k}", out)
        out.extend(f"{path}.{k}: new key" for k in new if k not in old)
    elif isinstance(old, list):
        if len(old) != len(new):
            out.append(f"{path}: length {len(old)} -> {len(new)}")
        for i, (a, b) in enumerate(zip(old, new)):
            compare(a, b, exact, f"{path}[{i}]", out)
    elif isinstance(old, float):
        same = old == new or (math.isnan(old) and math.isnan(new))
        if not same and (exact or not close(old, new)):
            within = " (within the tolerance)" if exact and close(old, new) else ""
            out.append(f"{path}: {old!r} -> {new!r}{within}")
    elif isinstance(old, str) and not exact:
        if old != new and not close_text(old, new):
            out.append(f"{path}: {fmt(old)} -> {fmt(new)}")
    elif old != new:
        out.append(f"{path}: {fmt(old)} -> {fmt(new)}")
    return out


def _kind(line: str) -> str:
    if line.endswith(": new key"):
        return "new key"
    if line.endswith("(within the tolerance)"):
        return "rounding"
    if "(type " in line:
        return "type"
    return "text" if '"' in line.split(": ", 1)[-1] else "value"


def accept(name: str, diffs: list[str]) -> tuple[list[str], list[tuple[str, str]]]:
    """(the differences left, the accepted ones with their reasons), by :data:`ACCEPTED`."""
    left, taken = [], []
    for d in diffs:
        path, kind = re.sub(r"\[\d+\]", ".#", d.split(": ", 1)[0]), _kind(d)
        why = next((r for c, p, k, r in ACCEPTED
                    if fnmatch.fnmatchcase(name, c) and fnmatch.fnmatchcase(path, p) and k == kind), None)
        (taken.append((d, why)) if why else left.append(d))
    return left, taken


# ---------------------------------------------------------------------------------------------
# Modes


def golden_doc(run: Run) -> dict:
    cmd = run.command
    return {
        "name": cmd.name,
        "command": "idapbc " + cmd.args,
        "source": cmd.source,
        "note": cmd.note,
        "exit_status": run.exit_status,
        "engines": sorted(set(map(str, engines(run.output)))),
        "output": strip(run.output),
    }


def dump(value, indent: int = 0) -> str:
    """JSON with one key per line but arrays of numbers on one line (trajectories stay readable)."""
    pad, inner = " " * indent, " " * (indent + 1)
    flat = lambda v: not isinstance(v, (dict, list)) or (isinstance(v, list) and all(map(flat, v)))
    if isinstance(value, dict) and value:
        items = [f"{inner}{json.dumps(k)}: {dump(v, indent + 1)}" for k, v in value.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(value, list) and value and not flat(value):
        return "[\n" + ",\n".join(inner + dump(v, indent + 1) for v in value) + "\n" + pad + "]"
    return json.dumps(value, ensure_ascii=False)


def record(names: list[str], jobs: int) -> int:
    refresh_inputs()
    GOLDEN.mkdir(exist_ok=True)
    selected = set(names) if names else {c.name for c in COMMANDS}
    failed = 0

    def report(run: Run) -> None:
        nonlocal failed
        if run.command.name not in selected:
            return
        if run.error:
            failed += 1
            print(f"FAIL   {run.command.name}: {run.error}", flush=True)
            return
        doc = golden_doc(run)
        (GOLDEN / f"{run.command.name}.json").write_text(dump(doc) + "\n", encoding="utf-8")
        print(f"wrote  {run.command.name:34s} exit {run.exit_status}  {run.seconds:6.1f} s", flush=True)

    start = time.monotonic()
    run_all(with_needs(names or [c.name for c in COMMANDS]), jobs, report)
    print(f"recorded {len(selected) - failed} of {len(selected)} in {time.monotonic() - start:.0f} s")
    return 1 if failed else 0


def check(names: list[str], jobs: int) -> int:
    selected = set(names) if names else {c.name for c in COMMANDS}
    missing = [n for n in selected if not (GOLDEN / f"{n}.json").exists()]
    if missing:
        print(f"golden: no recorded output for {', '.join(sorted(missing))}; run 'golden.py record' first")
        return 2
    bad = 0

    def report(run: Run) -> None:
        nonlocal bad
        name = run.command.name
        if name not in selected:
            return
        want = json.loads((GOLDEN / f"{name}.json").read_text(encoding="utf-8"))
        if run.error:
            bad += 1
            print(f"FAIL   {name}: {run.error}", flush=True)
            return
        got = golden_doc(run)
        exact = want["engines"] == got["engines"]
        diffs = []
        if want["command"] != got["command"]:
            diffs.append(f"command: {want['command']!r} -> {got['command']!r}")
        if want["exit_status"] != got["exit_status"]:
            diffs.append(f"exit status: {want['exit_status']} -> {got['exit_status']}")
        # Both sides again: an exclusion added after recording applies to the stored files too.
        diffs += compare(strip(want["output"]), got["output"], exact)
        diffs, accepted = accept(name, diffs)
        mode = "bit for bit" if exact else f"rtol {RTOL:g}, atol {ATOL:g} (engine {want['engines']} -> {got['engines']})"
        if diffs:
            bad += 1
            print(f"DIFF   {name:34s} {len(diffs)} differences, {mode}", flush=True)
            shown = diffs if SHOW_ALL else diffs[:6]
            for d in shown:
                print(f"         {d}")
            if len(diffs) > len(shown):
                print(f"         ... {len(diffs) - len(shown)} more (--all lists them)")
        else:
            print(f"same   {name:34s} {mode}  {run.seconds:6.1f} s"
                  + (f"  ({len(accepted)} accepted differences)" if accepted else ""), flush=True)
        for d, why in accepted if SHOW_ALL else accepted[:3]:
            print(f"         accepted: {d}  [{why}]")

    start = time.monotonic()
    run_all(with_needs(names or [c.name for c in COMMANDS]), jobs, report)
    print(f"{len(selected) - bad} of {len(selected)} match in {time.monotonic() - start:.0f} s")
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=["record", "check", "list"])
    ap.add_argument("--only", action="append", default=[], metavar="NAME",
                    help="run this command only (and what it needs); repeatable")
    ap.add_argument("--jobs", type=int, default=1, help="commands run side by side (default: 1)")
    ap.add_argument("--all", action="store_true", help="check: list every difference, accepted ones too")
    args = ap.parse_args(argv)
    global SHOW_ALL
    SHOW_ALL = args.all
    if args.mode == "list":
        for c in COMMANDS:
            print(f"{c.name:34s} idapbc {c.args}")
        return 0
    with_needs(args.only)  # unknown names fail before anything runs
    return (record if args.mode == "record" else check)(args.only, max(1, args.jobs))


if __name__ == "__main__":
    sys.exit(main())
