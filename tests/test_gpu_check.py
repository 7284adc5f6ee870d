"""benchmarks/gpu_check.py must keep running against this idapbc (issue 15, item 4), so that it
can run unattended the day a GPU is lent: its ``--dry-run`` (N = 16 on the CPU) is run here."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_gpu_check_dry_run_agrees_and_reports(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    r = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "gpu_check.py"), "--dry-run", "--out",
                        str(tmp_path)], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    report = json.loads((tmp_path / "gpu_check.json").read_text())
    assert report["agreement"]["same_step_counts"] and report["agreement"]["worst_abs_diff"] < 1e-8
    assert report["failure_is_data"]
    (row,) = report["throughput"]
    assert row["n"] == 16 and "error" not in row and row["worst_abs_diff"] < 1e-8
    assert row["rows_checked"] == [0, 8, 15] and row["ok"] == 16
