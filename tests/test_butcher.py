"""The C engine's Runge-Kutta coefficients and step control are data (idapbc.sim._butcher): checked
against diffrax's public tableaux and ``PIDController`` defaults, the exact Dormand-Prince rationals
and the order conditions."""

from fractions import Fraction

import diffrax
import numpy as np
import pytest

from idapbc.sim import _butcher


@pytest.mark.parametrize("name, cls", [("tsit5", diffrax.Tsit5), ("dopri5", diffrax.Dopri5)])
def test_tableaux_are_diffrax_public_tableaux(name, cls):
    tab = _butcher.tableau(name)
    ref = cls.tableau
    for i, row in enumerate(ref.a_lower):
        np.testing.assert_array_equal(tab.a[i, :len(row)], np.asarray(row, float))
        assert not tab.a[i, len(row):].any()
    np.testing.assert_array_equal(tab.b_error, np.asarray(ref.b_error, float))
    assert tab.error_order == cls().error_order(diffrax.ODETerm(lambda t, y, args: y))


def test_tableau_rows_sum_to_diffrax_stage_times_and_tsit5_dense_output_ends_on_b_sol():
    """Row sums of A are diffrax's stage times c; Tsit5's dense output at theta = 1 is the step's
    own solution weights (diffrax's ``b_sol``), at theta = 0 the step start."""
    for name, cls in (("tsit5", diffrax.Tsit5), ("dopri5", diffrax.Dopri5)):
        np.testing.assert_allclose(_butcher.tableau(name).a.sum(axis=1), np.asarray(cls.tableau.c, float), atol=1e-14)
    w = _butcher.tsit5_weights(np.array([0.0, 1.0]))
    np.testing.assert_allclose(w[:, 0], 0.0, atol=1e-15)
    np.testing.assert_allclose(w[:, 1], np.asarray(diffrax.Tsit5.tableau.b_sol, float), atol=1e-14)


def test_step_control_is_diffrax_pid_controller_defaults():
    """STEP_CONTROL (what the generated C integrator uses) is diffrax's public ``PIDController``
    defaults: pure integral control (pcoeff = dcoeff = 0), no step bounds, the RMS norm."""
    pid = diffrax.PIDController(rtol=1e-8, atol=1e-10)
    ctl = _butcher.STEP_CONTROL
    assert set(ctl) == {"safety", "factormin", "factormax", "icoeff"}
    assert (ctl["safety"], ctl["factormin"], ctl["factormax"], ctl["icoeff"]) == \
        (pid.safety, pid.factormin, pid.factormax, pid.icoeff)
    assert pid.pcoeff == 0 and pid.dcoeff == 0
    assert pid.dtmin is None and pid.dtmax is None and pid.norm.__name__ == "rms_norm"


def test_dopri5_is_dormand_prince():
    tab = _butcher.tableau("dopri5")
    exact = _butcher.DOPRI5_EXACT
    for i, row in enumerate(exact["a"]):
        np.testing.assert_allclose(tab.a[i, :len(row)], [float(Fraction(v)) for v in row], rtol=1e-15, atol=1e-16)
    b_err = [float(Fraction(b) - Fraction(bh)) for b, bh in zip(exact["b"], exact["b_hat"])]
    np.testing.assert_allclose(tab.b_error, b_err, rtol=1e-13, atol=1e-18)


@pytest.mark.parametrize("name", ["tsit5", "dopri5"])
def test_order_conditions_up_to_five(name):
    """b (the last stage row: FSAL) satisfies the order conditions of order 1..5 that do not
    need the full tree set: sum b = 1, sum b c^k = 1/(k+1)."""
    tab = _butcher.tableau(name)
    A = np.zeros((7, 7))
    A[1:, :] = tab.a
    c = A.sum(axis=1)
    b = tab.a[5]
    b = np.append(b[:6], 0.0)
    for k in range(5):
        assert np.isclose(b @ c ** k, 1 / (k + 1), rtol=0, atol=1e-12), k


def test_tsit5_dense_output_interpolates_the_step_ends():
    w0 = _butcher.tsit5_weights(np.array(0.0))
    w1 = _butcher.tsit5_weights(np.array(1.0))
    np.testing.assert_allclose(w0, 0.0, atol=1e-15)
    np.testing.assert_allclose(w1, np.append(_butcher.tableau("tsit5").a[5][:6], 0.0), atol=1e-12)
    # exact for y' = 1 at any theta: sum_i b_i(theta) = theta
    th = np.linspace(0, 1, 11)
    np.testing.assert_allclose(_butcher.tsit5_weights(th).sum(axis=0), th, atol=1e-13)


def test_clip_and_previous_float():
    t1 = np.float64(2.0)
    floor = t1
    for _ in range(_butcher.CLIP_ULPS):
        floor = _butcher.prev_float(floor)
    assert floor < t1 and np.isclose(floor, t1, rtol=1e-13)
    assert _butcher.clip_to_end(1.0, 2.0 - 1e-15, t1, floor, True) == t1
    assert _butcher.clip_to_end(1.0, 2.5, t1, floor, False) == 1.5
    assert _butcher.clip_to_end(1.0, 1.5, t1, floor, True) == 1.5
    assert _butcher.prev_float(np.float64(0.0)) < 0
