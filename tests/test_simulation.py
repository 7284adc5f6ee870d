"""simulate(): energy properties, agreement with an independent SciPy implementation, options, failures."""

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from idapbc import Plant, SimulationInputError, Status, simulate
from idapbc.control.controllers import IDAPBC, AdaptiveFriction, AdaptivePotential, AdaptivePotentialST
from idapbc.sim.metrics import max_increase, nonincreasing

X0 = [np.pi, 0.0, 0.0, 0.0]


def _independent_acrobot_rhs(consts):
    """The Acrobot closed loop written by hand from eqs. (55)-(57) and §6.1, in plain NumPy."""
    g, c1, c2, c3, c4, c5 = (consts[k] for k in ("g", "c1", "c2", "c3", "c4", "c5"))
    m1, m2, m3, mu, k0, ku, kv = (consts[k] for k in ("m1", "m2", "m3", "mu", "k0", "ku", "kv"))
    b1, b2, b3, b4 = (consts[k] for k in ("b1", "b2", "b3", "b4"))
    Md = np.array([[m1, m2], [m2, m3]])

    def rhs(t, x):
        q1, q2, p1, p2 = x
        c, s = np.cos(q2), np.sin(q2)
        M = np.array([[c1 + c2 + 2 * c3 * c, c2 + c3 * c], [c2 + c3 * c, c2]])
        dM = np.array([[-2 * c3 * s, -c3 * s], [-c3 * s, 0.0]])
        Minv = np.linalg.inv(M)
        v = Minv @ np.array([p1, p2])
        gradV = np.array([-g * (c4 * np.sin(q1) + c5 * np.sin(q1 + q2)), -g * c5 * np.sin(q1 + q2)])
        gradH = gradV + np.array([0.0, -0.5 * v @ dM @ v])
        z = q1 - mu * q2
        gVd = np.array([
            -k0 * np.sin(z) - b1 * np.sin(q1) - b2 * np.sin(q1 + q2) - b3 * np.sin(q1 + 2 * q2)
            - b4 * np.sin(q1 - q2) + ku * z,
            k0 * mu * np.sin(z) - b2 * np.sin(q1 + q2) - ku * mu * z - 2 * b3 * np.sin(q1 + 2 * q2)
            + b4 * np.sin(q1 - q2)])
        u = gradH[1] - (Md @ Minv @ gVd)[1] + kv / (m1 * m3 - m2 ** 2) * (m2 * p1 - m1 * p2)
        dp = -gradH + np.array([0.0, u])
        return np.concatenate([v, dp])

    return rhs


def test_acrobot_swing_up_matches_independent_scipy_implementation(acrobot_design):
    sol = simulate(acrobot_design.system, IDAPBC(acrobot_design), X0, 20.0, samples=201,
                   rtol=1e-11, atol=1e-12, solver="dopri8")
    assert sol.status is Status.SUCCESS
    consts = acrobot_design.values() | acrobot_design.constant_values()
    ref = solve_ivp(_independent_acrobot_rhs(consts), (0.0, 20.0), X0, method="DOP853", rtol=1e-12,
                    atol=1e-12, t_eval=sol.t)
    assert ref.success
    np.testing.assert_allclose(sol.x, ref.y.T, atol=1e-6, rtol=0)
    # It swings up: from hanging down to near the upright equilibrium.
    assert np.linalg.norm(sol.q[-1]) < 0.05


def test_free_plant_conserves_energy(acrobot_design):
    c = IDAPBC(acrobot_design)
    zero = c.with_laws(u=sp.zeros(1, 1))
    sol = simulate(acrobot_design.system, zero, [1.0, -0.5, 0.3, 0.2], 10.0, rtol=1e-11, atol=1e-12)
    assert sol.success
    drift = np.abs(sol.H - sol.H[0]).max() / abs(sol.H[0])
    assert drift < 1e-8
    # The same run with friction loses energy (the plant really has it).
    lossy = simulate(Plant.of(acrobot_design.system, friction=1.0), zero, [1.0, -0.5, 0.3, 0.2], 10.0)
    assert lossy.H[-1] < lossy.H[0] - 1e-3
    assert nonincreasing(lossy.H, tol=1e-9)


def test_classical_hd_nonincreasing_without_friction(acrobot_design):
    sol = simulate(acrobot_design.system, IDAPBC(acrobot_design), X0, 20.0, samples=2001)
    assert sol.success
    assert max_increase(sol.Hd) <= 1e-7 * abs(sol.Hd[0])
    assert sol.Hd[-1] < 1e-3 * sol.Hd[0]


def test_adaptive_friction_storage_nonincreasing_with_friction(acrobot_design):
    for k1 in (0.0, 1.0):
        c = AdaptiveFriction(acrobot_design, psi1_gain=k1)
        sol = simulate(Plant.of(acrobot_design.system, friction=2.0), c, X0, 20.0, samples=2001)
        assert sol.success
        assert sol.xi.shape == (2001, 1)
        assert max_increase(sol.Hd) <= 1e-7 * abs(sol.Hd[0])


def test_prop2_storage_nonincreasing(disk_design):
    c = AdaptivePotential(disk_design)
    sol = simulate(Plant.of(disk_design.system), c, [0.0, 0.1, 0.0, 0.0], 50.0, samples=1001)
    assert sol.success
    assert max_increase(sol.Hd) <= 1e-7 * max(1.0, abs(sol.Hd[0]))


def test_equilibrium_is_a_fixed_point(acrobot_design, disk_design):
    cases = [(acrobot_design, IDAPBC(acrobot_design), Plant.of(acrobot_design.system, friction=2.0)),
             (acrobot_design, AdaptiveFriction(acrobot_design, psi1_gain=1.0),
              Plant.of(acrobot_design.system, friction=2.0)),
             (disk_design, AdaptivePotentialST(disk_design, psi1_gain=1e-3, psi2_gain=0.05),
              Plant.of(disk_design.system))]
    for _d, c, plant in cases:
        xi0 = [0.37] * c.n_states
        sol = simulate(plant, c, [0.0, 0.0, 0.0, 0.0], 5.0, xi0=xi0, samples=11)
        assert sol.success
        assert np.abs(sol.x - sol.x[0]).max() == 0.0


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_keywords_are_honoured(acrobot_design):
    c = IDAPBC(acrobot_design)
    s = acrobot_design.system
    sol = simulate(s, c, X0, 4.0, samples=17, t0=1.0)
    assert sol.t.shape == (17,) and sol.t[0] == 1.0 and sol.t[-1] == 4.0
    tight = simulate(s, c, X0, 4.0, rtol=1e-10, atol=1e-12)
    loose = simulate(s, c, X0, 4.0, rtol=1e-4, atol=1e-6)
    assert tight.steps > loose.steps
    assert np.abs(tight.x[-1] - loose.x[-1]).max() > 1e-9
    ref = simulate(s, c, X0, 2.0, solver="dopri8", rtol=1e-12, atol=1e-12)
    for solver in ("tsit5", "dopri5", "kvaerno5"):
        out = simulate(s, c, X0, 2.0, solver=solver, rtol=1e-9, atol=1e-11)
        assert out.success and out.options.solver == solver
        np.testing.assert_allclose(out.x[-1], ref.x[-1], atol=1e-5)
    short = simulate(s, c, X0, 20.0, max_steps=10)
    assert short.status is Status.MAX_STEPS and "max_steps" in short.message
    assert short.t_final < 20.0 and np.isnan(short.x[-1]).all()
    div = simulate(s, c, X0, 20.0, divergence=5.0)
    assert div.status is Status.DIVERGED and "exceeded 5" in div.message
    xi = simulate(Plant.of(s, friction=2.0), AdaptiveFriction(acrobot_design), X0, 1.0, xi0=[1.5], samples=3)
    assert xi.xi[0, 0] == 1.5


def test_bad_inputs_raise_clear_errors(acrobot_design):
    c = IDAPBC(acrobot_design)
    s = acrobot_design.system
    bad = [
        (dict(x0=[np.nan, 0, 0, 0], t1=1.0), "x0 must be finite"),
        (dict(x0=[0, 0, 0], t1=1.0), "x0 must have 4 entries"),
        (dict(x0=X0, t1=0.0), "t1 must be greater"),
        (dict(x0=X0, t1=float("inf")), "t1 must be a finite"),
        (dict(x0=X0, t1=1.0, samples=1), "samples must be an integer >= 2"),
        (dict(x0=X0, t1=1.0, solver="euler"), "solver must be one of"),
        (dict(x0=X0, t1=1.0, rtol=-1.0), "rtol must be"),
        (dict(x0=X0, t1=1.0, xi0=[1.0]), "xi0 must have 0 entries"),
    ]
    for kwargs, message in bad:
        with pytest.raises(SimulationInputError, match=message):
            simulate(s, c, **kwargs)
    with pytest.raises(SimulationInputError, match="controller must be"):
        simulate(s, "ida-pbc", X0, 1.0)


def test_status_codes_labels_and_advice():
    """Status is an IntEnum whose codes index batch arrays; JSON prints the label."""
    import json

    from idapbc.sim.results import Status as S
    from idapbc.sim.runner import SolverOptions

    assert [int(s) for s in S] == list(range(len(S)))
    for s in S:
        assert S(int(s)) is s and S(s.label) is s and str(s) == s.label and f"{s}" == s.label
    opts = SolverOptions()
    assert "max_steps = 200000" in S.MAX_STEPS.advice(1.0, opts) and "kvaerno5" in S.MAX_STEPS.advice(1.0, opts)
    assert "|p1| exceeded" in S.DIVERGED.advice(2.0, opts, "p1")
    assert json.dumps({"s": S.DIVERGED.label}) == '{"s": "diverged"}'


def test_to_dict_is_strict_json_with_nan_as_null(acrobot_design):
    import json

    sol = simulate(acrobot_design.system, IDAPBC(acrobot_design), X0, 20.0, max_steps=10, samples=5)
    assert sol.status is Status.MAX_STEPS and np.isnan(sol.x[-1]).all()
    d = json.loads(json.dumps(sol.to_dict(), allow_nan=False))
    assert d["status"] == "max_steps" and d["x"][-1] == [None] * 4 and d["x"][0] == list(X0)
    assert d["columns"] == sol.columns and d["steps"] == 10
    np.testing.assert_array_equal(sol.x, np.hstack([sol.q, sol.p, sol.xi]))


def test_one_compile_path_and_folding(acrobot_design):
    """simulate's right-hand side is the fused field; folding parameters does not change it."""
    import jax.numpy as jnp

    from idapbc.control.compile import compile_loop, fused_field

    plant = Plant.of(acrobot_design.system, friction=0.7)
    c = AdaptiveFriction(acrobot_design)
    loop = compile_loop(plant, c)
    assert loop.field() is fused_field(plant, c) and compile_loop(plant, c) is loop
    folded = fused_field(plant, c, ())
    assert folded.varying == () and folded is not loop.field()
    params = jnp.asarray(plant.parameter_vector())
    rng = np.random.default_rng(3)
    for y in rng.uniform(-2, 2, size=(5, 5)):
        a = np.asarray(loop.rhs(0.0, jnp.asarray(y), params))
        b = np.asarray(folded.rhs(0.0, jnp.asarray(y), jnp.zeros(0)))
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_memo_holds_owners_weakly():
    import gc

    from idapbc.core._memo import Memo

    class Owner:
        pass

    memo, owner, calls = Memo(), Owner(), []
    first = memo.get(owner, "k", lambda: calls.append(1) or object())
    assert memo.get(owner, "k", lambda: calls.append(1) or object()) is first and calls == [1]
    assert memo.get(owner, "other", lambda: 2) == 2
    del owner
    gc.collect()
    assert len(memo) == 0


def test_memo_is_bounded_when_values_reference_their_owners():
    """A jitted solver closes over its loop: a weak key alone would keep every loop for ever."""
    import gc
    import weakref

    from idapbc.core._memo import Memo

    class Owner:
        pass

    memo = Memo(maxsize=3)
    refs = []
    for _ in range(10):
        owner = Owner()
        memo.get(owner, "prog", lambda owner=owner: (lambda: owner))  # the value holds the owner
        refs.append(weakref.ref(owner))
    del owner
    gc.collect()
    assert len(memo) == 3
    assert sum(r() is not None for r in refs) == 3  # the evicted owners were freed
    assert all(r() is not None for r in refs[-3:])  # the most recent ones are kept
