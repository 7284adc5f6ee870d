"""`idapbc reproduce all`: outputs, metrics, and verdicts consistent with the measured numbers."""

import json

import numpy as np


def test_cases_are_scenarios(acrobot_design, disk_design):
    """Each case built from registered parts is a Scenario that realises to the same run."""
    import sympy as sp

    from idapbc.experiments import acrobot
    from idapbc.experiments import disk_on_disk_runs as disk_on_disk
    from idapbc.experiments.common import Case
    from idapbc.model.systems.plant import Plant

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


VERDICTS = {"converged", "settled_elsewhere", "diverging", "oscillating", "not_settled"}


def _claims(data):
    return {c["id"]: c for c in data["claims"]}


def test_report_files(reproduced):
    md = (reproduced / "report.md").read_text()
    assert "Claims at a glance" in md and "Paper notes" in md
    assert md.count("| id | paper statement |") >= 4  # two at a glance, two in the sections
    html = (reproduced / "report.html").read_text()
    assert "data:image/png;base64" in html and "missing figure" not in html
    for sub in ("acrobot", "disk-on-disk"):
        data = json.loads((reproduced / sub / "metrics.json").read_text())
        assert data["figures"]
        for name in data["figures"].values():  # every PNG has its vector copy beside it
            png = reproduced / sub / name
            assert png.stat().st_size > 10_000
            pdf = png.with_suffix(".pdf")
            assert pdf.read_bytes()[:5] == b"%PDF-"
    summary = json.loads((reproduced / "summary.json").read_text())
    assert summary["metadata"]["versions"]["jax"] and summary["metadata"]["wall_time_s"] > 0
    printed = (reproduced / "stdout.txt").read_text().splitlines()
    ids = []
    for name in ("acrobot", "disk-on-disk"):
        for c in summary[name]["claims"]:
            assert c["id"] and c["short"] and c["statement"] and c["verdict"]
            ids.append(c["id"])
            # one printed line per claim: its id, the short claim and the verdict
            assert any(line.split()[0] == c["id"] and c["short"] in line and line.rstrip().endswith(c["verdict"])
                       for line in printed)
        assert sum(summary[name]["tally"].values()) == len(summary[name]["claims"])
    assert len(ids) == len(set(ids))
    # theta = 0.0477 is a parameter value, not a claim
    assert not any("0.0477" in c["statement"] and "estimate" not in c["statement"]
                   for c in summary["disk-on-disk"]["claims"])
    assert summary["disk-on-disk"]["parameter_checks"][0]["name"] == "theta"


def test_acrobot_metrics_and_verdicts(reproduced):
    from idapbc.core import defaults

    data = json.loads((reproduced / "acrobot" / "metrics.json").read_text())
    assert data["convergence_tol"] == defaults.CONVERGENCE_TOL
    cases = data["cases"]
    assert set(cases) == {"no_friction", "friction", "adaptive"}
    for m in cases.values():
        for key in ("final_error", "settling_time", "control_energy", "max_abs_u", "storage_nonincreasing",
                    "storage_name"):
            assert key in m
        assert m["verdict"] in VERDICTS and m["long_horizon"]["verdict"] in VERDICTS
        # the settling time is computed from its stated definition (2% of the initial error)
        if m["long_horizon"]["verdict"] == "converged":
            assert m["long_horizon"]["settling_time"] is not None
    ad = cases["adaptive"]
    assert ad["storage_nonincreasing"] is True  # H_z (22) is a Lyapunov function
    assert ad["storage_name"].startswith("H_z") and cases["no_friction"]["storage_name"].startswith("Hd")
    claims = _claims(data)
    est_claim = claims["acrobot.prop1.estimate-converges"]
    close = abs(ad["final_estimate"][0] - data["r"]) <= 0.1 * data["r"]
    assert (est_claim["verdict"] == "reproduced") == (close and data["estimate_study"]["within_10_percent"]
                                                      == data["estimate_study"]["runs"])
    nf = claims["acrobot.nofriction.stabilises"]
    assert nf["horizon"] == data["long_t1"] and nf["outcome"] == cases["no_friction"]["long_horizon"]["verdict"]
    assert (nf["verdict"] == "reproduced") == (nf["outcome"] == "converged")
    conv = claims["acrobot.prop1.states-converge"]
    assert (conv["verdict"] == "reproduced") == (ad["long_horizon"]["verdict"] == "converged")
    if ad["long_horizon"]["verdict"] == "converged":
        assert ad["long_horizon"]["final_error"] <= defaults.CONVERGENCE_TOL
    shift = claims["acrobot.friction.steady-state-error"]
    assert (shift["verdict"] == "reproduced") == (
        "settled_elsewhere" in (cases["friction"]["long_horizon"]["verdict"],
                                cases["friction"]["other_reading"]["verdict_long"]))
    # Gamma = 20: its verdict, and where it settled is a minimum of Vd below Vd(q_e)
    g = data["gamma_large"]
    assert g["verdict"] in VERDICTS
    assert (claims["acrobot.prop1.gamma20"]["verdict"] == "reproduced") == (g["verdict"] == "converged")
    if g["verdict"] == "settled_elsewhere":
        assert g["Vd_minus_Vd_qe"] < 0 and g["critical_kind"] == "minimum"
        assert g["storage_final"] < g["storage_initial"]
    # friction margin: a verdict consistent with the linearisation's scan
    mg = data["friction_margin"]
    fd = claims["acrobot.friction-destabilises"]
    assert (fd["verdict"] == "reproduced") == (mg["critical"] is not None)
    if mg["critical"] is None:
        assert mg["max_real_part_max"] < 0
    cert = claims["acrobot.prop1.certificate"]
    assert (cert["verdict"] == "reproduced") == bool(ad["certificate"]["certificate_holds"])
    assert len(data["unmatched_friction"]) == 4


def test_disk_metrics_and_verdicts(reproduced):
    data = json.loads((reproduced / "disk-on-disk" / "metrics.json").read_text())
    cases = data["cases"]
    assert {"exact", "fixed", "prop2", "prop3"} <= set(cases)
    assert 0.0 <= cases["prop3"]["psi4"]["fraction_negative"] <= 1.0
    claims = _claims(data)
    est = cases["prop3"]["long_horizon"]["final_estimate"][0]
    claim = claims["disk.prop3.estimate-converges"]
    assert (claim["verdict"] == "reproduced") == (abs(est - data["theta"]) <= 0.1 * data["theta"])
    assert len(data["initial_conditions"]) >= 6 and len(data["gain_sensitivity"]) >= 4
    assert np.isfinite(data["printed_inertia"]["fixed"]["final_error"])
    for r in data["initial_conditions"] + data["gain_sensitivity"]:
        assert r["verdict"] in VERDICTS
    # the gains are a table of numbers, not dicts or SymPy strings
    for g in data["gains"]:
        assert isinstance(g["value"], float) and g["name"] and g["unit"]
    md = (reproduced / "disk-on-disk" / "report.md").read_text()
    assert "Matrix(" not in md and "{'gamma'" not in md
    # friction: the linearisation's critical value and the simulations above it agree
    fs = data["friction_study"]
    fd = claims["disk.friction-destabilises"]
    assert (fd["verdict"] == "reproduced") == (fs["critical"] is not None)
    cl, ad = fs["runs"]["classical"], fs["runs"]["adaptive"]
    assert cl["verdict"] in VERDICTS and ad["verdict"] in VERDICTS
    if fs["critical"] is not None and fs["friction"] > fs["critical"]:
        assert cl["verdict"] in ("diverging", "oscillating")  # linearly unstable there
    p1 = claims["disk.prop1.friction"]
    assert p1["horizon"] == ad["t1"] and p1["outcome"] == ad["verdict"]
    if ad["verdict"] == "not_settled":
        assert ad["horizon_needed"] is None or ad["horizon_needed"] > ad["t1"]
    if ad["verdict"] == "converged":
        assert ad["time_to_converge"] <= ad["t1"]
    # Prop. 3 row, and the certificate monitor of Props. 2 and 3
    p3l = cases["prop3"]["long_horizon"]
    row = claims["disk.prop3.asymptotic-stability"]
    assert row["outcome"] == p3l["verdict"]
    assert (row["verdict"] == "not reproduced") == (p3l["verdict"] != "converged")
    for key in ("prop2", "prop3"):
        c = claims[f"disk.{key}.certificate"]
        holds = [cases[key]["certificate"]["certificate_holds"]] + (
            [cases[key]["certificate_far"]["certificate_holds"]] if "certificate_far" in cases[key] else [])
        assert (c["verdict"] == "reproduced") == all(holds)
        for cert in (cases[key]["certificate"], cases[key].get("certificate_far") or {}):
            if cert.get("certificate_holds") is False:
                assert cert["message"].startswith("certificate") and cert["storage_max_rise"] > 0
    assert not any("0.0477" in c["statement"] and "estimate" not in c["statement"] for c in data["claims"])
    assert data["parameter_checks"][0]["matches"] == (round(data["theta"], 4) == 0.0477)


def test_torque_limited_swing_up_is_reported(reproduced):
    data = json.loads((reproduced / "acrobot" / "metrics.json").read_text())
    tq = data["torque_limits"]
    bound = tq["bound"]
    for run in tq["bounded"].values():
        assert run["peak_abs_u"] <= bound * (1 + 1e-12)     # the saturation is honoured
    best = tq["search"]["best"]
    assert best is not None and best["verdict"] == "converged"
    paper = tq["search"]["trials"][0]
    assert best["peak_abs_u"] <= paper["peak_abs_u"]       # the search never picks a larger peak
    # The report states the verdict each gain set actually got under the bound.
    md = (reproduced / "acrobot" / "report.md").read_text()
    assert "## Torque limits (not in the paper)" in md
    for run in tq["bounded"].values():
        assert run["verdict"] in md
