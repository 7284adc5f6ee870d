"""Step-wise controllers: ``Controller.numeric()`` and ``Controller.discrete(dt)``.

numeric() is checked against the symbolic law evaluated by SymPy (30 digits) at random
states; discrete(dt) is closed around a SciPy plant with a zero-order hold and compared
with ``simulate()`` as dt -> 0.
"""


import numpy as np
import pytest
import sympy as sp

import idapbc

if hasattr(idapbc, "configure"):
    idapbc.configure()
else:  # pragma: no cover - older layout
    import jax

    jax.config.update("jax_enable_x64", True)

from idapbc.errors import SimulationInputError  # noqa: E402
from idapbc.native.codegen import c_compiler  # noqa: E402
from zoo_controllers import zoo_controller

CASES = [("acrobot", "ida-pbc"), ("acrobot", "adaptive-friction"), ("disk-on-disk", "ida-pbc"),
         ("disk-on-disk", "adaptive-potential"), ("disk-on-disk", "adaptive-potential-st")]
BACKENDS = ["python"] + (["c"] if c_compiler() else [])




def _random_state(ctrl, rng):
    n, k = ctrl.system.n, ctrl.n_states
    return rng.uniform(-np.pi, np.pi, n), rng.uniform(-2, 2, n), rng.uniform(-1, 1, k) + ctrl.default_xi0()


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("system,name", CASES)
def test_numeric_matches_sympy(system, name, backend):
    ctrl = zoo_controller(system, name)
    f = ctrl.numeric(backend)
    u_sym, xi_sym = ctrl.numeric_laws()
    s = ctrl.system
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(4):
        q, p, xi = _random_state(ctrl, rng)
        u, xd = f(q, p, xi)
        assert u.shape == (s.m,) and xd.shape == (ctrl.n_states,)
        at = {**dict(zip(s.q, map(sp.Float, q))), **dict(zip(s.p, map(sp.Float, p))),
              **dict(zip(ctrl.state_symbols, map(sp.Float, xi)))}
        ref = np.array([float(e.xreplace(at).evalf(30)) for e in list(u_sym) + list(xi_sym)])
        got = np.concatenate([u, xd])
        worst = max(worst, float(np.max(np.abs(got - ref) / np.maximum(np.abs(ref), 1.0))))
    assert worst <= 1e-12, worst


@pytest.mark.parametrize("backend", BACKENDS)
def test_momentum_is_M_qdot(backend):
    ctrl = zoo_controller("acrobot", "ida-pbc")
    f = ctrl.numeric(backend)
    s = ctrl.system
    from idapbc.core.lambdify import numpy_function

    Mf = numpy_function([s.q], s.M.subs(ctrl.subs()))
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, qdot = rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2)
        np.testing.assert_allclose(f.momentum(q, qdot), Mf(q) @ qdot, rtol=1e-13, atol=1e-13)


def test_numeric_refuses_wrong_sizes():
    f = zoo_controller("acrobot", "adaptive-friction").numeric()
    with pytest.raises(SimulationInputError, match="q must have 2 entries"):
        f(np.zeros(3), np.zeros(2), np.zeros(1))
    with pytest.raises(SimulationInputError, match="xi must have 1 entries"):
        f(np.zeros(2), np.zeros(2), np.zeros(2))
    with pytest.raises(SimulationInputError, match="dt must be a finite period"):
        zoo_controller("acrobot", "ida-pbc").discrete(0.0)


def test_discrete_holds_u_and_integrates_xi():
    """One period: u is the law at the sample; xi advances by the exact integral of beta at
    the held (q, p) (beta does not depend on r_hat for Prop. 1, so the integral is dt beta)."""
    ctrl = zoo_controller("acrobot", "adaptive-friction")
    dt = 0.01
    st = ctrl.discrete(dt, xi0=[0.5])
    q, qdot = np.array([0.4, -0.3]), np.array([0.2, 0.7])
    f = ctrl.numeric()
    p = f.momentum(q, qdot)
    u_ref, xd = f(q, p, np.array([0.5]))
    u = st.step(q, qdot)
    np.testing.assert_allclose(u, u_ref, rtol=1e-15)
    np.testing.assert_allclose(st.xi, 0.5 + dt * xd, rtol=1e-13)
    st.reset([0.0])
    assert st.xi.tolist() == [0.0] and st.samples == 0


def _zoh_loop(ctrl, plant_fn, x0, t1, dt, xi0=None):
    """Plant integrated by SciPy between samples with u held (zero-order hold)."""
    from scipy.integrate import solve_ivp

    n = ctrl.system.n
    st = ctrl.discrete(dt, xi0=xi0)
    x = np.asarray(x0, dtype=float)
    Minv_f = sp.lambdify([ctrl.system.q], ctrl.system.Minv.subs(ctrl.subs()), "numpy")
    ts, qs = [0.0], [x[:n].copy()]
    steps = int(round(t1 / dt))
    for i in range(steps):
        qdot = Minv_f(x[:n]) @ x[n:]
        u = st.step(x[:n], qdot)
        sol = solve_ivp(lambda t, y, u=u: plant_fn(y, u), (0.0, dt), x, method="DOP853", rtol=1e-9, atol=1e-11)
        x = sol.y[:, -1]
        ts.append((i + 1) * dt)
        qs.append(x[:n].copy())
    return np.array(ts), np.array(qs), x, st


@pytest.fixture(scope="module")
def acrobot_plant_fn():
    ctrl = zoo_controller("acrobot", "ida-pbc")
    s = ctrl.system
    u = sp.Symbol("u1", real=True)
    field = sp.lambdify([*s.x, u], list(s.vector_field([u]).subs(s.nominal_subs())), "math", cse=True)
    return lambda y, uu: np.array(field(*y, uu[0]))


def test_discrete_converges(acrobot_plant_fn):
    """The sampled loop (dt = 10 ms) reaches upright; the continuous loop is at |x| = 5e-3 by t = 33 s."""
    ctrl = zoo_controller("acrobot", "ida-pbc")
    _, qs, x_end, _ = _zoh_loop(ctrl, acrobot_plant_fn, [0.6, -0.4, 0.0, 0.0], 35.0, 0.01)
    assert np.abs(x_end).max() < 1e-2, x_end


def test_discrete_matches_simulate_as_dt_shrinks(acrobot_plant_fn):
    """ZOH is first order: halving dt halves the distance to the continuous loop."""
    ctrl = zoo_controller("acrobot", "ida-pbc")
    x0 = [0.6, -0.4, 0.0, 0.0]
    t_cmp = 1.5
    sol = idapbc.simulate(ctrl.system, ctrl, x0, t_cmp, samples=2, rtol=1e-11, atol=1e-12)
    errs = []
    for dt in (0.01, 0.005, 0.0025):
        _, qs, x_end, _ = _zoh_loop(ctrl, acrobot_plant_fn, x0, t_cmp, dt)
        errs.append(float(np.abs(qs[-1] - sol.q[-1]).max()))
    print("ZOH distance to simulate() at t = 1.5 s for dt = 10, 5, 2.5 ms:", errs)
    assert errs[2] < errs[1] < errs[0], errs
    assert errs[1] / errs[0] < 0.7 and errs[2] / errs[1] < 0.7, errs
    assert errs[2] < 1e-2, errs


def test_auto_backend_falls_back_to_python_without_a_compiler(monkeypatch):
    from idapbc.control.stepper import NumericController

    monkeypatch.setenv("PATH", "")
    monkeypatch.delenv("CC", raising=False)
    assert c_compiler() is None
    ctrl = zoo_controller("acrobot", "ida-pbc")
    f = NumericController(ctrl, "auto")
    assert f.backend == "python"
    q, p = np.array([0.2, 0.1]), np.array([0.3, -0.4])
    np.testing.assert_allclose(f(q, p)[0], ctrl.numeric("python")(q, p)[0], rtol=0, atol=0)


def test_codegen_refuses_unknown_functions():
    from idapbc.native.codegen import CodegenError

    ctrl = zoo_controller("acrobot", "ida-pbc")
    weird = ctrl.with_laws(u=[sp.Function("blackbox")(ctrl.system.q[0])])
    with pytest.raises(CodegenError, match="blackbox"):
        weird.numeric()


@pytest.mark.skipif(c_compiler() is None, reason="no C compiler")
def test_ctypes_binding_equals_extension():
    from idapbc.control.stepper import NumericController

    ctrl = zoo_controller("acrobot", "adaptive-friction")
    ext = ctrl.numeric("c")
    ct = NumericController(ctrl, "c")
    ct.bind_ctypes()
    assert ct.binding == "ctypes"
    rng = np.random.default_rng(5)
    for _ in range(5):
        q, p, xi = _random_state(ctrl, rng)
        for a, b in zip(ext(q, p, xi), ct(q, p, xi)):
            assert np.array_equal(a, b)
        assert np.array_equal(ext.momentum(q, p), ct.momentum(q, p))
    with pytest.raises(SimulationInputError, match="p must have 2 entries"):
        ct(q, p[:1], xi)
