"""Run the README's main command (its first line) as a new user would, and check it.

Checks: exit status 0, wall time, the peak resident memory of every process of the run (from
``/usr/bin/time -v`` where present, and from sampling ``/proc``), the peak number of memory
mappings of any of its processes (sampled every second), and that ``report.html`` shows every
table as a table in headless Chromium (skipped with a note when Chromium is absent).

Usage: ``python .ci/main_command.py [--max-seconds S] [--max-rss-mb M] [--max-maps N]``; run from
the repository root.  Exits non-zero when a check fails.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _children(pid: int) -> set[int]:
    """``pid`` and all its descendants (from /proc)."""
    parents: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                text = fh.read()
        except OSError:
            continue
        ppid = int(text.rsplit(")", 1)[1].split()[1])
        parents[int(entry)] = ppid
    tree, grew = {pid}, True
    while grew:
        grew = False
        for child, parent in parents.items():
            if parent in tree and child not in tree:
                tree.add(child)
                grew = True
    return tree


def _sample(pid: int, peak: dict, stop: threading.Event) -> None:
    while not stop.is_set():
        for p in _children(pid):
            try:
                with open(f"/proc/{p}/maps") as fh:
                    maps = sum(1 for _ in fh)
                with open(f"/proc/{p}/status") as fh:
                    rss = next((int(line.split()[1]) for line in fh if line.startswith("VmHWM:")), 0)
            except OSError:
                continue
            peak["maps"] = max(peak["maps"], maps)
            peak["rss_kb"] = max(peak["rss_kb"], rss)
        stop.wait(1.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-seconds", type=float, default=300.0)
    ap.add_argument("--max-rss-mb", type=float, default=2048.0)
    ap.add_argument("--max-maps", type=int, default=20000)
    ap.add_argument("--out", default="results", help="the command's output folder (as in the README)")
    args = ap.parse_args()
    cmd = (ROOT / "README.md").read_text(encoding="utf-8").splitlines()[0].strip()
    if "idapbc reproduce all" not in cmd:
        print(f"README line 1 is not the main command: {cmd}", file=sys.stderr)
        return 1
    job = cmd  # the whole line, install included, as a new user runs it
    timer = os.path.exists("/usr/bin/time")
    argv = (["/usr/bin/time", "-v"] if timer else []) + ["bash", "-c", job]
    print(f"+ {job}", flush=True)
    started = time.monotonic()
    proc = subprocess.Popen(argv, cwd=ROOT, stderr=subprocess.PIPE, text=True)
    peak = {"maps": 0, "rss_kb": 0}
    stop = threading.Event()
    sampler = threading.Thread(target=_sample, args=(proc.pid, peak, stop), daemon=True)
    sampler.start()
    lines = []
    assert proc.stderr is not None
    for line in proc.stderr:  # progress lines pass through; /usr/bin/time's report is kept
        lines.append(line)
        if not line.startswith("\t"):
            sys.stderr.write(line)
            sys.stderr.flush()
    rc = proc.wait()
    wall = time.monotonic() - started
    stop.set()
    sampler.join(3)
    text = "".join(lines)
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
    rss_mb = max(int(m.group(1)) if m else 0, peak["rss_kb"]) / 1024
    result = {"command": job, "exit": rc, "wall_s": round(wall, 1), "peak_rss_mb": round(rss_mb, 1),
              "peak_maps": peak["maps"]}
    print("main command: " + json.dumps(result), flush=True)
    problems = []
    if rc != 0:
        problems.append(f"exit status {rc}")
    if wall > args.max_seconds:
        problems.append(f"took {wall:.0f} s > {args.max_seconds:g} s")
    if rss_mb > args.max_rss_mb:
        problems.append(f"peak RSS {rss_mb:.0f} MB > {args.max_rss_mb:g} MB")
    if peak["maps"] > args.max_maps:
        problems.append(f"{peak['maps']} memory mappings > {args.max_maps}")
    report = ROOT / args.out / "report.html"
    if not report.exists():
        problems.append(f"no {report}")
    else:
        sys.path.insert(0, str(ROOT / "tests"))
        import browser

        if browser.chromium() is None:
            print("note: no Chromium; the report's tables were not looked at", flush=True)
        else:
            found = browser.check_page(report, report.parent, ROOT / args.out / "screenshots")
            tables = browser.probe(report)["tables"]
            print(f"report.html in Chromium: {tables} tables, {len(found)} problem(s)", flush=True)
            problems += found
            if tables < 10:
                problems.append(f"report.html shows only {tables} tables")
    for p in problems:
        print(f"main command: FAILED: {p}", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
