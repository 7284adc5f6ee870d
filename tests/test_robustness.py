"""Robustness margins (idapbc.analysis.robustness): friction destabilises the disk-on-disk's IDA-PBC."""

import json

import numpy as np
import pytest

import idapbc

if hasattr(idapbc, "configure"):
    idapbc.configure()

from idapbc import Plant
from idapbc.analysis.robustness import linearise, plot_eigenvalues, robustness, spectral_abscissa  # noqa: E402
from idapbc.control.controllers import make_controller  # noqa: E402
from idapbc.errors import ParameterError, SimulationInputError  # noqa: E402
from idapbc.runs import zoo  # noqa: E402


@pytest.fixture(scope="module")
def disk():
    e = zoo.get("disk-on-disk")
    return e, make_controller("ida-pbc", e.design())


@pytest.fixture(scope="module")
def disk_margin(disk):
    e, ctrl = disk
    return robustness(ctrl, Plant.of(e.model()), "friction", 0.0, 0.02, points=21)


def test_jacobians_agree(disk):
    e, ctrl = disk
    plant = Plant.of(e.model(), friction=0.01)
    A = linearise(ctrl, plant)["A"]
    A_sym = linearise(ctrl, plant, method="sympy")["A"]
    A_fd = linearise(ctrl, plant, method="fd")["A"]
    assert np.allclose(A, A_sym, rtol=1e-10, atol=1e-12)
    assert np.allclose(A, A_fd, rtol=1e-5, atol=1e-7)


def test_disk_critical_friction_is_a_hopf_crossing_confirmed_by_simulation(disk, disk_margin):
    r = disk_margin
    crit = r["critical"]
    assert r["stable_at_nominal"] and crit is not None and 0 < crit < 0.01  # friction 0.01 is past it
    assert r["critical_above"] == crit and r["critical_below"] is None
    assert r["crossing"]["kind"].startswith("complex pair")
    assert abs(r["crossing"]["eigenvalue"][0]) < 1e-6 and abs(r["crossing"]["eigenvalue"][1]) > 1e-3
    conf = r["confirm"]
    assert conf["agrees"], conf
    assert conf["stable_side"]["ratio"] < 1 < conf["unstable_side"]["ratio"]
    assert conf["stable_side"]["value"] < crit < conf["unstable_side"]["value"]
    json.dumps(r, allow_nan=False)
    assert plot_eigenvalues(r).axes


def test_critical_friction_agrees_with_independent_linearisation(disk, disk_margin):
    """Done-when of issue 10: within 2% of an independent linearisation (finite differences
    of a NumPy field built from the SymPy expressions)."""
    e, ctrl = disk
    crit = disk_margin["critical"]
    below = linearise(ctrl, Plant.of(e.model(), friction=0.98 * crit), method="fd")["eigenvalues"]
    above = linearise(ctrl, Plant.of(e.model(), friction=1.02 * crit), method="fd")["eigenvalues"]
    assert spectral_abscissa(below) < 0 < spectral_abscissa(above)
    indep = robustness(ctrl, Plant.of(e.model()), "friction", 0.0, 0.02, points=11, method="fd", confirm=False)
    assert indep["critical"] == pytest.approx(crit, rel=0.02)


def test_prop1_is_stable_at_the_destabilising_friction(disk):
    e, _ = disk
    af = make_controller("adaptive-friction", e.design())
    lin = linearise(af, Plant.of(e.model(), friction=0.01))
    ev = lin["eigenvalues"]
    assert lin["residual"] < 1e-12
    assert np.sum(np.abs(ev) < 1e-9) == 1  # the estimate direction: any r_hat at rest is an equilibrium
    assert spectral_abscissa(ev) < 0


def test_acrobot_not_destabilised_by_friction():
    e = zoo.get("acrobot")
    ctrl = make_controller("ida-pbc", e.design())
    r = robustness(ctrl, Plant.of(e.model()), "friction", 0.0, 10.0, points=11, confirm=False)
    assert r["critical"] is None and r["stable_at_nominal"]
    assert max(r["scan"]["max_real_part"]) < 0


def test_theta_mismatch_on_both_sides_of_nominal(disk):
    """Mismatch of the uncertain parameter: the crossing nearest the nominal value, from either side."""
    e, ctrl = disk
    plant = Plant.of(e.model())
    th = plant.value("theta")
    r = robustness(ctrl, plant, "theta", 0.1 * th, 5 * th, points=13, confirm=False)
    assert r["nominal"] == pytest.approx(th) and r["stable_at_nominal"]
    crit = r["critical"]
    assert crit is not None and crit > th
    ev_b = linearise(ctrl, plant.replace(theta=0.99 * crit), method="sympy")["eigenvalues"]
    ev_a = linearise(ctrl, plant.replace(theta=1.01 * crit), method="sympy")["eigenvalues"]
    assert spectral_abscissa(ev_b) < 0 < spectral_abscissa(ev_a)


def test_bad_inputs(disk):
    e, ctrl = disk
    with pytest.raises(ParameterError, match="no parameter"):
        robustness(ctrl, Plant.of(e.model()), "nope", 0.0, 1.0)
    with pytest.raises(SimulationInputError, match="hi > lo"):
        robustness(ctrl, Plant.of(e.model()), "friction", 1.0, 0.0)
    with pytest.raises(SimulationInputError, match="method"):
        linearise(ctrl, Plant.of(e.model()), method="bogus")


def test_prop1_equilibria_stable_while_the_uncompensated_friction_is_below_critical(disk, disk_margin):
    """At rest, Prop. 1's loop with estimate r_hat is the classical loop with friction r - r_hat
    (Psi2 r_hat cancels r_hat of it; r_hat' is quadratic in p): its equilibrium (q_e, 0, r_hat)
    loses stability exactly where r - r_hat reaches the classical critical friction."""
    from scipy.optimize import brentq

    e, _ = disk
    af = make_controller("adaptive-friction", e.design())
    plant = Plant.of(e.model(), friction=0.01)

    def absc(rhat):
        return linearise(af, plant, xi_e=[rhat])["max_real_part"]

    edge = brentq(absc, 0.0, 0.01, xtol=1e-10)
    assert edge == pytest.approx(0.01 - disk_margin["critical"], rel=1e-4)
