"""The Pendubot energy swing-up (idapbc.control.swingup), the swing-up/catch supervisor
(idapbc.control.supervisor) and our RealAIGym entry (idapbc.runs.realaigym.entry).

The symbolic identities and the torque bound run in the default tier; the supervisor and entry
runs need the benchmark Pendubot's IDA-PBC design and its certified catch region (about a minute
on first use, then the artefact cache) and are marked slow.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from idapbc.control.swingup import REALAIGYM_GAINS, EnergySwingUp, SwingUpGains
from idapbc.errors import DesignError, ParameterError
from idapbc.model.systems.pendubot import pendubot
from idapbc.runs.realaigym import entry as E
from idapbc.runs.realaigym import harness as H


@pytest.fixture(scope="module")
def swing():
    consts = E.two_link_constants(H.benchmark_parameters("pendubot"))
    return EnergySwingUp(pendubot(**consts), REALAIGYM_GAINS)


def _states(n, seed=0, vmax=15.0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-math.pi, math.pi, (n, 2)), rng.uniform(-vmax, vmax, (n, 2))])


def test_identities_are_proven_symbolically():
    # parameters c1..c5, g and the gains as symbols: the identities hold for every Pendubot
    res = EnergySwingUp(pendubot(), REALAIGYM_GAINS).verify()
    assert set(res) == {"energy_rate", "pfl", "storage_rate", "bounded_storage_rate", "phi_is_derivative"}
    for name, r in res.items():
        assert r.exact, (name, r)


def test_energy_rate_is_qd1_u_numerically(swing):
    # a short RK4 step of the model with u held: (E(t+h) - E(t)) / h against qd1 u at the midpoint
    h = 1e-5
    for x in _states(20, seed=1, vmax=5.0):
        q, qd = x[:2], x[2:]
        u = float(np.random.default_rng(int(1e6 * abs(x[0]))).uniform(-6, 6))

        def f(y, u=u):
            a1, a2 = swing.accelerations(y[:2], y[2:], u)
            return np.array([y[2], y[3], a1, a2])

        k1 = f(x)
        k2 = f(x + h / 2 * k1)
        k3 = f(x + h / 2 * k2)
        k4 = f(x + h * k3)
        y = x + h * (k1 + 2 * (k2 + k3) + k4) / 6
        rate = (swing.energy_error(y[:2], y[2:]) - swing.energy_error(q, qd)) / h
        mid = x + h / 2 * k1
        assert rate == pytest.approx(mid[2] * u, rel=1e-6, abs=1e-8)


def test_torque_bound_and_the_sign_argument(swing):
    g = swing.gains
    seen_bounded = seen_lost = 0
    for x in _states(2000, seed=2):
        q, qd = x[:2], x[2:]
        u, info = swing.law(q, qd)
        assert abs(u) <= g.u_max * (1 + 1e-12)
        # u = s u*, 0 < s <= 1: the bound scales dE/dt = qd1 u and never reverses it
        assert 0 < info["scale"] <= 1
        assert u == pytest.approx(info["scale"] * info["u_star"], rel=1e-12)
        assert np.sign(qd[0] * u) == np.sign(qd[0] * info["u_star"])
        # dW/dt = kE phi dE/dt + kD qd1 qdd1 + kP q1 qd1 equals -lam kV qd1^2
        a1, _ = swing.accelerations(q, qd, u)
        Et = info["energy_error"]
        phi = g.energy_scale * math.tanh(Et / g.energy_scale)
        q1 = (q[0] + math.pi) % (2 * math.pi) - math.pi
        wdot = g.k_energy * phi * qd[0] * u + g.k_d * qd[0] * a1 + g.k_p * q1 * qd[0]
        assert wdot == pytest.approx(-info["lam"] * g.k_v * qd[0] ** 2, rel=1e-8, abs=1e-9)
        # the decrease is lost only where no admissible torque keeps it
        infeasible = abs(info["u0"]) > g.u_max and qd[0] * info["u0"] < 0
        assert info["decreasing"] == (not infeasible)
        if info["scale"] < 1:
            seen_bounded += 1
            seen_lost += infeasible
    assert seen_bounded > 100 and 0 < seen_lost < seen_bounded  # both cases were exercised


def test_bad_gains_and_systems_are_refused_in_one_line():
    with pytest.raises(ParameterError, match="k_d must exceed"):
        EnergySwingUp(pendubot(), replace(REALAIGYM_GAINS, k_d=1e-4))
    with pytest.raises(ParameterError, match="k_v must be a positive"):
        SwingUpGains(1.0, 1.0, 1.0, 1.0, -1.0)
    with pytest.raises(ParameterError, match="predict"):
        EnergySwingUp(pendubot(), REALAIGYM_GAINS, predict=-1.0)
    from idapbc.model.systems.acrobot import acrobot

    with pytest.raises(DesignError, match="actuated at the first joint"):
        EnergySwingUp(acrobot(), REALAIGYM_GAINS)


def test_acrobot_is_refused_in_one_line():
    with pytest.raises(ParameterError, match="no catch design for the DFKI acrobot") as exc:
        E.check_robot("acrobot")
    assert "\n" not in str(exc.value)


# --------------------------------------------------------------------------- slow: the real runs

def _hd_along(entry, X):
    sup = entry.supervisor
    out = []
    for x in X:
        q = (E.wrap(x[0] - math.pi), E.wrap(x[1]))
        p = sup.momentum(q, x[2:])
        out.append((sup.storage(q, p), sup.region.contains(np.concatenate([q, p]))))
    return np.array([h for h, _ in out]), np.array([c for _, c in out])


@pytest.mark.slow
def test_nominal_v2_run_of_the_entry():
    run = E.run_nominal()
    c = run.criteria
    assert c.success == 1 and run.score > 0
    assert run.final_at_goal
    first = next(s for s in run.switches if s.mode == "catch")
    assert [s.mode for s in run.switches] == ["catch"]  # no chattering back to the swing-up
    region = E.catch_parts()[3]
    # the handover happened inside the certificate: Hd <= c and q in the set's component
    assert region.contains(np.concatenate([first.q, first.p])) and first.hd <= region.c
    assert 0 < first.t < 10
    assert c.max_torque <= 6.0


@pytest.mark.slow
def test_supervisor_never_switches_outside_the_certified_set():
    # pumping gain halved: the energy approaches E* but the state never enters {Hd <= c}
    weak = E.PendubotEntry(replace(REALAIGYM_GAINS, k_energy=0.5 * REALAIGYM_GAINS.k_energy))
    run = E.run_nominal(entry=weak)
    hd, inside = _hd_along(weak, run.result.X)
    c = weak.supervisor.level
    assert run.switches == [] and weak.supervisor.mode == "swing-up"
    assert not inside.any()
    assert hd.min() < 10 * c  # it came close (about 7 c) without entering
    sw = weak.swing
    x = run.result.X[-1]
    assert abs(sw.energy_error((E.wrap(x[0] - math.pi), x[1]), x[2:])) < 0.05


@pytest.mark.slow
def test_supervisor_refuses_an_uncertified_region():
    from idapbc.control.supervisor import Supervisor

    system, _design, controller, region, _ = E.catch_parts()
    sw = EnergySwingUp(system, REALAIGYM_GAINS)
    with pytest.raises(ParameterError, match="certified catch region"):
        Supervisor(sw, controller, object())
    with pytest.raises(ParameterError, match="exit_level"):
        Supervisor(sw, controller, region, exit_level=0.5 * region.c)
