"""simulate_batch: agreement with simulate, per-sample failures, parameter sweeps, inputs."""

import numpy as np
import pytest
import sympy as sp

from idapbc import ParameterError, Plant, SimulationInputError, Status, simulate
from idapbc.control.controllers import make_controller
from idapbc.runs import zoo
from idapbc.sim.batch import BatchSolution, fused_loop, simulate_batch


@pytest.fixture(scope="module")
def acrobot():
    entry = zoo.get("acrobot")
    design = entry.design()
    return entry.model(), design, make_controller("ida-pbc", design)


X0S = np.array([[0.5, 0.0, 0.0, 0.0], [-0.8, 0.3, 0.0, 0.0], [0.2, -0.1, 0.5, -0.2], [1.0, 0.0, 0.0, 0.0]])


@pytest.mark.parametrize("solver", ["tsit5", "dopri5"])
def test_batch_equals_simulate(acrobot, solver):
    model, _, ctrl = acrobot
    friction = np.array([0.0, 0.5, 1.5, 3.0])
    b = simulate_batch(Plant.of(model), ctrl, X0S, 10.0, param_values={"friction": friction}, solver=solver)
    assert isinstance(b, BatchSolution) and len(b) == 4
    assert np.all(b.success)
    np.testing.assert_array_equal(b.param("friction"), friction)
    for i in range(4):
        ref = simulate(Plant.of(model, friction=friction[i]), ctrl, X0S[i], 10.0, solver=solver)
        assert b.status[i] is ref.status is Status.SUCCESS
        assert b.steps[i] == ref.steps  # the same step sequence as diffrax
        np.testing.assert_allclose(b.t, ref.t, rtol=0, atol=1e-12)
        np.testing.assert_allclose(b.y[i], ref.x, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.u[i], ref.u, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(b.Hd[i], ref.Hd, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(b.H[i], ref.H, rtol=1e-9, atol=1e-9)
        one = b.solution(i)
        assert one.status is ref.status and one.steps == ref.steps and one.t_final == ref.t_final
        assert one.plant_values["friction"] == friction[i]


def test_friction_changes_the_plant(acrobot):
    """Same initial state, different friction: the trajectories differ exactly as simulate says."""
    model, _, ctrl = acrobot
    fr = np.array([0.0, 4.0])
    b = simulate_batch(Plant.of(model), ctrl, [0.5, 0.0, 0.0, 0.0], 5.0, param_values={"friction": fr})
    assert np.abs(b.y[0, -1] - b.y[1, -1]).max() > 1e-3
    for i in range(2):
        ref = simulate(Plant.of(model, friction=fr[i]), ctrl, [0.5, 0.0, 0.0, 0.0], 5.0)
        np.testing.assert_allclose(b.y[i], ref.x, atol=1e-9, rtol=0)


def test_mass_parameter_sweep(acrobot):
    model, _, ctrl = acrobot
    c2 = np.array([5.0, 5.3333, 6.0])
    b = simulate_batch(Plant.of(model), ctrl, [0.4, 0.0, 0.0, 0.0], 5.0, param_values={"c2": c2})
    for i in range(3):
        ref = simulate(Plant.of(model, values={"c2": c2[i]}), ctrl, [0.4, 0.0, 0.0, 0.0], 5.0)
        np.testing.assert_allclose(b.y[i], ref.x, atol=1e-9, rtol=0)


def test_one_diverging_sample_does_not_abort(acrobot):
    model, _, ctrl = acrobot
    x0s = np.array([[0.5, 0.0, 0.0, 0.0], [0.5, 0.0, 30.0, 0.0], [0.2, 0.0, 0.0, 0.0]])
    # |p| grows past 50 from the fast initial spin: that sample diverges, the others succeed
    b = simulate_batch(Plant.of(model), ctrl, x0s, 10.0, divergence=50.0)
    assert list(b.status) == [Status.SUCCESS, Status.DIVERGED, Status.SUCCESS]
    assert 0.0 < b.t_final[1] < 10.0 and b.t_final[0] == b.t_final[2] == 10.0
    assert np.all(np.isnan(b.y[1][b.t > b.t_final[1] + 1e-12]))
    assert "exceeded 50" in b.message(1)
    ref = simulate(Plant.of(model), ctrl, x0s[1], 10.0, divergence=50.0)
    assert ref.status is Status.DIVERGED and ref.steps == b.steps[1]
    assert b.t_final[1] == pytest.approx(ref.t_final, rel=1e-9)
    m = b.metrics()
    assert m["success"].tolist() == [True, False, True]
    assert np.isnan(m["settling_time"][1]) and np.isnan(m["max_abs_u"][1])


def test_nonfinite_field_is_its_own_status(acrobot):
    """A law that is NaN where q1 < -2: the sample starting there is NONFINITE, the other succeeds."""
    model, _, ctrl = acrobot
    q1 = ctrl.system.q[0]
    law = ctrl.with_laws(u=sp.Matrix([ctrl.u[0] + 1e-3 * sp.log(2 + q1)]))
    x0s = np.array([[-2.5, 0.0, 0.0, 0.0], [0.5, 0.0, 0.0, 0.0]])
    b = simulate_batch(Plant.of(model), law, x0s, 5.0, max_steps=2000)
    assert list(b.status) == [Status.NONFINITE, Status.SUCCESS]
    assert b.t_final[0] == 0.0 and np.all(np.isnan(b.y[0, 1:]))
    for i in range(2):
        ref = simulate(Plant.of(model), law, x0s[i], 5.0, max_steps=2000)
        assert ref.status is b.status[i] and ref.steps == b.steps[i]


def test_max_steps_is_per_sample(acrobot):
    model, _, ctrl = acrobot
    x0s = np.array([[0.5, 0.0, 0.0, 0.0], [0.5, 0.0, 300.0, 0.0]])  # the fast spin needs many more steps
    b = simulate_batch(Plant.of(model), ctrl, x0s, 5.0, max_steps=2000)
    assert b.status[0] is Status.SUCCESS and b.status[1] is Status.MAX_STEPS
    assert b.steps[1] == 2000 and b.t_final[1] < 5.0


def test_adaptive_estimate_error(acrobot):
    model, design, _ = acrobot
    ctrl = make_controller("adaptive-friction", design)
    fr = np.array([0.5, 2.0])
    b = simulate_batch(Plant.of(model), ctrl, [0.5, 0.0, 0.0, 0.0], 5.0, param_values={"friction": fr})
    assert b.uncertain_names == ("friction",)
    np.testing.assert_allclose(b.theta[:, 0], fr)
    np.testing.assert_allclose(b.metrics()["estimate_error"], np.abs(b.xi[:, -1, 0] - fr), rtol=1e-12)
    ref = simulate(Plant.of(model, friction=2.0), ctrl, [0.5, 0.0, 0.0, 0.0], 5.0)
    np.testing.assert_allclose(b.y[1], ref.x, atol=1e-9, rtol=0)


def test_diffrax_engine_and_chunks_agree(acrobot):
    model, _, ctrl = acrobot
    lanes = simulate_batch(Plant.of(model), ctrl, X0S, 5.0)
    vm = simulate_batch(Plant.of(model), ctrl, X0S, 5.0, engine="diffrax")
    chunked = simulate_batch(Plant.of(model), ctrl, X0S, 5.0, chunk_size=3, lanes=1, devices=1)
    assert lanes.engine == "lanes" and vm.engine == "diffrax"
    np.testing.assert_array_equal(lanes.steps, vm.steps)
    np.testing.assert_allclose(lanes.y, vm.y, atol=1e-9, rtol=0)
    np.testing.assert_allclose(lanes.y, chunked.y, atol=1e-12, rtol=0)


def test_specialised_and_generic_programs_agree(acrobot):
    model, _, ctrl = acrobot
    fr = np.array([0.3, 1.0])
    a = simulate_batch(Plant.of(model), ctrl, X0S[:2], 5.0, param_values={"friction": fr})
    b = simulate_batch(Plant.of(model), ctrl, X0S[:2], 5.0, param_values={"friction": fr}, specialize=False)
    np.testing.assert_allclose(a.y, b.y, atol=1e-10, rtol=0)
    assert fused_loop(Plant.of(model), ctrl, ("friction",)).varying == ("friction",)


def test_bad_inputs(acrobot):
    model, _, ctrl = acrobot
    plant = Plant.of(model)
    with pytest.raises(SimulationInputError, match="shape"):
        simulate_batch(plant, ctrl, np.zeros((2, 3)), 1.0)
    with pytest.raises(SimulationInputError, match="finite"):
        simulate_batch(plant, ctrl, [[np.nan, 0, 0, 0]], 1.0)
    with pytest.raises(ParameterError, match="no parameter 'mass'"):
        simulate_batch(plant, ctrl, X0S, 1.0, param_values={"mass": [1.0] * 4})
    with pytest.raises(ParameterError, match="nonnegative"):
        simulate_batch(plant, ctrl, X0S, 1.0, param_values={"friction": [0.0, -1.0, 0.0, 0.0]})
    with pytest.raises(SimulationInputError, match="disagree"):
        simulate_batch(plant, ctrl, X0S, 1.0, param_values={"friction": [0.0, 1.0]})
    with pytest.raises(SimulationInputError, match="t1"):
        simulate_batch(plant, ctrl, X0S, 0.0)
    with pytest.raises(SimulationInputError, match="lane engine"):
        simulate_batch(plant, ctrl, X0S, 1.0, solver="kvaerno5", engine="lanes")


def test_explicit_dt0_gives_the_same_steps_in_both_paths(acrobot):
    """Both integrators take ``dt0`` as their first step: with a non-default one they still agree
    step for step, and the trajectory differs from the default-dt0 one (dt0 is honoured)."""
    model, _, ctrl = acrobot
    x0 = X0S[2]
    b = simulate_batch(Plant.of(model), ctrl, x0, 2.0, dt0=0.137, samples=11)
    ref = simulate(Plant.of(model), ctrl, x0, 2.0, dt0=0.137, samples=11)
    default = simulate(Plant.of(model), ctrl, x0, 2.0, samples=11)
    assert b.steps[0] == ref.steps and b.options.dt0 == ref.options.dt0 == 0.137
    np.testing.assert_allclose(b.y[0], ref.x, atol=1e-9, rtol=0)
    assert np.any(ref.x[1:] != default.x[1:])


def test_lane_constants_are_diffrax_objects():
    """The lane engine's interpolant, tableau and step control are read from diffrax: Tsit5's dense
    output at theta = 1 is the step's own solution weights, at 0 the step start."""
    import diffrax
    import jax.numpy as jnp

    from idapbc.sim import _lanes

    w = np.asarray(_lanes._tsit5_weights(jnp.array([0.0, 1.0])))
    np.testing.assert_allclose(w[:, 0], 0.0, atol=1e-15)
    np.testing.assert_allclose(w[:, 1], np.asarray(diffrax.Tsit5.tableau.b_sol, dtype=float), atol=1e-14)
    for name, cls in (("tsit5", diffrax.Tsit5), ("dopri5", diffrax.Dopri5)):
        tab = _lanes.tableau(name)
        np.testing.assert_array_equal(tab.b_error, np.asarray(cls.tableau.b_error, dtype=float))
        # row sums of A are the stage times c (consistency of the tableau as read)
        np.testing.assert_allclose(tab.a.sum(axis=1), np.asarray(cls.tableau.c, dtype=float), atol=1e-14)
    pid = diffrax.PIDController(rtol=1e-8, atol=1e-10)
    ctl = _lanes.StepControl.of(1e-8, 1e-10)
    assert (ctl.safety, ctl.factormin, ctl.factormax, ctl.icoeff) == (pid.safety, pid.factormin, pid.factormax,
                                                                     pid.icoeff)


def test_batch_to_dict_and_status_counts(acrobot):
    import json

    model, _, ctrl = acrobot
    x0s = np.array([[0.5, 0.0, 0.0, 0.0], [0.5, 0.0, 30.0, 0.0]])
    b = simulate_batch(Plant.of(model), ctrl, x0s, 10.0, divergence=50.0, samples=7)
    assert b.status_counts() == {"success": 1, "diverged": 1}
    d = json.loads(json.dumps(b.to_dict(), allow_nan=False))
    assert d["status"] == ["success", "diverged"] and d["columns"] == b.columns
    assert d["x"][1][-1] == [None] * 4 and len(d["x"][0]) == 7
    np.testing.assert_array_equal(np.asarray(d["x"][0]), b.y[0])
