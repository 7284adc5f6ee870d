"""Property-based tests (hypothesis): random plants, designs, gains and malformed inputs."""

import math

import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from idapbc import IDAPBCError, MechanicalSystem, Parameter, Plant, SimulationInputError, simulate
from idapbc.control.controllers import IDAPBC, AdaptiveFriction, AdaptivePotentialST
from idapbc.design.acrobot import acrobot_design
from idapbc.design.disk_on_disk import disk_on_disk_design
from idapbc.design.ida_pbc import IDAPBCDesign
from idapbc.model.systems.acrobot import acrobot

SLOW = settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                    HealthCheck.filter_too_much])


def _random_acrobot(c1, c2, c3, c4, c5, g):
    """The Acrobot structure with other (random) parameter values: M(q2) positive definite."""
    base = acrobot()
    params = tuple(p.with_value(v) for p, v in zip(base.parameters, (g, c1, c2, c3, c4, c5)))
    return MechanicalSystem("random-acrobot", base.q, base.M, base.V, base.G, params, base.angles)


@SLOW
@given(c1=st.floats(1.5, 3.5), c2=st.floats(4.0, 7.0), c3=st.floats(0.5, 1.2), c4=st.floats(2.0, 4.0),
       c5=st.floats(1.0, 3.0), kv=st.floats(1.0, 30.0), k1=st.floats(0.0, 3.0), gamma=st.floats(0.1, 10.0))
@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_random_acrobots_give_certified_pch_closed_loops(c1, c2, c3, c4, c5, kv, k1, gamma):
    """For random M(q) > 0, the derived designs' closed loops are J - R with J skew, R >= 0, and
    dH/dt from the vector field equals the dissipation formula (eqs. 11 and 27) at random states."""
    assume(c3 ** 2 < 0.8 * c1 * c2)
    system = _random_acrobot(c1, c2, c3, c4, c5, 9.8)
    design = acrobot_design(system, kv=kv)
    assume(design.numeric_report.passed)  # Vd may lack a minimum for some parameters
    for controller in (IDAPBC(design), AdaptiveFriction(design, gamma=gamma, psi1_gain=k1)):
        report = controller.certify(samples=40, seed=7)
        assert report.passed, report.format()
        for check in report.checks:
            if check.name.startswith("dH_z/dt"):
                assert check.numeric_worst < 1e-9


@SLOW
@given(m1=st.floats(0.1, 0.5), m2=st.floats(0.01, 0.05), r1=st.floats(0.1, 0.3), r2=st.floats(0.05, 0.15),
       k1s=st.floats(0.0, 20.0), psi2=st.floats(-0.2, 0.2), gamma=st.floats(0.2, 5.0))
@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_random_disks_prop3_dissipation_identity(m1, m2, r1, r2, k1s, psi2, gamma):
    """Prop. 3 on random disk-on-disk plants: the closed loop is (45), J skew, the gain-fixed blocks of
    R are PSD, and dH_z/dt equals -grad H^T R grad H (eq. 51) at random states."""
    from idapbc.design.disk_on_disk import uncertain_disk_on_disk

    base = uncertain_disk_on_disk()
    vals = {"m1": m1, "m2": m2, "r1": r1, "r2": r2, "theta": m2 * 9.81 * (r1 + r2)}
    params = tuple(p.with_value(vals[p.name]) for p in base.parameters)
    system = MechanicalSystem("random-disk", base.q, base.M, base.V, base.G, params, base.angles)
    design = disk_on_disk_design(system)
    assume(design.numeric_report.passed)
    from idapbc.control.controllers.gains import damping_matched_psi1_gain

    k1 = k1s * damping_matched_psi1_gain(design)
    report = AdaptivePotentialST(design, gamma=gamma, psi1_gain=k1, psi2_gain=psi2).certify(samples=40, seed=3)
    assert report.passed, report.format()


@settings(max_examples=12, deadline=None)
@given(a=st.floats(0.2, 5.0), b=st.floats(-0.9, 0.9), c=st.floats(0.2, 5.0), d=st.floats(0.2, 5.0),
       e=st.floats(-0.9, 0.9), f=st.floats(0.2, 5.0), kv=st.floats(0.1, 10.0),
       q=st.lists(st.floats(-3, 3), min_size=2, max_size=2), p=st.lists(st.floats(-3, 3), min_size=2, max_size=2))
def test_random_constant_inertia_structure(a, b, c, d, e, f, kv, q, p):
    """Random constant M, Md > 0 (any G = e_2): R of (3) is PSD and dHd/dt = -Kv (G^T Md^-1 p)^2 (eq. 11)."""
    q1, q2 = sp.symbols("q1 q2", real=True)
    M = sp.Matrix([[a, b * math.sqrt(a * c)], [b * math.sqrt(a * c), c]])
    Md = sp.Matrix([[d, e * math.sqrt(d * f)], [e * math.sqrt(d * f), f]])
    system = MechanicalSystem("toy", (q1, q2), M, sp.cos(q1) + 0.5 * sp.cos(q1 + q2), sp.Matrix([0, 1]))
    design = IDAPBCDesign(system, Md, q1 ** 2 + q2 ** 2, sp.Matrix([[kv]]))
    pch = IDAPBC.__new__(IDAPBC)  # structure only: this Vd need not satisfy matching
    object.__setattr__(pch, "design", design)
    loop = pch.closed_loop()
    sub = dict(zip(system.x, list(q) + list(p)))
    R = np.array(loop.R.subs(sub), dtype=float)
    J = np.array(loop.J.subs(sub), dtype=float)
    assert np.allclose(J, -J.T, atol=1e-12)
    assert np.linalg.eigvalsh(R).min() >= -1e-12
    gradH = np.array(loop.grad_Hz.subs(sub), dtype=float).ravel()
    F = np.array(loop.F.subs(sub), dtype=float)
    hdot = gradH @ F @ gradH
    v = np.linalg.solve(np.array(Md, dtype=float), np.array(p))
    assert hdot == pytest.approx(-kv * v[1] ** 2, rel=1e-9, abs=1e-12)


bad_floats = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.just(float("nan")),
                       st.just(float("inf")), st.integers(-5, 5))


@pytest.fixture(scope="module")
def classical():
    return IDAPBC(acrobot_design())


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@example(x0=[0.1, 0.0, 0.0, 0.0], t1=0.5, samples=3)
@example(x0=[0.0, 0.0, 1e9, 0.0], t1=5, samples=3)
@given(x0=st.lists(bad_floats, min_size=0, max_size=6), t1=bad_floats,
       samples=st.one_of(st.integers(-3, 3), st.just(3), st.floats(allow_nan=True)))
def test_malformed_simulation_inputs_raise_documented_errors(classical, x0, t1, samples):
    try:
        sol = simulate(classical.system, classical, x0, t1, samples=samples, max_steps=2000)
    except SimulationInputError:
        return
    # Accepted input: finite samples up to the failure time, status as data, never an exception.
    assert len(x0) == 4 and math.isfinite(t1) and t1 > 0 and samples >= 2
    ok = np.isfinite(sol.x).all(axis=1)
    assert ok[0]
    if sol.success:
        assert ok.all() and np.isfinite(sol.Hd).all()


@settings(max_examples=80, deadline=None)
@given(name=st.sampled_from(["g", "c1", "c3", "friction", "friction_q1", "nope", ""]), value=bad_floats)
def test_malformed_plant_values_raise_documented_errors(name, value):
    try:
        plant = Plant.of(acrobot(), values={name: value})
    except IDAPBCError as exc:
        assert isinstance(exc, (ValueError, TypeError))
        return
    assert math.isfinite(plant.value(name))


@settings(max_examples=60, deadline=None)
@given(gamma=st.one_of(bad_floats, st.lists(st.lists(bad_floats, min_size=1, max_size=3), min_size=1, max_size=3),
                       st.text(max_size=3)),
       k1=st.one_of(st.none(), bad_floats))
def test_malformed_gains_raise_documented_errors(gamma, k1):
    design = acrobot_design()
    try:
        c = AdaptiveFriction(design, gamma=gamma, psi1_gain=k1)
    except IDAPBCError as exc:
        assert isinstance(exc, (ValueError, TypeError))
        return
    assert np.all(np.linalg.eigvalsh(c.gamma) > 0)


@settings(max_examples=60, deadline=None)
@given(value=bad_floats, kind=st.sampled_from(["positive", "nonnegative", "real", "imaginary"]),
       name=st.sampled_from(["m", "1x", "a b", "theta"]))
def test_malformed_parameters_raise_documented_errors(value, kind, name):
    try:
        prm = Parameter(name, value, kind=kind)
    except IDAPBCError as exc:
        assert isinstance(exc, ValueError)
        return
    assert math.isfinite(prm.value)
