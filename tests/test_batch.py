"""simulate_batch: agreement with simulate, per-sample failures, parameter sweeps, inputs.

The reference is always ``simulate(..., engine="jax")``, i.e. diffrax's ``diffeqsolve``: the
default engine of ``simulate`` is ``auto`` (the C engine where a compiler is found), so the
reference names its engine.  The batch runs its default engine (``auto``) or, where a test is
parametrised, both ``jax`` (``jax.vmap`` of the same integrator) and ``c``.

Tolerance: every comparison also asserts identical step counts, so the two results are the same
Runge-Kutta discretisation computed by two codes, and their difference is rounding (measured
1e-11 to 1e-13, benchmarks/README.md).  1e-9 is a tenth of the default rtol (1e-8): a different
step sequence or a different method moves the result by the order of rtol, rounding by orders
of magnitude less, so 1e-9 separates the two without depending on the machine.
"""

import numpy as np
import pytest
import sympy as sp

from idapbc import ParameterError, Plant, SimulationInputError, Status, simulate
from idapbc.control.controllers import make_controller
from idapbc.errors import CEngineUnsupported
from idapbc.native import toolchain
from idapbc.runs import zoo
from idapbc.sim.batch import BatchSolution, fused_loop, simulate_batch

#: Both batch engines; the C one needs a compiler.
ENGINES = ["jax", pytest.param("c", marks=pytest.mark.skipif(not toolchain.available(), reason="no C compiler"))]


def _is(engine: str, label: str) -> bool:
    """``label`` (BatchSolution.engine) is what ``engine`` runs: ``c`` may run as ``c-simdW``."""
    return label == engine or (engine == "c" and label.startswith("c-simd"))


@pytest.fixture(scope="module")
def acrobot():
    entry = zoo.get("acrobot")
    design = entry.design()
    return entry.model(), design, make_controller("ida-pbc", design)


X0S = np.array([[0.5, 0.0, 0.0, 0.0], [-0.8, 0.3, 0.0, 0.0], [0.2, -0.1, 0.5, -0.2], [1.0, 0.0, 0.0, 0.0]])


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("solver", ["tsit5", "dopri5"])
def test_batch_equals_simulate(acrobot, solver, engine):
    model, _, ctrl = acrobot
    friction = np.array([0.0, 0.5, 1.5, 3.0])
    b = simulate_batch(Plant.of(model), ctrl, X0S, 10.0, param_values={"friction": friction}, solver=solver,
                       engine=engine)
    assert isinstance(b, BatchSolution) and len(b) == 4 and _is(engine, b.engine)
    assert np.all(b.success)
    np.testing.assert_array_equal(b.param("friction"), friction)
    for i in range(4):
        ref = simulate(Plant.of(model, friction=friction[i]), ctrl, X0S[i], 10.0, solver=solver, engine="jax")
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
        ref = simulate(Plant.of(model, friction=fr[i]), ctrl, [0.5, 0.0, 0.0, 0.0], 5.0, engine="jax")
        np.testing.assert_allclose(b.y[i], ref.x, atol=1e-9, rtol=0)


def test_mass_parameter_sweep(acrobot):
    model, _, ctrl = acrobot
    c2 = np.array([5.0, 5.3333, 6.0])
    b = simulate_batch(Plant.of(model), ctrl, [0.4, 0.0, 0.0, 0.0], 5.0, param_values={"c2": c2})
    for i in range(3):
        ref = simulate(Plant.of(model, values={"c2": c2[i]}), ctrl, [0.4, 0.0, 0.0, 0.0], 5.0, engine="jax")
        np.testing.assert_allclose(b.y[i], ref.x, atol=1e-9, rtol=0)


@pytest.mark.parametrize("engine", ENGINES)
def test_one_diverging_sample_does_not_abort(acrobot, engine):
    model, _, ctrl = acrobot
    x0s = np.array([[0.5, 0.0, 0.0, 0.0], [0.5, 0.0, 30.0, 0.0], [0.2, 0.0, 0.0, 0.0]])
    # |p| grows past 50 from the fast initial spin: that sample diverges, the others succeed
    b = simulate_batch(Plant.of(model), ctrl, x0s, 10.0, divergence=50.0, engine=engine)
    assert list(b.status) == [Status.SUCCESS, Status.DIVERGED, Status.SUCCESS]
    assert 0.0 < b.t_final[1] < 10.0 and b.t_final[0] == b.t_final[2] == 10.0
    assert np.all(np.isnan(b.y[1][b.t > b.t_final[1] + 1e-12]))
    assert "exceeded 50" in b.message(1)
    ref = simulate(Plant.of(model), ctrl, x0s[1], 10.0, divergence=50.0, engine="jax")
    assert ref.status is Status.DIVERGED and ref.steps == b.steps[1]
    assert b.t_final[1] == pytest.approx(ref.t_final, rel=1e-9)
    m = b.metrics()
    assert m["success"].tolist() == [True, False, True]
    assert np.isnan(m["settling_time"][1]) and np.isnan(m["max_abs_u"][1])


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
@pytest.mark.parametrize("engine", ENGINES)
def test_nonfinite_field_is_its_own_status(acrobot, engine):
    """A law that is NaN where q1 < -2: the sample starting there is NONFINITE, the other succeeds."""
    model, _, ctrl = acrobot
    q1 = ctrl.system.q[0]
    law = ctrl.with_laws(u=sp.Matrix([ctrl.u[0] + 1e-3 * sp.log(2 + q1)]))
    x0s = np.array([[-2.5, 0.0, 0.0, 0.0], [0.5, 0.0, 0.0, 0.0]])
    b = simulate_batch(Plant.of(model), law, x0s, 5.0, max_steps=2000, engine=engine)
    assert list(b.status) == [Status.NONFINITE, Status.SUCCESS]
    assert b.t_final[0] == 0.0 and np.all(np.isnan(b.y[0, 1:]))
    for i in range(2):
        ref = simulate(Plant.of(model), law, x0s[i], 5.0, max_steps=2000, engine="jax")
        assert ref.status is b.status[i] and ref.steps == b.steps[i]


@pytest.mark.parametrize("engine", ENGINES)
def test_max_steps_is_per_sample(acrobot, engine):
    model, _, ctrl = acrobot
    x0s = np.array([[0.5, 0.0, 0.0, 0.0], [0.5, 0.0, 300.0, 0.0]])  # the fast spin needs many more steps
    b = simulate_batch(Plant.of(model), ctrl, x0s, 5.0, max_steps=2000, engine=engine)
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
    ref = simulate(Plant.of(model, friction=2.0), ctrl, [0.5, 0.0, 0.0, 0.0], 5.0, engine="jax")
    np.testing.assert_allclose(b.y[1], ref.x, atol=1e-9, rtol=0)


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
@pytest.mark.skipif(not toolchain.available(), reason="no C compiler")
def test_c_and_jax_engines_and_chunks_agree(acrobot):
    """The C engine against the JAX engine (was: the lane engine against vmapped diffrax): identical
    steps, states within 1e-9 (a tenth of rtol, see the module docstring).  Chunks: the JAX program
    is the same op for op on another batch shape and device count (1e-12, as before); the C engine's
    trajectories do not depend on the call they are in (bit for bit)."""
    model, _, ctrl = acrobot
    c = simulate_batch(Plant.of(model), ctrl, X0S, 5.0, engine="c")
    jx = simulate_batch(Plant.of(model), ctrl, X0S, 5.0, engine="jax")
    chunked = simulate_batch(Plant.of(model), ctrl, X0S, 5.0, engine="jax", chunk_size=3, devices=1)
    c_chunked = simulate_batch(Plant.of(model), ctrl, X0S, 5.0, engine="c", chunk_size=3)
    assert _is("c", c.engine) and jx.engine == chunked.engine == "jax" and c_chunked.engine == c.engine
    np.testing.assert_array_equal(c.steps, jx.steps)
    np.testing.assert_array_equal(c.codes, jx.codes)
    np.testing.assert_allclose(c.y, jx.y, atol=1e-9, rtol=0)
    np.testing.assert_allclose(jx.y, chunked.y, atol=1e-12, rtol=0)
    for name in ("y", "u", "H", "Hd", "steps", "t_final", "y_end", "codes"):
        np.testing.assert_array_equal(getattr(c, name), getattr(c_chunked, name), err_msg=name)


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_default_engine_is_auto(acrobot, monkeypatch, capsys):
    """``auto`` (the default): C where a compiler is found and the run is supported, else JAX,
    quietly; the engine that ran is recorded."""
    model, _, ctrl = acrobot
    plant = Plant.of(model)
    if toolchain.available():
        assert _is("c", simulate_batch(plant, ctrl, X0S[:2], 1.0, samples=5).engine)
    assert simulate_batch(plant, ctrl, X0S[:2], 1.0, samples=5, solver="dopri8").engine == "jax"  # no C dopri8
    assert simulate_batch(plant, ctrl, X0S[:2], 1.0, samples=5, devices=1).engine == "jax"  # JAX devices
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert simulate_batch(plant, ctrl, X0S[:2], 1.0, samples=5).engine == "jax"
    assert "note:" not in capsys.readouterr().err
    # engine="c" without a compiler: the JAX engine, after a one-line note (as simulate)
    assert simulate_batch(plant, ctrl, X0S[:2], 1.0, samples=5, engine="c").engine == "jax"
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "C engine unavailable" in err and "/nonexistent/cc" in err


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
@pytest.mark.parametrize("engine", ENGINES)
def test_specialised_and_generic_programs_agree(acrobot, engine):
    model, _, ctrl = acrobot
    fr = np.array([0.3, 1.0])
    a = simulate_batch(Plant.of(model), ctrl, X0S[:2], 5.0, param_values={"friction": fr}, engine=engine)
    b = simulate_batch(Plant.of(model), ctrl, X0S[:2], 5.0, param_values={"friction": fr}, specialize=False,
                       engine=engine)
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
    # the former engine names and the lane engine's option are refused, each in one line
    for engine, message in (("lanes", "lane engine was removed"), ("diffrax", "now called 'jax'"),
                            ("vmap", "must be one of")):
        with pytest.raises(SimulationInputError, match=message) as info:
            simulate_batch(plant, ctrl, X0S, 1.0, engine=engine)
        assert "\n" not in str(info.value)
    with pytest.raises(TypeError, match="lanes"):
        simulate_batch(plant, ctrl, X0S, 1.0, lanes=4)
    # options of the JAX engine that the C engine has no use for, and solvers it does not implement
    with pytest.raises(SimulationInputError, match="devices applies to engine='jax'"):
        simulate_batch(plant, ctrl, X0S, 1.0, engine="c", devices=1)
    with pytest.raises(CEngineUnsupported, match="--engine c supports"):
        simulate_batch(plant, ctrl, X0S, 1.0, solver="kvaerno5", engine="c")


def test_explicit_dt0_gives_the_same_steps_in_both_paths(acrobot):
    """Both integrators take ``dt0`` as their first step: with a non-default one they still agree
    step for step, and the trajectory differs from the default-dt0 one (dt0 is honoured)."""
    model, _, ctrl = acrobot
    x0 = X0S[2]
    b = simulate_batch(Plant.of(model), ctrl, x0, 2.0, dt0=0.137, samples=11)
    ref = simulate(Plant.of(model), ctrl, x0, 2.0, dt0=0.137, samples=11, engine="jax")
    default = simulate(Plant.of(model), ctrl, x0, 2.0, samples=11, engine="jax")
    assert b.steps[0] == ref.steps and b.options.dt0 == ref.options.dt0 == 0.137
    np.testing.assert_allclose(b.y[0], ref.x, atol=1e-9, rtol=0)
    assert np.any(ref.x[1:] != default.x[1:])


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
