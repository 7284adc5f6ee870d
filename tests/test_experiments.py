"""`idapbc reproduce all`: outputs, metrics, and verdicts consistent with the measured numbers."""

import json

import numpy as np
import pytest

from idapbc.cli import main


def test_cases_are_scenarios(acrobot_design, disk_design):
    """Each case built from registered parts is a Scenario that realises to the same run."""
    import sympy as sp

    from idapbc.experiments import acrobot, disk_on_disk
    from idapbc.experiments.common import Case
    from idapbc.systems.plant import Plant

    built = acrobot.cases(acrobot_design) + acrobot.cases(acrobot_design, reading="fixed-estimate")
    built += disk_on_disk._cases(disk_design, Plant.of(disk_design.system), disk_on_disk.X0, 5.0,
                                 disk_on_disk.controllers(disk_design))
    with_scenario = 0
    for case in built:
        sc = case.scenario(samples=11)
        if sc is None:  # modified laws (the frozen estimate) have no registered controller
            assert "modified" in case.controller.key
            continue
        with_scenario += 1
        again = Case.from_scenario(case.key, case.label, sc)
        assert again.plant.values == case.plant.values and tuple(again.x0) == tuple(case.x0)
        assert again.controller.key == case.controller.key and again.t1 == case.t1
        assert again.controller.u.shape == case.controller.u.shape
        assert all(sp.simplify(a - b) == 0 for a, b in zip(again.controller.u, case.controller.u))
    assert with_scenario >= 6


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    assert main(["reproduce", "all", "--out", str(out), "--quick"]) == 0
    return out


def test_report_files(reproduced):
    md = (reproduced / "report.md").read_text()
    assert "Claims at a glance" in md and "Paper notes" in md
    assert md.count("| paper statement |") >= 4  # two at a glance, two in the sections
    html = (reproduced / "report.html").read_text()
    assert "data:image/png;base64" in html and "missing figure" not in html
    for name in ("fig2_angles.png", "fig3_momenta.png", "fig4_control_estimate.png"):
        assert (reproduced / "acrobot" / name).stat().st_size > 10_000
    for name in ("fig6_angles.png", "fig7_momenta.png", "fig8_control_estimate.png"):
        assert (reproduced / "disk-on-disk" / name).stat().st_size > 10_000
    summary = json.loads((reproduced / "summary.json").read_text())
    assert summary["metadata"]["versions"]["jax"] and summary["metadata"]["wall_time_s"] > 0


def test_acrobot_metrics_and_verdicts(reproduced):
    data = json.loads((reproduced / "acrobot" / "metrics.json").read_text())
    cases = data["cases"]
    assert set(cases) == {"no_friction", "friction", "adaptive"}
    for m in cases.values():
        for key in ("final_error", "settling_time", "overshoot", "control_energy", "max_abs_u",
                    "storage_nonincreasing"):
            assert key in m
    ad = cases["adaptive"]
    assert ad["storage_nonincreasing"] is True  # H_z (22) is a Lyapunov function
    claims = {c["statement"]: c for c in data["claims"]}
    est_claim = next(c for s, c in claims.items() if "estimate" in s)
    close = abs(ad["final_estimate"][0] - data["r"]) <= 0.1 * data["r"]
    assert (est_claim["verdict"] == "reproduced") == (close and data["estimate_study"]["within_10_percent"]
                                                      == data["estimate_study"]["runs"])
    shift = next(c for s, c in claims.items() if "steady-state error" in s)
    assert (shift["verdict"] == "reproduced") == (cases["friction"]["long_horizon"]["final_error"] > 0.1)
    assert len(data["unmatched_friction"]) == 4


def test_disk_metrics_and_verdicts(reproduced):
    data = json.loads((reproduced / "disk-on-disk" / "metrics.json").read_text())
    cases = data["cases"]
    assert {"exact", "fixed", "prop2", "prop3"} <= set(cases)
    assert 0.0 <= cases["prop3"]["psi4"]["fraction_negative"] <= 1.0
    est = cases["prop3"]["long_horizon"]["final_estimate"][0]
    claim = next(c for c in data["claims"] if "theta_hat converges" in c["statement"])
    assert (claim["verdict"] == "reproduced") == (abs(est - data["theta"]) <= 0.1 * data["theta"])
    assert len(data["initial_conditions"]) >= 6 and len(data["gain_sensitivity"]) >= 4
    assert np.isfinite(data["printed_inertia"]["fixed"]["final_error"])
