"""`idapbc reproduce zoo`: one figure per zoo system, claims consistent with the measured runs."""

import json

import numpy as np
import pytest

import idapbc
from idapbc.experiments import zoo
from idapbc.runs import zoo as registry

idapbc.configure()


def _check_payload(out, payload, systems):
    data = json.loads((out / "metrics.json").read_text())
    assert set(data["systems"]) == set(systems)
    report = (out / "report.md").read_text()
    assert "our choice" in report and "publications' initial conditions were not available" in report
    for name in systems:
        entry = registry.get(name)
        d = data["systems"][name]
        png = out / d["figure"]
        assert png.stat().st_size > 10_000 and png.with_suffix(".pdf").read_bytes()[:5] == b"%PDF-"
        assert f"]({d['figure']})" in report
        runs = {r["key"]: r for r in d["runs"]}
        # ida-pbc always; Prop. 1 exactly where the system registers it
        assert "ida-pbc" in runs
        assert ("prop1-friction" in runs) == ("adaptive-friction-ce" in entry.controllers)
        for r in runs.values():
            assert r["x0"] == list(entry.x0) and r["t1"] == entry.t1
            fr = r["scenario"]["friction"]
            assert np.allclose(fr, zoo.FRICTION if r["key"] != "ida-pbc" else 0.0)
        if "prop1-friction" in runs:  # certified: H_z never rises along the run
            assert runs["prop1-friction"]["storage_nonincreasing"], runs["prop1-friction"]["storage_max_increase"]
    claims = {c["id"]: c for c in data["claims"]}
    for name in systems:
        for r in data["systems"][name]["runs"]:
            if r["key"] == "ida-pbc-friction":
                continue
            c = claims[f"zoo.{name}.{r['key']}"]
            assert c["outcome"] == r["verdict"] and c["horizon"] == r["t1"]
            # the verdict follows the measured final state, not the other way round
            at_target = r["final_error"] <= data["convergence_tol"] and r["final_momentum"] <= data["convergence_tol"]
            assert (c["verdict"] == "reproduced") == (r["verdict"] == "converged")
            if c["verdict"] == "reproduced":
                assert at_target
    return data, claims


def test_quick_zoo_experiment(reproduced):
    """The zoo part of the shared ``reproduce all --quick`` run: every system; ball-and-beam converges
    with both controllers, the inertia wheel's Prop. 1 with friction does not."""
    out = reproduced / "zoo"
    data, claims = _check_payload(out, None, zoo.SYSTEMS)
    assert claims["zoo.ball-and-beam.ida-pbc"]["verdict"] == "reproduced"
    iw = {r["key"]: r for r in data["systems"]["inertia-wheel"]["runs"]}["prop1-friction"]
    # reported as measured: the wheel keeps rotating, the state ends far from the target
    assert claims["zoo.inertia-wheel.prop1-friction"]["verdict"] == "not reproduced"
    assert iw["verdict"] != "converged" and iw["final_error"] > 10 * data["convergence_tol"]
    assert "ida-pbc-friction" not in {r["key"] for r in data["systems"]["ball-and-beam"]["runs"]}  # quick


def test_unknown_system_is_refused(tmp_path):
    from idapbc.errors import OptionError

    with pytest.raises(OptionError, match="unknown system.*acrobat.*choose from"):
        zoo.run(str(tmp_path), quick=True, systems=("acrobat",))


@pytest.mark.slow
def test_reproduce_zoo_cli_all_systems(tmp_path, capsys):
    from idapbc.cli import main

    assert main(["reproduce", "zoo", "--out", str(tmp_path), "--quick"]) == 0
    printed = capsys.readouterr().out
    data, claims = _check_payload(tmp_path, None, zoo.SYSTEMS)
    for cid, c in claims.items():
        assert any(line.split()[0] == cid and line.rstrip().endswith(c["verdict"]) for line in printed.splitlines()
                   if line.strip())


@pytest.mark.slow
def test_full_zoo_experiment_has_the_classical_friction_contrast(tmp_path):
    systems = ("cart-pole",)
    zoo.run(str(tmp_path), quick=False, systems=systems)
    data, _ = _check_payload(tmp_path, None, systems)
    keys = [r["key"] for r in data["systems"]["cart-pole"]["runs"]]
    assert keys == ["ida-pbc", "ida-pbc-friction", "prop1-friction"]


def test_report_cell_for_a_failed_run():
    """A failed contrast run (full mode: the Pendubot with friction) has no storage rise to print."""
    from idapbc.experiments.zoo import _storage_cell

    assert _storage_cell({"storage_nonincreasing": True}) == "yes"
    assert _storage_cell({"storage_nonincreasing": False, "storage_max_increase": 0.25}) == "no (+0.25)"
    assert _storage_cell({"storage_nonincreasing": False, "storage_max_increase": None}) == "n/a (the run failed)"
