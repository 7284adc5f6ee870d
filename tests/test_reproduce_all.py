"""`idapbc reproduce all`: progress with an estimate of the time left, resume by experiment, and a
partial report with a clear message when an experiment fails."""

import re
import shutil

import pytest

EXPERIMENTS = ("acrobot", "disk-on-disk", "zoo", "estimation")


def test_progress_lines_name_every_stage_with_the_time_left(reproduced):
    err = (reproduced / "stderr.txt").read_text()
    lines = [ln for ln in err.splitlines() if ln.startswith("reproduce [")]
    done = [ln for ln in lines if " done (" in ln]
    for name in EXPERIMENTS:
        assert any(f"] {name}: " in ln for ln in done), name
    total = int(re.search(r"/(\d+)\]", lines[0]).group(1))
    assert len(done) == total  # one line per stage, the report included
    counts = [int(re.search(r"\[\s*(\d+)/", ln).group(1)) for ln in done]
    assert counts == sorted(counts) and counts[-1] == total
    assert sum("left)" in ln for ln in done) >= total - 2  # every line but the last ones estimates the rest
    for name in EXPERIMENTS:
        assert (reproduced / name / ".complete.json").exists()


def _copy(reproduced, tmp_path):
    out = tmp_path / "results"
    shutil.copytree(reproduced, out, ignore=shutil.ignore_patterns("*.pdf", "stdout.txt", "stderr.txt"))
    return out


def test_a_rerun_keeps_the_completed_experiments(reproduced, tmp_path, monkeypatch):
    import io

    from idapbc.experiments import report

    out = _copy(reproduced, tmp_path)

    def never(*args, **kw):
        raise AssertionError("an experiment completed earlier was run again")

    monkeypatch.setattr(report, "_run_one", never)
    err = io.StringIO()
    summary = report.run_all(str(out), quick=True, jobs=1, stream=err)
    assert summary["experiments"] == list(EXPERIMENTS)
    assert err.getvalue().count("kept from the earlier run") == 4
    before = (reproduced / "report.md").read_text()
    after = (out / "report.md").read_text()
    strip = lambda t: re.sub(r"^Run: .*$", "", t, flags=re.M)  # noqa: E731 - the run line has the date and wall time
    assert strip(after) == strip(before)


def test_a_failed_experiment_leaves_the_partial_report_and_a_clear_message(reproduced, tmp_path, monkeypatch):
    import io

    from idapbc.experiments import report

    out = _copy(reproduced, tmp_path)
    (out / "zoo" / ".complete.json").unlink()
    real = report._run_one

    def failing(name, *args, **kw):
        if name == "zoo":
            raise RuntimeError("simulated failure of one experiment")
        return real(name, *args, **kw)

    monkeypatch.setattr(report, "_run_one", failing)
    with pytest.raises(report.ReproduceError, match=r"the zoo experiment\(s\) failed .*simulated failure.*resume"):
        report.run_all(str(out), quick=True, jobs=1, stream=io.StringIO())
    md = (out / "report.md").read_text()
    assert "This report is partial: the zoo experiment failed" in md
    heads = re.findall(r"^##+ (.+)$", md, flags=re.M)
    assert any(h.startswith("Acrobot with friction (§6.2, Figs") for h in heads)
    assert any(h.startswith("Estimates that converge") for h in heads)
    assert not any(h.startswith("Zoo systems: classical") for h in heads)  # the failed experiment's section
    assert "### Zoo systems (initial states our choice)\n\n(not run)" in md
    assert (out / "report.html").exists()
    # the rerun resumes: only the failed experiment runs again
    ran = []
    monkeypatch.setattr(report, "_run_one", lambda name, *a, **k: ran.append(name) or real(name, *a, **k))
    report.run_all(str(out), quick=True, jobs=1, stream=io.StringIO())
    assert ran == ["zoo"]
    assert "This report is partial" not in (out / "report.md").read_text()
