"""RealAIGym scores and protocol harness (idapbc.runs.realaigym), checked against hand computations,
against reference integrators and against scores the benchmark published for recorded runs.

The plant below is written here from the benchmark's documented equations
(double_pendulum ``docs/text/dynamics.rst``), in its convention (``q = 0`` hanging down, ``q2``
relative): ``M qdd = D u - C qd + G - F`` with the motor inertia in ``M`` and the friction
``F = b qd + cf atan(100 qd)``.  The actuation matrix ``D`` is applied by the harness
(``plant_input_mask``), so the plant takes both torques.
"""

from __future__ import annotations

import gzip
import hashlib
import math
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from idapbc.errors import DimensionError, ParameterError
from idapbc.runs.realaigym import harness as Hn
from idapbc.runs.realaigym import protocol as P
from idapbc.runs.realaigym import scores as S

DATA = Path(__file__).parent / "data" / "realaigym"
L1, L2 = 0.2, 0.3


def make_plant(p: Hn.PendulumParameters, calls: list | None = None):
    """``dx/dt`` of the double pendulum (dynamics.rst: mass, Coriolis, gravity, friction, motor inertia)."""

    def f(x, u):
        if calls is not None:
            calls.append(np.array(u, dtype=float))
        q1, q2, dq1, dq2 = x
        c2, s2 = math.cos(q2), math.sin(q2)
        h = p.m2 * p.l1 * p.r2
        M = np.array([[p.I1 + p.I2 + p.m2 * p.l1 ** 2 + 2 * h * c2 + p.gr ** 2 * p.Ir + p.Ir, p.I2 + h * c2 - p.gr * p.Ir],
                      [p.I2 + h * c2 - p.gr * p.Ir, p.I2 + p.gr ** 2 * p.Ir]])
        C = np.array([[-2 * h * s2 * dq2, -h * s2 * dq2], [h * s2 * dq1, 0.0]])
        s1, s12 = math.sin(q1), math.sin(q1 + q2)
        G = np.array([-p.m1 * p.g * p.r1 * s1 - p.m2 * p.g * (p.l1 * s1 + p.r2 * s12), -p.m2 * p.g * p.r2 * s12])
        F = np.array([p.b1 * dq1 + p.cf1 * math.atan(100 * dq1), p.b2 * dq2 + p.cf2 * math.atan(100 * dq2)])
        qdd = np.linalg.solve(M, np.asarray(u, dtype=float) - C @ np.array([dq1, dq2]) + G - F)
        return np.array([dq1, dq2, qdd[0], qdd[1]])

    return f


def zero_controller(x, t):
    return np.zeros(2)


# --------------------------------------------------------------------------- a hand-built trajectory

# Five samples 0.5 s apart.  Heights (l1 = 0.2, l2 = 0.3, line at 0.45 m): sample 0 and 4 hang
# down (-0.5), 1 and 3 have q1 = pi, q2 = +-0.5 (0.2 + 0.3 cos 0.5 = 0.463 > 0.45: up), sample 2
# has q1 = pi/2 (height 0: not up).  The last sample is down, but the benchmark's backward scan
# starts at the second-to-last one, so this is a success with swing-up time T[3] = 1.5.
T_H = np.array([0.0, 0.5, 1.0, 1.5, 2.0])
X_H = np.array([[0.0, 0.0, 1.0, 0.0],
                [np.pi, 0.5, 2.0, -1.0],
                [np.pi / 2, 0.0, 0.0, 3.0],
                [np.pi, -0.5, 1.0, 1.0],
                [0.0, 0.0, 0.0, 0.0]])
U_H = np.array([[2.0, 1.0], [0.0, -2.0], [-1.0, 0.5], [0.0, 3.0], [4.0, 7.0]])
# worked out by hand:
ENERGY_H = 2.5 * np.pi + 3.25  # |dq1 u1| = 2pi, 0, pi/2, 0; |dq2 u2| = 0.5, 1, 0.25, 1.5
INTEG_H = 0.5 * (3 + 2 + 1.5 + 3)  # (|u1| + |u2|) of rows 0-3 times 0.5 s
TCOST_H = 0.5 * (5 + 4 + 1.25 + 9)  # (u1^2 + u2^2) of rows 0-3 times 0.5 s
SMOOTH_H = math.sqrt(5.25) + math.sqrt(7.125)  # diff u1 = -2, -1, 1, 4; diff u2 = -3, 2.5, 2.5, 4
VCOST_H = 0.5 * (1 + 5 + 9 + 2)  # (dq1^2 + dq2^2) of rows 0-3 times 0.5 s


def test_end_effector_height_and_the_up_line():
    h = S.end_effector_height(X_H, L1, L2)
    np.testing.assert_allclose(h, [-0.5, 0.2 + 0.3 * math.cos(0.5), 0.0, 0.2 + 0.3 * math.cos(0.5), -0.5], atol=1e-15)
    assert S.is_up(X_H, L1, L2).tolist() == [False, True, False, True, False]
    # the line is 0.9 (l1 + l2) = 0.45 m and the comparison strict
    just = np.array([[np.pi, math.acos(0.25 / 0.3), 0, 0]])  # height 0.2 + 0.25 = 0.45
    assert S.end_effector_height(just, L1, L2)[0] == pytest.approx(0.45, abs=1e-15)
    assert not S.is_up(just + [[0, 1e-9, 0, 0]], L1, L2)[0]
    assert S.is_up(just - [[0, 1e-9, 0, 0]], L1, L2)[0]


def test_each_criterion_on_the_hand_built_trajectory():
    c = S.criteria(T_H, X_H, U_H, L1, L2, t_final=2.0)
    assert c.success == 1
    assert c.swingup_time == 1.5
    assert c.energy == pytest.approx(ENERGY_H, rel=1e-14)
    assert c.max_torque == 7.0
    assert c.integrated_torque == pytest.approx(INTEG_H, rel=1e-14)
    assert c.torque_cost == pytest.approx(TCOST_H, rel=1e-14)
    assert c.torque_smoothness == pytest.approx(SMOOTH_H, rel=1e-14)
    assert c.velocity_cost == pytest.approx(VCOST_H, rel=1e-14)
    # DT = 0, 0.5, 0.5, 0.5, 0.5; samples 1 and 3 up
    assert S.uptime(T_H, X_H, L1, L2) == 1.0
    # entries at t = 0.5 and 1.5: the second is not more than the 1 s dead time after the first
    assert S.number_of_swingups(T_H, X_H, L1, L2) == 1
    assert S.number_of_swingups(T_H, X_H, L1, L2, deadtime=0.9) == 2


def test_scores_on_the_hand_built_trajectory():
    c = S.criteria(T_H, X_H, U_H, L1, L2, t_final=2.0)
    v2 = 1 - (math.tanh(math.pi * 1.5 / 20) + math.tanh(math.pi * ENERGY_H / 60) + math.tanh(math.pi * TCOST_H / 20)
              + math.tanh(math.pi * SMOOTH_H / 0.1) + math.tanh(math.pi * VCOST_H / 400)) / 5
    assert S.score_v2(c) == pytest.approx(v2, rel=1e-14)
    v1 = 1 - (0.2 * 1.5 / 10 + 0.1 * 7 / 6 + 0.1 * ENERGY_H / 100 + 0.1 * INTEG_H / 60 + 0.1 * TCOST_H / 360
              + 0.2 * SMOOTH_H / 12 + 0.2 * VCOST_H / 1000)
    assert S.score_v1(c) == pytest.approx(v1, rel=1e-14)
    assert S.score_v3(T_H, X_H, L1, L2, t_final=2.0) == 0.5


def test_swingup_time_rules_of_the_benchmark_code():
    # the recording must reach 0.99 t_final
    assert S.swingup_time(T_H, X_H, L1, L2, t_final=10.0) == math.inf
    assert S.swingup_success(T_H, X_H, L1, L2, t_final=10.0) == 0
    assert S.swingup_time(T_H, X_H, L1, L2, t_final=2.0 / 0.99) == 1.5
    # second-to-last sample down: time T[-1], no success, even if the last sample is up
    x = X_H.copy()
    x[[3, 4]] = X_H[[4, 3]]
    assert S.swingup_time(T_H, x, L1, L2, t_final=2.0) == 2.0
    assert S.swingup_success(T_H, x, L1, L2, t_final=2.0) == 0
    # up from sample 1 on: the scan stops at index 1
    x = np.tile(X_H[1], (5, 1))
    assert S.swingup_time(T_H, x, L1, L2, t_final=2.0) == 0.5
    # first entry without the stay condition; inf if never up
    assert S.swingup_time(T_H, X_H, L1, L2, t_final=2.0, has_to_stay=False) == 0.5
    assert S.swingup_time(T_H, np.zeros((5, 4)), L1, L2, t_final=2.0, has_to_stay=False) == math.inf


def test_hanging_trajectory_has_no_success_and_scores_zero():
    t = np.arange(5000) * 0.002
    rng = np.random.default_rng(0)
    x = np.zeros((5000, 4))
    x[:, 0] = 0.3 * np.sin(3 * t)  # swinging, far below the line
    x[:, 2] = 0.9 * np.cos(3 * t)
    u = np.column_stack([np.zeros(5000), rng.normal(size=5000)])
    c = S.criteria(t, x, u, L1, L2)
    assert c.success == 0 and not S.is_up(x, L1, L2).any()
    assert S.score_v2(c) == 0.0 and S.score_v1(c) == 0.0
    assert S.score_v3(t, x, L1, L2) == 0.0


def test_resting_pendulum_under_the_harness_scores_zero():
    proto = P.NominalV2("acrobot")
    result, c, score = P.run_nominal_v2(make_plant(proto.parameters), zero_controller, proto)
    assert np.all(result.X == 0.0)  # the hanging equilibrium: not a single bit moves
    assert c.success == 0 and score == 0.0


# --------------------------------------------------------------------------- properties

@st.composite
def trajectories(draw):
    n = draw(st.integers(3, 40))
    seed = draw(st.integers(0, 2 ** 32 - 1))
    rng = np.random.default_rng(seed)
    t = np.cumsum(np.concatenate([[0.0], rng.uniform(0.01, 0.5, n - 1)]))
    x = rng.normal(scale=draw(st.sampled_from([0.5, 3.0, 30.0])), size=(n, 4))
    if draw(st.booleans()):  # end upright so that the swing-up succeeds
        x[-3:, 0] = np.pi + rng.normal(scale=0.05, size=3)
        x[-3:, 1] = rng.normal(scale=0.05, size=3)
    u = rng.normal(scale=draw(st.sampled_from([0.1, 2.0, 50.0])), size=(n, 2))
    return t, x, u


@settings(max_examples=60, deadline=None)
@given(trajectories())
def test_scores_lie_in_the_unit_interval_and_failure_scores_zero(traj):
    t, x, u = traj
    c = S.criteria(t, x, u, L1, L2, t_final=t[-1])
    for norm in (S.SIMULATION_V2, S.HARDWARE_V2, S.HARDWARE_PERTURBED_V2_ACROBOT):
        s = S.score_v2(c, norm)
        assert 0.0 <= s <= 1.0
        if c.success == 0:
            assert s == 0.0
        else:
            assert s > 0.0
    if c.success == 0:
        assert S.score_v1(c) == 0.0
    assert 0.0 <= S.score_v3(t, x, L1, L2, t_final=t[-1]) <= 1.0
    assert 0.0 <= S.uptime(t, x, L1, L2) <= t[-1]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(0, 1), min_size=6, max_size=6))
def test_robustness_score_is_the_mean_of_six_fractions_in_the_unit_interval(values):
    fam = dict(zip(S.ROBUSTNESS_FAMILIES, values))
    s = S.robustness_score_v2(fam)
    assert 0.0 <= s <= 1.0
    assert s == pytest.approx(sum(values) / 6)


def test_robustness_family_scoring_rules():
    # repeated families: a level passes with more than half of its runs
    levels = [[1] * 5 + [0] * 5, [1] * 6 + [0] * 4, [1] * 10]
    assert S.robustness_family_score(levels, repeated=True) == pytest.approx(2 / 3)
    assert S.robustness_family_score([1, 0, 0, 1]) == 0.5
    with pytest.raises(DimensionError):
        S.robustness_family_score([1, 0], repeated=True)
    with pytest.raises(ParameterError):
        S.robustness_score_v2({"model": 1.0})
    # the family scores the benchmark published for the acrobot MC-PILCO entry
    # (real_ai_gym_leaderboard data/acrobot/robustness_v2/mcpilco/scores.yml) and its overall 0.241
    fam = {"model": 19 / 210, "measurement_noise": 2 / 21, "u_noise": 4 / 21, "u_responsiveness": 11 / 21,
           "delay": 1 / 21, "perturbation": 25 / 50}
    published = {"model": 0.09047619047619047, "measurement_noise": 0.09523809523809523, "u_noise": 0.19047619047619047,
                 "u_responsiveness": 0.5238095238095238, "delay": 0.047619047619047616, "perturbation": 0.5}
    assert fam == pytest.approx(published, rel=1e-15)
    assert round(S.robustness_score_v2(fam), 3) == 0.241


def test_robustness_success_wraps_the_final_angles():
    assert S.robustness_success([3 * np.pi + 0.3, 0.0, 0.0, 0.0])
    assert S.robustness_success([np.pi, 2 * np.pi - 0.3, 0.9, -0.9])
    assert not S.robustness_success([np.pi, 0.36, 0.0, 0.0])
    assert not S.robustness_success([np.pi, 0.0, 1.0, 0.0])  # strict
    assert not S.robustness_success([0.0, 0.0, 0.0, 0.0])


def test_bad_shapes_are_refused():
    with pytest.raises(DimensionError):
        S.criteria(T_H, X_H[:, :3], U_H, L1, L2)
    with pytest.raises(DimensionError):
        S.energy(X_H, U_H[:-1])
    with pytest.raises(ParameterError):
        S.is_up(X_H, -0.2, 0.3)


# --------------------------------------------------------------------------- published scores

def _load_hardware(name: str):
    raw = gzip.decompress((DATA / name).read_bytes())
    header = raw.split(b"\n", 1)[0].decode().split(",")
    a = np.loadtxt(raw.decode().splitlines()[1:], delimiter=",")
    col = {h: i for i, h in enumerate(header)}
    t = a[:, col["time"]]
    x = a[:, [col["pos_meas1"], col["pos_meas2"], col["vel_meas1"], col["vel_meas2"]]]
    u = a[:, [col["tau_con1"], col["tau_con2"]]]
    return raw, t, x, u


# real_ai_gym_leaderboard data/{robot}/real_system/MC-PILCO/experiment01/scores_v2.csv and scores.csv:
# success, swing-up time, energy, torque cost, torque smoothness, velocity cost, v2 score; then
# max. torque, integrated torque and v1 score.
PUBLISHED = {
    "acrobot": ("b3ea48b9249b19a89002989ed974407b7ef12532",
                (1.0, 1.5255897045135498, 18.55457783434686, 12.714985990052758, 0.6729487057627639,
                 121.58189418959351, 0.4819483865983839),
                (4.998836539629703, 7.388897749597642, 0.8162407250121337)),
    "pendubot": ("7eef827a0e46cf62e28864a355a86c6d9f65a582",
                 (1.0, 1.3721065521240234, 11.691982558060378, 9.247057619780913, 0.536432089618087,
                  84.22068426778098, 0.5964209018036564),
                 (4.993721278990951, 5.143934330714412, 0.8407106757346225)),
}


@pytest.mark.parametrize("robot", ["acrobot", "pendubot"])
def test_published_hardware_scores_are_recomputed(robot):
    raw, t, x, u = _load_hardware(f"{robot}_mcpilco_hardware_experiment01.csv.gz")
    blob, v2_row, v1_row = PUBLISHED[robot]
    assert hashlib.sha1(b"blob %d\0" % len(raw) + raw).hexdigest() == blob  # the file the scores belong to
    c = S.criteria(t, x, u, L1, L2)
    mine = (c.success, c.swingup_time, c.energy, c.torque_cost, c.torque_smoothness, c.velocity_cost,
            S.score_v2(c, S.HARDWARE_V2))
    np.testing.assert_allclose(mine, v2_row, rtol=1e-12)
    np.testing.assert_allclose((c.max_torque, c.integrated_torque, S.score_v1(c, S.SIMULATION_V1)), v1_row, rtol=1e-12)


_BOARD = os.environ.get("REALAIGYM_LEADERBOARD_DIR")


@pytest.mark.skipif(not _BOARD, reason="set REALAIGYM_LEADERBOARD_DIR to a checkout of real_ai_gym_leaderboard")
@pytest.mark.parametrize("robot", ["acrobot", "pendubot"])
def test_published_simulation_v2_scores_are_recomputed(robot):
    root = Path(_BOARD) / "data" / robot / "simulation_v2"
    entries = sorted(p for p in root.iterdir() if (p / "sim_swingup.csv").is_file())
    assert entries
    for entry in entries:
        a = np.loadtxt(entry / "sim_swingup.csv", delimiter=",", skiprows=1)
        c = S.criteria(a[:, 0], a[:, 1:5], a[:, 5:7], L1, L2)
        pub = np.loadtxt(entry / "scores.csv", delimiter=",", skiprows=1)
        mine = (c.success, c.swingup_time, c.energy, c.torque_cost, c.torque_smoothness, c.velocity_cost, S.score_v2(c))
        np.testing.assert_allclose(mine, pub, rtol=1e-12, err_msg=str(entry))


# --------------------------------------------------------------------------- the RK4 harness

def _oscillator(x, u):
    # q'' = -K q + u, K = diag(4, 1): a smooth linear test problem with a closed-form solution
    return np.array([x[2], x[3], -4.0 * x[0] + u[0], -1.0 * x[1] + u[1]])


def _oscillator_exact(x0, u, t):
    out = []
    for j, w in ((0, 2.0), (1, 1.0)):
        qs = u[j] / w ** 2
        q = qs + (x0[j] - qs) * math.cos(w * t) + x0[2 + j] / w * math.sin(w * t)
        v = -(x0[j] - qs) * w * math.sin(w * t) + x0[2 + j] * math.cos(w * t)
        out.append((q, v))
    return np.array([out[0][0], out[1][0], out[0][1], out[1][1]])


def test_rk4_harness_converges_with_order_four():
    x0, u = (0.3, -0.7, 0.5, 0.2), np.array([0.5, -0.3])
    errors = []
    for dt in (0.08, 0.04, 0.02, 0.01):
        st_ = Hn.SimulatorSettings(dt=dt, t_final=2.0, x0=x0, torque_limit=(1.0, 1.0))
        res = Hn.simulate(_oscillator, lambda x, t: u, st_)
        n = res.U.shape[0]
        errors.append(np.max(np.abs(res.X[-1] - _oscillator_exact(x0, u, n * dt))))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 3.8) & (orders < 4.2)), (errors, orders)


def test_rk4_harness_agrees_with_solve_ivp_on_the_free_pendulum():
    from scipy.integrate import solve_ivp

    f = make_plant(Hn.benchmark_parameters("acrobot"))
    x0 = (2.5, -1.0, 0.0, 3.0)  # a fast free swing (up to 20 rad/s)
    errors = []
    for dt in (0.002, 0.001):
        res = Hn.simulate(f, zero_controller, Hn.SimulatorSettings(dt=dt, t_final=2.0, x0=x0, torque_limit=(6.0, 6.0)))
        # while t < 2 with t accumulated: 1000 steps of 2 ms, but 2001 of 1 ms (t = 1.99999... after 2000)
        assert res.U.shape[0] == {0.002: 1000, 0.001: 2001}[dt]
        ref = solve_ivp(lambda t, x: f(x, np.zeros(2)), (0.0, res.T[-1]), x0, method="DOP853",
                        rtol=1e-10, atol=1e-12, t_eval=res.T)
        assert ref.success
        errors.append(np.max(np.abs(res.X - ref.y.T)))
    # the benchmark's step (2 ms) is within 1e-5 of the reference over 2 s, and the gap is RK4's
    # own truncation error: it shrinks about 16-fold when the step is halved
    assert errors[0] < 1e-5, errors
    assert errors[1] * 12 < errors[0], errors


def test_harness_reproduces_the_first_step_of_a_published_run():
    # real_ai_gym_leaderboard data/acrobot/simulation_v2/ilqr_tvlqr/sim_swingup.csv, rows t = 0 and t = 0.002
    proto = P.NominalV2("acrobot")
    res = Hn.simulate(make_plant(proto.parameters), lambda x, t: [0.0, -1.090207556052498195],
                     Hn.SimulatorSettings(t_final=0.002, torque_limit=(0.0, 6.0)))
    np.testing.assert_allclose(res.X[1], [9.652986505312278575e-05, -2.000964303147821557e-04,
                                          9.652696601510503405e-02, -2.000906426488316681e-01], rtol=1e-13, atol=0)
    assert res.T[1] == 0.002


def test_controller_runs_at_500_hz_and_the_torque_is_held_over_each_step():
    calls = []
    times = []
    f = make_plant(Hn.benchmark_parameters("acrobot"), calls)

    def controller(x, t):
        times.append(t)
        return [0.0, math.sin(7 * t)]

    res = Hn.simulate(f, controller, P.NominalV2("acrobot").settings())
    assert res.controller_calls == 5000 == len(times)  # 10 s at dt = 0.002
    assert np.array_equal(times, res.T[:-1])
    assert np.allclose(np.diff(times), 0.002, atol=1e-12)
    applied = np.asarray(calls).reshape(5000, 4, 2)  # four RK4 stages per step
    assert np.all(applied == applied[:, :1, :])
    assert np.array_equal(applied[:, 0, :], res.U)
    # applied = last + 1.0 * (u - last): the command up to rounding
    np.testing.assert_allclose(res.U[:, 1], np.sin(7 * res.T[:-1]), rtol=0, atol=1e-15)
    # the benchmark has no separate controller rate: controller_dt = dt is the same run
    same = Hn.simulate(f, lambda x, t: [0.0, math.sin(7 * t)],
                      Hn.SimulatorSettings(torque_limit=(0.0, 6.0), controller_dt=0.002))
    assert np.array_equal(same.X, res.X)


def test_a_slower_controller_is_held_between_its_samples():
    res = Hn.simulate(_oscillator, lambda x, t: [0.0, math.cos(t)],
                     Hn.SimulatorSettings(t_final=1.0, torque_limit=(1.0, 1.0), controller_dt=0.01))
    assert res.controller_calls == 100
    blocks = res.U[:, 1].reshape(100, 5)
    assert np.all(blocks == blocks[:, :1])
    with pytest.raises(ParameterError):
        Hn.SimulatorSettings(controller_dt=0.003)


def test_measurement_delay_and_noise_follow_the_simulator():
    f = _oscillator
    ctl = lambda x, t: [0.3 * math.sin(t), 0.1]  # noqa: E731
    x0 = (0.1, 0.2, 0.3, 0.4)
    base = Hn.SimulatorSettings(t_final=0.2, x0=x0, torque_limit=(1.0, 1.0))
    res = Hn.simulate(f, ctl, base)
    assert np.array_equal(res.X_meas, res.X[:-1])
    # 4 ms: int(0.004 / 0.002) + 1 = 3 recorded states back, i.e. the state two steps ago
    pv = Hn.simulate(f, ctl, Hn.SimulatorSettings(t_final=0.2, x0=x0, torque_limit=(1.0, 1.0), delay=0.004,
                                                 delay_mode="posvel"))
    idx = np.maximum(np.arange(pv.X_meas.shape[0]) - 2, 0)
    assert np.array_equal(pv.X_meas, pv.X[idx])
    v = Hn.simulate(f, ctl, Hn.SimulatorSettings(t_final=0.2, x0=x0, torque_limit=(1.0, 1.0), delay=0.004,
                                                delay_mode="vel"))
    assert np.array_equal(v.X_meas[:, :2], v.X[:-1, :2]) and np.array_equal(v.X_meas[:, 2:], v.X[idx, 2:])
    # the random draws per step: 4 for the measurement, 2 for the torque, 4 for the process noise
    sig = (0.0, 0.0, 0.5, 0.5)
    noisy = Hn.simulate(f, ctl, Hn.SimulatorSettings(t_final=0.01, x0=x0, torque_limit=(1.0, 1.0), meas_noise_sigmas=sig),
                       rng=np.random.RandomState(7))
    draws = np.random.RandomState(7).normal(size=(5, 10))
    np.testing.assert_allclose(noisy.X_meas - noisy.X[:-1], draws[:, :4] * np.array(sig), rtol=0, atol=1e-15)


def test_motor_response_clip_perturbation_and_passive_joint():
    calls = []
    rec = lambda x, u: (calls.append(np.array(u)), _oscillator(x, u))[1]  # noqa: E731
    pert = np.zeros((2, 100))
    pert[:, 3] = [0.7, 2.0]
    st_ = Hn.SimulatorSettings(t_final=0.02, torque_limit=(0.0, 6.0), plant_input_mask=(0.0, 1.0), u_responsiveness=0.5)
    res = Hn.simulate(rec, lambda x, t: [5.0, 10.0], st_, perturbation=pert)
    # u_k = u_{k-1} + 0.5 (10 - u_{k-1}), clipped at 6; the perturbation is added after the clip
    assert res.U[0, 1] == 5.0 and res.U[1, 1] == 6.0 and res.U[2, 1] == 6.0
    assert res.U[3, 1] == 6.0 + 2.0 and res.U[4, 1] == 6.0
    # the passive joint is clipped to 0; its perturbation is recorded but does not reach the plant
    assert res.U[3, 0] == 0.7 and np.all(np.delete(res.U[:, 0], 3) == 0.0)
    assert all(c[0] == 0.0 for c in calls)


def test_perturbation_profiles_have_the_benchmark_ranges():
    spec = Hn.PerturbationSpec()
    rs = np.random.RandomState(3)
    for _ in range(20):
        arr, mu, sigma, amp = Hn.gaussian_perturbations(10.0, 0.002, spec, rng=rs)
        assert arr.shape == (2, 5000)
        assert np.all((sigma >= 0.05) & (sigma <= 0.1))
        assert np.all((np.abs(amp) >= 0.5) & (np.abs(amp) <= 5.0))
        m = np.sort(mu.ravel())
        assert m[0] >= 1.0 and np.all(np.diff(m) >= 1.0) and m[-1] <= 10.0 - 1.0 + 1e-12
        assert np.max(np.abs(arr)) <= 5.0 * 3


# --------------------------------------------------------------------------- protocols

def test_protocol_settings_of_the_leaderboards():
    for robot, tl in (("acrobot", (0.0, 6.0)), ("pendubot", (6.0, 0.0))):
        p = Hn.benchmark_parameters(robot)
        assert p.torque_limit == tl and p.Ir == p.b1 == p.b2 == p.cf1 == p.cf2 == 0.0
        nom = P.NominalV2(robot)
        s = nom.settings()
        assert (s.dt, s.t_final, s.x0, s.torque_limit, s.plant_input_mask) == (0.002, 10.0, (0, 0, 0, 0), tl, (1, 1))
        rob = P.RobustnessV2(robot).base_settings()
        assert rob.plant_input_mask == (float(tl[0] != 0), float(tl[1] != 0))
        assert hash(nom) == hash(P.NominalV2(robot))  # frozen and hashable
        v3 = P.GlobalResetV3(robot)
        assert (v3.t_final, v3.n_resets, v3.reset_length, v3.settings().torque_limit) == (60.0, 15, 0.2, (6.0, 6.0))


def test_robustness_grids_have_the_benchmark_counts_and_values():
    rob = P.RobustnessV2("acrobot")
    counts = {}
    for case in rob.cases():
        counts[case.family] = counts.get(case.family, 0) + 1
    assert counts == {"model": 210, "measurement_noise": 210, "u_noise": 210, "u_responsiveness": 21,
                      "delay": 21, "perturbation": 50}
    assert rob.simulation_count() == 722
    for name in P.MODEL_PARAMETERS:
        assert rob.model_values(name).shape == (21,)
    p = rob.parameters
    np.testing.assert_allclose(rob.model_values("m1r1")[[0, 10, 20]], [0.75 * p.m1 * p.r1, p.m1 * p.r1, 1.25 * p.m1 * p.r1])
    # values from the benchmark's own record (real_ai_gym_leaderboard data/acrobot/robustness_v2/mcpilco/
    # benchmark_parameters.yml)
    assert rob.model_values("m1r1")[0] == pytest.approx(0.07851903453465406, rel=1e-15)
    assert rob.model_values("m2r2")[20] == pytest.approx(0.19994165238746148, rel=1e-15)
    assert rob.model_values("I2")[0] == pytest.approx(0.038152386096054425, rel=1e-15)
    np.testing.assert_allclose(rob.model_values("b1")[[0, 20]], [-0.1, 0.1])
    np.testing.assert_allclose(rob.model_values("cf2")[[0, 20]], [-0.2, 0.2])
    np.testing.assert_allclose(rob.model_values("Ir")[[1, 20]], [5e-6, 1e-4])
    np.testing.assert_allclose(rob.delays()[:3], [0.0, 0.002, 0.004])
    np.testing.assert_allclose(rob.u_responsivenesses()[[0, 1, 20]], [0.1, 0.195, 2.0])
    np.testing.assert_allclose(rob.u_noise_sigmas()[[1, 20]], [0.055, 1.1])
    np.testing.assert_allclose(rob.meas_noise_sigmas()[[1, 20]], [0.025, 0.5])
    # m1r1 moves r1 at fixed m1; noise only on the velocities and on the actuated joint
    case = next(c for c in rob.cases(["model"]) if c.parameter == "m1r1")
    assert case.parameters.m1 == p.m1 and case.parameters.r1 == pytest.approx(0.75 * p.r1)
    noise = next(c for c in rob.cases(["measurement_noise"]) if c.level == 20)
    assert noise.settings.meas_noise_sigmas == (0.0, 0.0, 0.5, 0.5)
    unoise = next(c for c in rob.cases(["u_noise"]) if c.level == 20)
    assert unoise.settings.u_noise_sigmas == (0.0, 1.1)
    delay = next(c for c in rob.cases(["delay"]) if c.level == 1)
    assert (delay.settings.delay, delay.settings.delay_mode) == (0.002, "posvel")


def test_robustness_runner_scores_all_or_nothing():
    spec = Hn.PerturbationSpec(repetitions=2, per_joint=1, min_t_dist=0.005)
    rob = P.RobustnessV2("pendubot", t_final=0.02, n_var=3, repetitions=2, perturbation=spec)
    still = lambda p: (lambda x, u: np.zeros(4))  # noqa: E731 - nothing moves
    at_goal = P.run_robustness_v2(still, lambda: zero_controller, replace(rob, x0=(np.pi, 0.0, 0.0, 0.0)),
                                  rng=np.random.RandomState(0))
    assert at_goal["score"] == 1.0 and set(at_goal["families"]) == set(S.ROBUSTNESS_FAMILIES)
    hanging = P.run_robustness_v2(still, lambda: zero_controller, rob, rng=np.random.RandomState(0))
    assert hanging["score"] == 0.0
    assert sum(len(v) for lv in hanging["successes"].values() for v in lv.values()) == rob.simulation_count() == 50


def test_v3_reset_schedule_and_wrapper():
    proto = P.GlobalResetV3("acrobot")
    w = P.GlobalResetController(zero_controller, proto, rng=np.random.RandomState(777))
    rs = np.random.RandomState(777)
    states = rs.uniform(0.0, 2 * np.pi, (151, 4)) - np.pi
    times = np.linspace(60 / 16, 60 - 60 / 16, 15) + 2.0 * (rs.random_sample(15) - 0.5)
    np.testing.assert_array_equal(w.reset_states[:, :2], states[:, :2])
    assert np.all(w.reset_states[:, 2:] == 0.0)
    np.testing.assert_array_equal(w.reset_times[:-1], times)
    assert w.reset_times[-1] == math.inf

    short = P.GlobalResetV3("acrobot", t_final=6.0, n_resets=1)
    result, wrapper, score = P.run_v3(make_plant(short.parameters), zero_controller, short, rng=np.random.RandomState(1))
    assert wrapper.reset_counter == 1 and len(wrapper.reset_intervals) == 1
    start, end = wrapper.reset_intervals[0]
    assert 2.0 <= start <= 4.0 and 0.2 - 1e-9 < end - start <= 0.2 + 2 * short.dt
    t = result.T[:-1]
    active = (t >= start) & (t < end)
    assert np.all(result.U[~active] == 0.0)  # the swing-up controller (zero) outside the reset
    assert np.all(np.abs(result.U[active]) <= 6.0) and np.any(result.U[active, 0] != 0.0)
    assert 0.0 <= score <= 1.0
    assert score == S.score_v3(*result.recorded()[:2], L1, L2, t_final=6.0)
