"""MechanicalSystem and Plant: derived quantities, validation, symbolic/numeric agreement."""

import numpy as np
import pytest
import sympy as sp

from idapbc import MechanicalSystem, ModelError, Parameter, ParameterError, Plant
from idapbc.core.lambdify import jax_function, numpy_function
from idapbc.core.symbolic import gradient
from idapbc.core.zerotest import simplify_residual
from idapbc.errors import DimensionError, ExpressionTypeError
from idapbc.model.systems.acrobot import acrobot
from idapbc.model.systems.disk_on_disk import disk_on_disk, disk_on_disk_inertia_from_lagrangian


def test_kinetic_gradient_matches_direct_differentiation():
    s = acrobot()
    direct = gradient(s.kinetic, s.q)
    for a, b in zip(direct, s.grad_kinetic_q):
        assert simplify_residual(a - b, s.q).exact
    # Remark 1: the Acrobot's M depends on q2, so the kinetic term is not zero.
    assert not simplify_residual(s.grad_kinetic_q[1], s.q).zero
    assert simplify_residual(s.grad_kinetic_q[0], s.q).exact


def test_annihilator_and_pseudo_inverse():
    for s in (acrobot(), disk_on_disk()):
        assert s.G_perp * s.G == sp.zeros(s.n - s.m, s.m)
        assert s.G_dagger * s.G == sp.eye(s.m)
        assert s.G_perp.rows == s.n - s.m


def test_inverse_inertia_is_inverse():
    s = acrobot()
    prod = s.M * s.Minv - sp.eye(2)
    assert all(simplify_residual(e, s.q).exact for e in prod)


def test_disk_on_disk_inertia_is_the_two_ring_lagrangian():
    M = disk_on_disk().M
    L = disk_on_disk_inertia_from_lagrangian(ring_inertia=True)
    syms = {sp.Symbol(n, positive=True) for n in ("m1", "m2", "r1", "r2")}
    assert syms >= L.free_symbols
    assert all(sp.simplify(a - b) == 0 for a, b in zip(M, L))
    # The printed m22 = 2 m2 (r1 + r2) is not what any disk Lagrangian gives.
    printed = disk_on_disk(inertia="printed").M
    assert sp.simplify(printed[1, 1] - L[1, 1]) != 0


def test_numpy_and_jax_fields_agree_with_sympy(rng):
    s = acrobot()
    plant = Plant.of(s, friction=1.5)
    field = plant.field
    syms = [s.q, s.p, plant.u_symbols, plant.parameter_symbols]
    fnp = numpy_function(syms, field)
    fjx = jax_function(syms, field)
    params = plant.parameter_vector()
    for _ in range(5):
        q, p, u = rng.uniform(-3, 3, 2), rng.uniform(-2, 2, 2), rng.uniform(-5, 5, 1)
        subs = dict(zip(s.q, q)) | dict(zip(s.p, p)) | dict(zip(plant.u_symbols, u)) | dict(
            zip(plant.parameter_symbols, params))
        ref = np.array(field.subs(subs), dtype=float).ravel()
        np.testing.assert_allclose(fnp(q, p, u, params).ravel(), ref, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.asarray(fjx(q, p, u, params)).ravel(), ref, rtol=1e-12, atol=1e-12)


def test_friction_matrix_is_matched_on_actuated_joint():
    plant = Plant.of(acrobot(), friction=2.0)
    R = np.array(plant.R_f.subs(dict(zip(plant.parameter_symbols, plant.parameter_vector()))), dtype=float)
    np.testing.assert_array_equal(R, [[0, 0], [0, 2.0]])
    joint = Plant.of(acrobot(), joint_friction=[0.3, 0.0])
    R2 = np.array(joint.R_f.subs(dict(zip(joint.parameter_symbols, joint.parameter_vector()))), dtype=float)
    np.testing.assert_array_equal(R2, [[0.3, 0], [0, 0]])


def _toy(M=None, G=None, V=None, params=None):
    q1, q2 = sp.symbols("q1 q2", real=True)
    a = Parameter("a", 2.0, kind="positive")
    return MechanicalSystem("toy", (q1, q2), M if M is not None else sp.Matrix([[a.symbol, 0], [0, 1]]),
                            V if V is not None else sp.cos(q1), G if G is not None else sp.Matrix([0, 1]),
                            params if params is not None else (a,))


def test_validation_errors():
    q1, q2 = sp.symbols("q1 q2", real=True)
    with pytest.raises(ModelError, match="not symmetric"):
        _toy(M=sp.Matrix([[1, q1], [0, 1]]))
    with pytest.raises(DimensionError):
        _toy(G=sp.Matrix([0, 1, 0]))
    with pytest.raises(ModelError, match="full column rank"):
        _toy(G=sp.Matrix([[0, 0], [1, 1]]))
    with pytest.raises(ModelError, match="must have rank 1"):  # G(q) is allowed, but not losing rank (q1 = 0)
        _toy(G=sp.Matrix([0, q1]))
    with pytest.raises(ModelError, match="undeclared symbol 'b'"):
        _toy(V=sp.Symbol("b") * sp.cos(q1))
    with pytest.raises(ExpressionTypeError):
        _toy(V="cos(q1)")
    with pytest.raises(ModelError, match="not positive definite"):
        _toy(M=sp.Matrix([[sp.cos(q1), 0], [0, 1]])).check_inertia()
    with pytest.raises(ParameterError, match="must be > 0"):
        Parameter("m", -1.0, kind="positive")
    with pytest.raises(ParameterError, match="not finite"):
        Parameter("m", float("nan"))


def test_plant_parameter_validation():
    s = acrobot()
    with pytest.raises(ParameterError, match="must be >= 0"):
        Plant.of(s, friction=-1.0)
    with pytest.raises(ParameterError, match="no parameter 'c9'"):
        Plant.of(s, values={"c9": 1.0})
    with pytest.raises(ParameterError, match="must be > 0"):
        Plant.of(s, values={"c1": -2.0})
    with pytest.raises(DimensionError):
        Plant.of(s, joint_friction=[1.0])
    p = Plant.of(s, values={"c1": 2.5}, friction=1.0)
    assert p.value("c1") == 2.5 and p.value("friction") == 1.0
    assert p.replace(friction=3.0).value("friction") == 3.0


def test_potential_reparametrisation():
    d = disk_on_disk()
    m2, g, r1, r2 = (d.symbol(n) for n in ("m2", "g", "r1", "r2"))
    u = d.with_potential_parameters({"theta": m2 * g * (r1 + r2)})
    theta = u.symbol("theta")
    assert sp.simplify(u.V - theta * sp.cos(u.q[1])) == 0
    assert u.M == d.M  # the inertia keeps its own parameters
    assert abs(u.parameter("theta").value - 0.0216 * 9.81 * 0.225) < 1e-15
    with pytest.raises(ParameterError, match="does not occur"):
        d.with_potential_parameters({"x": r1 ** 3})
