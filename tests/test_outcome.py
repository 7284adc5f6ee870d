"""Outcome verdicts (idapbc.analysis.outcome) and the certificate monitor (idapbc.analysis.monitor)."""

import json
import math

import numpy as np
import pytest

import idapbc

if hasattr(idapbc, "configure"):
    idapbc.configure()

from idapbc import Plant, simulate
from idapbc.analysis.outcome import VERDICTS, classify, classify_batch, outcome_for  # noqa: E402
from idapbc.analysis.outcome_evidence import slowest_mode  # noqa: E402
from idapbc.control.controllers import make_controller  # noqa: E402
from idapbc.core.defaults import CONVERGENCE_TOL  # noqa: E402
from idapbc.runs import zoo  # noqa: E402

ANGLES = (True, True)
QE = (0.0, 0.0)


def _traj(q, p, t):
    return np.column_stack([q, p])


# --------------------------------------------------------------------------- synthetic trajectories

def test_converged_exponential_decay():
    t = np.linspace(0, 20, 201)
    q = np.column_stack([0.5 * np.exp(-t), -0.3 * np.exp(-t)])
    p = -q
    S = np.sum(q ** 2 + p ** 2, axis=1)
    out = classify(t, _traj(q, p, t), S, QE, ANGLES)
    assert out.verdict == "converged"
    # the error max(|q|, |p|) drops below tol at t = ln(0.583 / tol)
    expected = math.log(np.hypot(0.5, 0.3) / CONVERGENCE_TOL)
    assert abs(out.time_to_converge - expected) <= t[1] - t[0]
    assert out.storage_max_increase == 0.0
    assert out.format().startswith("converged")


def test_angles_are_wrapped():
    t = np.linspace(0, 10, 101)
    q = np.column_stack([2 * np.pi + 0.2 * np.exp(-2 * t), np.zeros_like(t)])
    p = np.zeros_like(q)
    S = 0.2 * np.exp(-2 * t)
    assert classify(t, _traj(q, p, t), S, QE, ANGLES).verdict == "converged"
    # Not an angle: 2 pi away is far from the target.
    assert classify(t, _traj(q, p, t), S, QE, (False, False)).verdict != "converged"


def test_unsettled_storage_blocks_converged():
    t = np.linspace(0, 10, 101)
    q = np.full((t.size, 2), 1e-3)
    p = np.zeros_like(q)
    S = np.linspace(1.0, 0.0, t.size)  # still falling at the end at the same rate
    out = classify(t, _traj(q, p, t), S, QE, ANGLES)
    assert out.verdict != "converged" and out.detail["storage_settled"] is False


def test_settled_elsewhere_at_a_minimum_of_vd(acrobot_design):
    from scipy.optimize import root

    from idapbc.design.critical_points import vd_functions

    _f, g, h, *_ = vd_functions(acrobot_design)
    qc = root(g, [-5.95, 9.6], jac=h).x
    t = np.linspace(0, 60, 301)
    q = qc + np.outer(np.exp(-t), [0.5, -0.5])
    p = np.outer(np.exp(-t), [0.1, 0.1])
    S = np.exp(-t)
    out = classify(t, _traj(q, p, t), S, (0.0, 0.0), ANGLES, design=acrobot_design)
    assert out.verdict == "settled_elsewhere"
    d = out.detail
    assert d["critical_kind"] == "minimum" and d["critical_point_of_Vd"]
    assert np.allclose(d["point"], qc, atol=1e-6)
    assert d["Vd_minus_Vd_qe"] < 0  # lower than the target: q_e is only a local minimum
    json.dumps(out.to_dict(), allow_nan=False)


def test_at_rest_away_from_critical_point_is_not_settled_elsewhere(acrobot_design):
    t = np.linspace(0, 10, 101)
    q = np.tile([0.5, 0.3], (t.size, 1))  # at rest but grad Vd != 0 there
    p = np.zeros_like(q)
    out = classify(t, _traj(q, p, t), np.full(t.size, 1.0), QE, ANGLES, design=acrobot_design)
    assert out.verdict == "not_settled"
    assert out.detail["rest_point_check"]["newton_step"] > CONVERGENCE_TOL


def test_diverging_from_status_and_from_growth():
    t = np.linspace(0, 10, 101)
    q = np.column_stack([0.1 * np.exp(0.5 * t), np.zeros_like(t)])
    p = np.zeros_like(q)
    S = q[:, 0] ** 2
    assert classify(t, _traj(q, p, t), S, QE, (False, False)).verdict == "diverging"
    x = _traj(q, p, t)
    x[60:] = np.nan
    out = classify(t, x, np.where(np.isnan(x[:, 0]), np.nan, S), QE, ANGLES, status="diverged")
    assert out.verdict == "diverging" and "diverged" in out.detail["reason"]


def test_oscillating_and_not_settled():
    t = np.linspace(0, 100, 1001)
    q = np.column_stack([0.1 * np.cos(2 * t), 0.05 * np.sin(2 * t)])
    p = np.column_stack([-0.2 * np.sin(2 * t), 0.1 * np.cos(2 * t)])
    S = np.full(t.size, 0.01)
    assert classify(t, _traj(q, p, t), S, QE, ANGLES).verdict == "oscillating"
    # The same oscillation decaying with a time constant of 50 s: not settled by t = 100.
    tau = 50.0
    qd, pd = q * np.exp(-t / tau)[:, None], p * np.exp(-t / tau)[:, None]
    eigs = [-1 / tau + 2j, -1 / tau - 2j, -3.0, 0.0]
    out = classify(t, _traj(qd, pd, t), S * np.exp(-2 * t / tau), QE, ANGLES, jacobian_eigs=eigs)
    assert out.verdict == "not_settled"
    assert out.detail["slowest_time_constant"] == pytest.approx(tau)
    err_end = max(np.linalg.norm(qd[-1]), np.linalg.norm(pd[-1]))
    assert out.detail["horizon_needed"] == pytest.approx(100 + tau * math.log(err_end / CONVERGENCE_TOL))
    assert "time constant" in out.format()


def test_slowest_mode_ignores_structural_zeros():
    m = slowest_mode([0.0, -0.1 + 1j, -0.1 - 1j, -5.0])
    assert m["time_constant"] == pytest.approx(10.0) and m["structural_zeros"] == 1 and m["stable"]
    assert slowest_mode([0.2, -1.0])["stable"] is False


def test_failed_and_batch_tally():
    t = np.linspace(0, 1, 11)
    x = np.zeros((11, 4))
    assert classify(t, x, np.zeros(11), QE, ANGLES, status="max_steps").verdict == "failed"
    y = np.stack([np.column_stack([np.outer(np.exp(-5 * t), [1, 1]), np.zeros((11, 2))]),
                  np.column_stack([np.outer(np.exp(t), [1, 1]), np.zeros((11, 2))])])
    S = np.sum(y ** 2, axis=-1)
    res = classify_batch(t, y, S, QE, (False, False), statuses=["success", "success"])
    assert set(res["tally"]) <= set(VERDICTS) and sum(res["tally"].values()) == 2
    assert list(res["verdicts"]) == [o.verdict for o in res["outcomes"]]
    with pytest.raises(ValueError):
        classify(t, x[:, :3], np.zeros(11), QE, ANGLES)


# --------------------------------------------------------------------------- the runs

def test_disk_ida_pbc_with_friction_diverges_and_monitor_flags_it():
    """issue 10: disk-on-disk, ida-pbc, friction 0.01, t1 = 100 must not be 'converged'."""
    from idapbc.analysis.monitor import monitor_solution

    e = zoo.get("disk-on-disk")
    ctrl = make_controller("ida-pbc", e.design())
    plant = Plant.of(e.model(), friction=0.01)
    sol = simulate(plant, ctrl, e.x0, 100.0)
    out = outcome_for(sol, ctrl)
    assert out.verdict == "diverging", out.format()
    mon = monitor_solution(sol, ctrl, plant)
    assert not mon["certificate_holds"] and mon["message"].startswith("certificate violated from t =")
    assert mon["storage_max_rise"] > 100 * sol.Hd[0]
    assert any("does not hold" in n for n in mon["notes"])
    from idapbc.analysis.summary import run_summary

    summ = run_summary(sol, ctrl, plant)
    json.dumps(summ, allow_nan=False)
    assert summ["outcome"]["verdict"] == "diverging" and summ["certificate"]["certificate_holds"] is False
    assert "series" not in summ["certificate"]


@pytest.mark.slow
def test_disk_ida_pbc_without_friction_is_certified_and_converges():
    from idapbc.analysis.monitor import monitor_solution

    e = zoo.get("disk-on-disk")
    ctrl = make_controller("ida-pbc", e.design())
    plant0 = Plant.of(e.model())
    sol0 = simulate(plant0, ctrl, e.x0, 100.0)
    mon0 = monitor_solution(sol0, ctrl, plant0)
    assert mon0["certificate_holds"], mon0["message"]
    assert mon0["claim_mismatch"] < 1e-9 and mon0["dHdt_measured_max"] <= 1e-12
    assert outcome_for(sol0, ctrl).verdict == "converged"


def test_acrobot_gamma_20_settles_elsewhere():
    """issue 10: acrobot, adaptive-friction, friction 2, gamma 20, t1 = 60."""
    e = zoo.get("acrobot")
    ctrl = make_controller("adaptive-friction", e.design(), **{**zoo.defaults("acrobot", "adaptive-friction"),
                                                             "gamma": 20.0})
    sol = simulate(Plant.of(e.model(), friction=2.0), ctrl, e.x0, 60.0)
    assert sol.success
    out = outcome_for(sol, ctrl)
    assert out.verdict == "settled_elsewhere", out.format()
    d = out.detail
    assert d["critical_kind"] == "minimum" and d["Vd_minus_Vd_qe"] < 0
    assert np.allclose(d["point"], [-5.955, 9.601], atol=5e-3)
    assert out.format().startswith("settled_elsewhere")


@pytest.mark.slow
def test_disk_adaptive_friction_with_friction_is_not_diverging():
    """issue 10: Prop. 1 restores what friction broke: not diverging at t1 = 100, converged later."""
    e = zoo.get("disk-on-disk")
    ctrl = make_controller("adaptive-friction", e.design())
    plant = Plant.of(e.model(), friction=0.01)
    sol = simulate(plant, ctrl, e.x0, 100.0)
    out = outcome_for(sol, ctrl, plant=plant)
    assert out.verdict == "not_settled", out.format()
    need = out.detail["horizon_needed"]
    assert need > 100
    longer = simulate(plant, ctrl, e.x0, float(need), samples=401)
    assert outcome_for(longer, ctrl, plant=plant).verdict == "converged"


@pytest.mark.slow
def test_prop3_monitor_flags_storage_increase():
    """issue 10: adaptive-potential-st from q = (pi/4, -pi/4): H_z increases."""
    from idapbc.analysis.monitor import monitor_solution

    e = zoo.get("disk-on-disk")
    ctrl = make_controller("adaptive-potential-st", e.design(), uncertain=e.uncertain,
                           **zoo.defaults("disk-on-disk", "adaptive-potential-st"))
    plant = Plant.of(e.model())
    sol = simulate(plant, ctrl, [np.pi / 4, -np.pi / 4, 0.0, 0.0], 100.0)
    mon = monitor_solution(sol, ctrl, plant)
    assert not mon["certificate_holds"]
    assert mon["message"].startswith("certificate violated from t =")
    assert mon["storage_max_rise"] > 0.25 * mon["storage_range"]
    # The rise is what the claim predicts: the measured dH/dt equals the claimed dissipation,
    # positive because the conditional block Gamma Psi4 Gamma is indefinite.
    assert mon["claim_mismatch"] < 1e-9
    assert mon["R_blocks"]["z3 (Gamma Psi4 Gamma)"]["min_eigenvalue"] < 0


@pytest.mark.slow
def test_prop2_on_disk_oscillates():
    e = zoo.get("disk-on-disk")
    ctrl = make_controller("adaptive-potential", e.design(), uncertain=e.uncertain)
    sol = simulate(Plant.of(e.model()), ctrl, e.x0, 100.0, samples=801)
    assert outcome_for(sol, ctrl).verdict == "oscillating"
