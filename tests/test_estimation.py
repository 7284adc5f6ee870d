"""Estimators that converge (issue 12): regression, filters, DREM / gradient / concurrent, controllers."""

from __future__ import annotations

import jax
import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

import idapbc

if hasattr(idapbc, "configure"):
    idapbc.configure()
jax.config.update("jax_enable_x64", True)

from idapbc.control.controllers.estimated import EstimatedController  # noqa: E402
from idapbc.control.controllers.estimated_gains import make_estimated_controller  # noqa: E402
from idapbc.control.estimation import NoiseModel, build_regression  # noqa: E402
from idapbc.core import registry  # noqa: E402
from idapbc.core.lambdify import numpy_function  # noqa: E402
from idapbc.core.symbolic import Matrix  # noqa: E402
from idapbc.design.acrobot import acrobot_design  # noqa: E402
from idapbc.design.disk_on_disk import disk_on_disk_design  # noqa: E402
from idapbc.errors import CertificationError, GainError, ParameterError  # noqa: E402
from idapbc.model.systems.plant import Plant  # noqa: E402
from idapbc.sim.runner import simulate  # noqa: E402
from idapbc.sim.stack import keep_point, simulate_with_stack  # noqa: E402

X0_ACRO = [np.pi, 0.0, 0.0, 0.0]
X0_DISK = [0.0, 0.1, 0.0, 0.0]


@pytest.fixture(scope="module")
def acro():
    return acrobot_design()


@pytest.fixture(scope="module")
def disk():
    return disk_on_disk_design()


@pytest.fixture(scope="module")
def acro_drem(acro):
    return EstimatedController(acro, base="adaptive-friction", estimator="drem", finite_time=True)


def test_regression_is_the_plant_momentum_equation(acro, disk):
    reg = build_regression(acro.system, friction=True)
    assert reg.verify() and reg.names == ("friction",)
    # Friction regressor is -G (G^T M^-1 p): nonzero only in the actuated row.
    assert reg.Phi[0, 0] == 0 and reg.Phi[1, 0] != 0
    reg_d = build_regression(disk.system, potential=["theta"])
    assert reg_d.verify()
    assert all(sp.simplify(e) == 0 for e in reg_d.Phi.subs({q: 0 for q in disk.system.q}))  # F(q_e) = 0
    with pytest.raises(ParameterError):
        build_regression(disk.system, potential=["nope"])


def test_filter_residual_is_autonomous_symbolically(acro):
    c = EstimatedController(acro, base="adaptive-friction", estimator="gradient")
    res = c.estimator_object.filtered.residual_dynamics()
    assert all(sp.simplify(sp.expand(e)) == 0 for e in res)


def _scipy_loop(ctrl, plant_value, x0, xi0, t1):
    s = ctrl.system
    xs = list(s.x) + list(ctrl.state_symbols)
    th = list(ctrl.uncertain_symbols)
    f = numpy_function([xs, th], ctrl.certification_field().subs(ctrl.subs()))
    sol = solve_ivp(lambda t, y: np.asarray(f(y, [plant_value])).ravel(), (0, t1), np.concatenate([x0, xi0]),
                    rtol=1e-10, atol=1e-12, dense_output=True)
    eps = numpy_function([xs, th], Matrix(ctrl.estimator_object.filtered.y
                                          - ctrl.estimator_object.filtered.Phi_f * Matrix(th)).subs(ctrl.subs()))
    return sol, lambda y: np.asarray(eps(y, [plant_value])).ravel()


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_regression_residual_vanishes_along_scipy_trajectory(acro):
    """Independent integrator: the residual decays exactly like eps(0) e^{-lambda t}, and simulate agrees."""
    c = EstimatedController(acro, base="adaptive-friction", estimator="drem")
    xi0 = c.default_xi0()
    xi0[1] = 0.3  # p_f of p2 off its consistent value p2(0) = 0: a filter transient
    sol, eps = _scipy_loop(c, 2.0, np.array(X0_ACRO), xi0, 1.5)
    e0 = eps(sol.y[:, 0])
    assert np.abs(e0).max() > 1.0
    for t in (0.5, 1.0, 1.5):
        e = eps(sol.sol(t))
        np.testing.assert_allclose(e, e0 * np.exp(-c.lam * t), atol=1e-7 * np.abs(e0).max())
    ours = simulate(Plant.of(acro.system, friction=2.0), c, X0_ACRO, 1.5, xi0=xi0, samples=4, rtol=1e-10,
                    atol=1e-12)
    np.testing.assert_allclose(ours.x[-1], sol.y[:, -1], rtol=1e-5, atol=1e-6)


def test_drem_acrobot_friction_converges_and_follows_the_plant(acro, acro_drem):
    est = []
    for r in (2.0, 3.0):
        sol = simulate(Plant.of(acro.system, friction=r), acro_drem, X0_ACRO, 6.0, samples=61)
        out = acro_drem.outputs(sol)
        assert sol.success
        assert abs(out["finite_time_estimate"][-1, 0] - r) <= 0.01 * r
        assert abs(out["estimate"][-1, 0] - r) <= 0.05 * r
        assert out["Delta"][:, 0].max() > 0.1
        est.append(out["finite_time_estimate"][-1, 0])
    assert abs(est[1] - est[0] - 1.0) < 0.03  # the estimate moved with the plant's r, not a fixed number


def test_drem_disk_theta_converges_and_follows_the_plant(disk):
    c = EstimatedController(disk, base="adaptive-potential", estimator="drem", finite_time=True)
    theta = Plant.of(disk.system).value("theta")
    for true in (theta, 1.5 * theta):
        sol = simulate(Plant.of(disk.system, values={"theta": true}), c, X0_DISK, 8.0, samples=41)
        ft = c.outputs(sol)["finite_time_estimate"][:, 0]
        assert sol.success and abs(ft[-1] - true) <= 0.01 * true
        assert abs(ft[0] - theta / 2) < 1e-12  # started at theta/2 (the nominal half), not at the truth


def test_no_excitation_means_no_learning(acro, acro_drem):
    c = acro_drem
    sol = simulate(Plant.of(acro.system, friction=2.0), c, [0.0, 0.0, 0.0, 0.0], 5.0, samples=11)
    out = c.outputs(sol)
    assert np.abs(out["Delta"]).max() == 0.0
    assert np.abs(out["estimate"]).max() == 0.0  # stays at r_hat(0) = 0, far from r = 2


def test_concurrent_stack_keeping_rule():
    phi0 = np.array([[0.0]])
    stack, changed = keep_point([], phi0, np.array([[0.0]]), 2)
    assert not changed and stack == []
    stack, _ = keep_point([], np.array([[1.0]]), np.array([[2.0]]), 2)
    stack, _ = keep_point(stack, np.array([[0.5]]), np.array([[1.0]]), 2)
    stack, changed = keep_point(stack, np.array([[0.1]]), np.array([[0.2]]), 2)
    assert not changed  # a weaker point never replaces a stronger one
    stack, changed = keep_point(stack, np.array([[3.0]]), np.array([[6.0]]), 2)
    assert changed and sorted(abs(p[0, 0]) for p, _ in stack) == [1.0, 3.0]


@pytest.mark.slow
def test_concurrent_learning_converges_on_the_acrobot(acro):
    c = EstimatedController(acro, base="adaptive-friction", estimator="concurrent", record_every=0.25)
    sol, hist = simulate_with_stack(Plant.of(acro.system, friction=2.0), c, X0_ACRO, 4.0)
    est = c.outputs(sol)["estimate"][:, 0]
    assert sol.success and abs(est[-1] - 2.0) <= 0.01 * 2.0
    assert hist["lambda_min"][-1] > 0


def test_certify_names_the_cascade_argument(acro_drem):
    rep = acro_drem.certify(samples=20)
    assert rep.passed and "cascade" in rep.subject
    with pytest.raises(CertificationError, match="cascade"):
        acro_drem.closed_loop()


@pytest.mark.slow
def test_composite_certificate_holds_on_the_manifold_only(acro):
    from idapbc.control.controllers.base import Controller

    c = EstimatedController(acro, base="adaptive-friction", mode="composite", estimator="drem")
    assert c.certify(samples=20).passed
    # Off the filter manifold (y != Phi_f r) the composite term is not -k Delta^2 (r_hat - r).
    generic = Controller.sample_points.__get__(c)
    object.__setattr__(c, "sample_points", generic)
    rep = Controller.certify(c, samples=20, raise_on_failure=False)
    assert not rep.checks[0].passed


def test_noise_model_rms_and_registration(acro):
    nm = NoiseModel(sigma_q=1e-3, sigma_p=2e-3, seed=3)
    nq, np_ = nm.values(np.linspace(0, 200, 200001), 2)
    np.testing.assert_allclose(np.sqrt((nq ** 2).mean(axis=1)), 1e-3, rtol=0.1)
    np.testing.assert_allclose(np.sqrt((np_ ** 2).mean(axis=1)), 2e-3, rtol=0.1)
    assert set(registry.estimators()) >= {"gradient", "drem", "concurrent"}
    for name in registry.estimators():
        for g, spec in registry.estimator_schema(name).items():
            assert len(spec) == 4 and spec[0] in registry.GAIN_TYPES and isinstance(spec[3], str), (name, g)
    # the noise (a NoiseModel) is a Python-only gain; the integers are "int"
    assert registry.estimator("drem").gain("noise").cli is False
    assert {registry.estimator("concurrent").gain(g).type for g in ("filter_order", "stack_size", "noise_seed")} \
        == {"int"}
    c = make_estimated_controller("ce", "adaptive-friction", acro, estimator="gradient", noise=nm)
    assert c.noise is nm and c.estimator_object.noise is nm
    assert make_estimated_controller("ce", "adaptive-friction", acro).finite_time is True
    assert make_estimated_controller("composite", "adaptive-friction", acro).finite_time is False
    c = make_estimated_controller("ce", "adaptive-friction", acro, estimator="gradient", lam=3.0)
    assert c.lam == 3.0 and c.estimator == "gradient"
    with pytest.raises(GainError, match="does not take"):
        make_estimated_controller("ce", "adaptive-friction", acro, estimator="gradient", mu=0.1)
    with pytest.raises(GainError, match="unknown estimator"):
        make_estimated_controller("ce", "adaptive-friction", acro, estimator="kalman")
    with pytest.raises(GainError):
        EstimatedController(acro, estimator="drem", lam=-1.0)
    with pytest.raises(GainError, match="kalman"):
        EstimatedController(acro, estimator="kalman")


def test_int_and_object_gain_types():
    g = registry.Gain("order", "int", 1, "an order")
    assert g.coerce(3) == 3 and isinstance(g.coerce(3.0), int)
    for bad in (2.5, "2", True, float("inf"), [2.0]):
        with pytest.raises(GainError, match="order") as info:
            g.coerce(bad)
        assert "\n" not in str(info.value)
    with pytest.raises(GainError, match="cli=False"):
        registry.Gain("noise", "object")
    obj = registry.Gain("noise", "object", cli=False)
    assert obj.coerce(None) is None
    with pytest.raises(GainError, match="noise"):
        obj.coerce(NoiseModel())


@pytest.mark.slow
def test_experiment_quick_run_writes_its_outputs(tmp_path):
    import json

    from idapbc.experiments.estimation import run

    res = run(str(tmp_path), quick=True)
    data = json.loads((tmp_path / "metrics.json").read_text())
    assert {"acrobot", "disk_on_disk", "noise", "no_excitation", "claims"} <= set(data)
    assert (tmp_path / "estimation.md").read_text().startswith("## Estimates that converge")
    for f in res["figures"]:
        assert (tmp_path / f).stat().st_size > 0
    assert res["no_excitation"]["acrobot"]["max_abs_Delta"] == 0.0
    # the states claim row carries the known-friction reference and is judged on the outcome verdict
    row = next(c for c in res["claims"] if c["id"] == "estimation-acrobot-states-converged")
    assert "known friction" in row["measured"]
    ft = next(r for r in res["acrobot"] if "finite-time" in r["estimator"])
    assert (row["verdict"] == "reproduced") == (ft["outcome"] == "converged")
    assert len(data["references"]["acrobot"]) == 2
    # the 20 s states row stays; the longer horizon is an additional row with computed times
    lh = next(c for c in res["claims"] if c["id"] == "estimation-acrobot-states-converged-40s")
    assert "slowest eigenvalue" in lh["measured"] and res["long_horizon"]["acrobot"]["slowest_eigenvalue"] < 0
    # every noise row states the noise size; the filter variants have their own rows
    noise_rows = [c for c in res["claims"] if "-noise" in c["id"]]
    assert len(noise_rows) >= 3 and all("RMS" in c["statement"] for c in noise_rows)
    assert any("momentum from q" in c["statement"] for c in noise_rows)


# ---------------------------------------------------------------------- follow-up (sweep stats, noise gains, claims)


def test_sweep_statistics_compare_each_run_with_its_own_plant(acro, acro_drem):
    """estimation.summary: the final estimate of each run against that run's true value; a failed
    run is NaN and not counted; a controller without an estimator gives nothing."""
    from idapbc.control.controllers.classical import IDAPBC
    from idapbc.control.estimation.summary import format_lines, sweep_arrays, sweep_summary

    rows, true = [], []
    for r in (1.5, 2.5):
        sol = simulate(Plant.of(acro.system, friction=r), acro_drem, X0_ACRO, 2.0, samples=5)
        assert sol.success
        # the helper reads the same estimate as outputs() along the solution
        np.testing.assert_array_equal(acro_drem.estimate_of(sol.xi[-1:]),
                                      acro_drem.outputs(sol)["finite_time_estimate"][-1:])
        rows.append(sol.y[-1])
        true.append([r])
    rows.append(np.full_like(rows[0], np.nan))
    true.append([3.0])
    res = {"y_t1": np.array(rows), "theta": np.array(true), "codes": np.array([0, 0, 3])}
    arr = sweep_arrays(acro_drem, res, 4)
    est = arr["estimate_final"][:, 0]
    np.testing.assert_allclose(arr["estimate_signed_error"][:2, 0], est[:2] - [1.5, 2.5])
    assert np.all(arr["estimate_rel_error"][:2, 0] <= 0.01) and np.isnan(est[2])
    assert abs(est[1] - est[0] - 1.0) < 0.02  # each run found its own friction
    summ = sweep_summary(acro_drem, res, 4)
    d = summ["unknowns"]["friction"]
    assert d["count"] == 2 and d["fraction_within_tol"] == 1.0 and d["max_rel_error"] <= 0.01
    assert np.isclose(d["mean_error"], np.mean(est[:2] - [1.5, 2.5]))
    assert "estimate of friction" in format_lines(summ)[0]
    assert sweep_arrays(IDAPBC(acro), res, 4) == {} and sweep_summary(IDAPBC(acro), res, 4) is None


def test_cli_noise_gains_build_the_noise_model(acro):
    c = make_estimated_controller("ce", "adaptive-friction", acro, noise_q=1e-3, noise_p=2e-3, noise_seed=3.0)
    assert c.noise == NoiseModel(sigma_q=1e-3, sigma_p=2e-3, seed=3)
    assert make_estimated_controller("ce", "adaptive-friction", acro, noise_q=0.0, noise_seed=1).noise is None
    for bad, needle in (({"noise_seed": 1.5, "noise_q": 1e-3}, "noise_seed"), ({"noise_q": -1.0}, "noise_q"),
                        ({"noise_q": 1e-3, "noise": NoiseModel(sigma_q=1e-3)}, "not both")):
        with pytest.raises(GainError, match=needle):
            make_estimated_controller("ce", "adaptive-friction", acro, **bad)
    from idapbc.runs.scenario import Scenario

    r = Scenario(system="acrobot", controller="adaptive-friction", estimator="drem",
                 estimator_gains={"noise_p": 1e-3, "noise_seed": 2}).realise()
    assert r.controller.noise == NoiseModel(sigma_q=0.0, sigma_p=1e-3, seed=2)
    assert r.scenario.estimator_gains["noise_p"] == 1e-3


def test_states_claim_is_judged_against_the_known_friction_loop():
    """The Acrobot's 'states converged' claim row: its verdict is the default estimator's outcome,
    and its text carries the known-friction reference (the paper's gains without estimation)."""
    from idapbc.experiments.estimation_claims import _states_claim

    def row(name, verdict, err):
        return {"estimator": name, "outcome": verdict, "final_state_error": err, "settled_from": None,
                "within_1pct_from": 0.7}

    res = {"settings": {"acrobot": {"t1": 20.0}}, "acrobot": [row("drem finite-time (CE)", "not_settled", 0.037)]}
    c = _states_claim("acrobot", res, [row("known friction", "not_settled", 0.036)])
    assert c["verdict"] == "not reproduced" and "known" in c["why"] and "0.036" in c["measured"]
    res["acrobot"] = [row("drem finite-time (CE)", "converged", 0.005)]
    assert _states_claim("acrobot", res, [row("known friction", "converged", 0.004)])["verdict"] == "reproduced"


@pytest.mark.slow
def test_acrobot_known_friction_loop_is_itself_not_settled_at_20s(acro):
    """Issue 12 done-when 1 asks for the outcome 'converged' at t1 = 20 s.  With the friction known
    (Prop. 1's law, r_hat = r from t = 0) the paper's gains leave the Acrobot at |q - q_e| > 0.01 at
    20 s; the DREM-driven loop ends within 10% of that error (the estimator's transient costs little)."""
    from idapbc.experiments.estimation_runs import R_TRUE, _references, _row, _run

    plant = Plant.of(acro.system, friction=R_TRUE)
    refs = _references(acro, plant, X0_ACRO, 20.0, R_TRUE, acro.q_e, acro.system.angles, 201)
    known, plain = refs
    assert known["outcome"] != "converged" and known["final_state_error"] > 0.01
    assert abs(known["final_estimate"] - R_TRUE) < 1e-9  # clamped: the estimate never moved
    c = EstimatedController(acro, base="adaptive-friction", estimator="drem")
    sol, e, exc, _ = _run(plant, c, X0_ACRO, 20.0, 201)
    ours = _row("drem", sol, e, exc, R_TRUE, acro.q_e, acro.system.angles)
    assert ours["relative_error"] < 0.01
    assert abs(ours["final_state_error"] - known["final_state_error"]) <= 0.1 * known["final_state_error"]


@pytest.mark.slow
def test_noise_level_study_without_noise_is_exact():
    """experiments.estimation.noise_levels: with sigma = 0 the noise signal is identically zero, the
    floor falls back to the default eps, and the finite-time DREM estimate is exact for every seed."""
    from idapbc.experiments.estimation_noise import noise_levels

    (r,) = noise_levels(sigmas=(0.0,), seeds=(0, 1), lams=(5.0,), t1=4.0, samples=41, extra=())
    assert r["eps"] == 1e-6 and len(r["rel_final"]) == 2
    assert max(abs(v) for v in r["rel_final"]) < 1e-8 and abs(r["mean"]) < 1e-8


# ---------------------------------------------------------------- higher-order filters (docs/estimation.md §2.1)
def test_higher_order_filter_residuals_vanish_symbolically(acro, disk):
    """Per stage eps_j' = -lambda eps_j + lambda eps_{j-1}: order 2 on the Acrobot's friction regression
    (p route) and the disk-on-disk's theta regression with the momentum taken from q."""
    for design, base, kw in ((acro, "adaptive-friction", {}), (disk, "adaptive-potential", {"q_momentum": True})):
        f = EstimatedController(design, base=base, estimator="gradient", filter_order=2, **kw).estimator_object.filtered
        assert f.order == 2 and len(f.states) == 2 * (2 * design.system.n + design.system.n * 1)
        assert all(sp.simplify(sp.expand(e)) == 0 for e in f.residual_dynamics())
        # for order >= 2 the raw measured p does not enter y (no direct feedthrough of its noise)
        assert not any(f.y.has(p) for p in design.system.p)


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_higher_order_filters_converge_and_follow_the_plant(acro, disk):
    """Noise-free: order 2 (Acrobot, p route) and momentum from q (disk-on-disk) still give the exact
    finite-time estimate, for two different true values the estimator is not told."""
    c = EstimatedController(acro, base="adaptive-friction", estimator="drem", filter_order=2)
    for r in (2.0, 3.0):
        sol = simulate(Plant.of(acro.system, friction=r), c, X0_ACRO, 6.0, samples=61)
        assert sol.success and abs(c.outputs(sol)["finite_time_estimate"][-1, 0] - r) <= 0.01 * r
    c = EstimatedController(disk, base="adaptive-potential", estimator="drem", filter_order=2, q_momentum=True)
    theta = Plant.of(disk.system).value("theta")
    for true in (theta, 1.5 * theta):
        sol = simulate(Plant.of(disk.system, values={"theta": true}), c, X0_DISK, 8.0, samples=41,
                       xi0=c.default_xi0(x0=X0_DISK))
        ft = c.outputs(sol)["finite_time_estimate"][:, 0]
        assert sol.success and abs(ft[-1] - true) <= 0.01 * true and abs(ft[0] - theta / 2) < 1e-12


def test_q_momentum_and_filter_order_refuse_what_they_cannot_do(acro, disk):
    from idapbc.errors import ParametrisationError

    with pytest.raises(ParametrisationError, match="constant inertia"):
        EstimatedController(acro, base="adaptive-friction", filter_order=2, q_momentum=True)
    with pytest.raises(GainError, match="filter_order >= 2"):
        EstimatedController(disk, base="adaptive-potential", q_momentum=True)
    for bad in (0, 1.5, 9, "two"):
        with pytest.raises(GainError, match="filter_order"):
            EstimatedController(disk, base="adaptive-potential", filter_order=bad)
    c = make_estimated_controller("ce", "adaptive-potential", disk, filter_order=2.0, q_momentum=True)
    assert c.filter_order == 2 and c.q_momentum is True and c.gain_values()["filter_order"] == 2


def _noisy_disk_runs(disk, seeds, t1, **kw):
    """Final relative FT-DREM error and the RMS of the regression residual y - Phi_f theta (row 2) along
    noisy disk-on-disk runs (noise RMS 1e-3 on q and p, eps at the noise floor, as the noise study)."""
    from idapbc.control.estimation.noise import regressor_noise_floor

    theta = float(Plant.of(disk.system).value("theta"))
    ref = EstimatedController(disk, base="adaptive-potential")
    finals, resid = [], []
    for seed in seeds:
        nm = NoiseModel(sigma_q=1e-3, sigma_p=1e-3, seed=seed)
        eps = max(regressor_noise_floor(ref.estimator_object.regression, nm, disk.q_e, ref.subs()), 1e-6)
        c = EstimatedController(disk, base="adaptive-potential", noise=nm, eps=eps, **kw)
        sol = simulate(Plant.of(disk.system), c, X0_DISK, t1, samples=20 * int(t1) + 1, xi0=c.default_xi0(x0=X0_DISK))
        assert sol.success
        e = c.estimator_object
        xs = [list(disk.system.q), list(disk.system.p), list(c.state_symbols)]
        f = numpy_function(xs, Matrix(e.filtered.y_measured(e.measured[1], e.measured[0])
                                      - e.filtered.Phi_f * theta).subs(c.subs()))
        r = np.asarray(f(sol.q, sol.p, sol.xi)).reshape(sol.t.size, -1)[:, 1]
        resid.append(float(np.sqrt(np.mean(r ** 2))))
        finals.append(float(c.outputs(sol)["finite_time_estimate"][-1, 0] / theta - 1))
    return np.asarray(finals), np.asarray(resid)


def _filter_noise_rms(disk, order, q_momentum, t1=4.0):
    """RMS over [1, t1] s of the residual y - Phi_f theta (row 2) of FilteredRegression's own rates and y,
    driven by measurement noise alone (plant at rest at q_e, u = 0), integrated with SciPy."""
    from idapbc.control.estimation.regression import FilteredRegression

    s = disk.system
    reg = build_regression(s, potential=["theta"])
    f = FilteredRegression(reg, 5.0, order=order, momentum="q" if q_momentum else "p")
    tau = sp.Symbol("tau", real=True)
    nq, np_ = NoiseModel(sigma_q=1e-3, sigma_p=1e-3, seed=0).signals(tau, s.n)
    q_m, p_m = Matrix(Matrix(s.q) + nq), Matrix(Matrix(s.p) + np_)
    at_rest = {v: 0 for v in list(s.q) + list(s.p)} | {t: Plant.of(s).value(t.name) for t in s.M.free_symbols}
    theta = Plant.of(s).value("theta")
    rates = f.rates(Matrix.zeros(s.m, 1), q_m, p_m).xreplace(at_rest)
    resid = Matrix(f.y_measured(p_m, q_m) - f.Phi_f * theta).xreplace(at_rest)
    rhs = numpy_function([[tau], list(f.states)], rates)
    res = numpy_function([[tau], list(f.states)], resid)
    x0 = np.asarray(f.consistent_state([0.0, 0.0], [0.0, 0.0]))
    sol = solve_ivp(lambda t, x: np.asarray(rhs([t], x), float).ravel(), (0.0, t1), x0, rtol=1e-8, atol=1e-12,
                    t_eval=np.linspace(1.0, t1, 601), method="DOP853")
    r = np.array([np.asarray(res([t], x), float).ravel()[1] for t, x in zip(sol.t, sol.y.T)])
    return float(np.sqrt(np.mean(r ** 2)))


def test_second_order_filter_lowers_the_noise_in_the_regression(disk):
    """Measured property of §2.1: the noise that reaches the regression residual y - Phi_f theta is lower
    with filter order 2 than with order 1 (no direct feedthrough of p), and lower again with the momentum
    taken from q (no p at all); each at least by the factor the filters' gains over the band predict
    to within a margin (order 2 vs 1: RMS gain 1.23 / 4.8, asserted only as < 1/2)."""
    r1 = _filter_noise_rms(disk, 1, False)
    r2 = _filter_noise_rms(disk, 2, False)
    rq = _filter_noise_rms(disk, 2, True)
    assert r2 < 0.5 * r1 and rq < 0.5 * r2


@pytest.mark.slow
def test_second_order_filter_lowers_the_noise_along_the_closed_loop(disk):
    """The same property along noisy closed-loop runs (the estimator's own y, Phi_f, simulate())."""
    _, r1 = _noisy_disk_runs(disk, (0,), 2.0)
    _, r2 = _noisy_disk_runs(disk, (0,), 2.0, filter_order=2)
    _, rq = _noisy_disk_runs(disk, (0,), 2.0, filter_order=2, q_momentum=True)
    assert r2[0] < r1[0] and rq[0] < r2[0]


@pytest.mark.slow
def test_q_momentum_cuts_the_noise_induced_spread(disk):
    """Over a few noise seeds the finite-time estimate's RMS error and spread drop with the momentum from q
    compared with the first-order filter of p (the property the noise study measures)."""
    seeds = (0, 1, 2, 3)
    f1, _ = _noisy_disk_runs(disk, seeds, 30.0)
    fq, _ = _noisy_disk_runs(disk, seeds, 30.0, filter_order=2, q_momentum=True)
    assert np.sqrt(np.mean(fq ** 2)) < np.sqrt(np.mean(f1 ** 2))
    assert np.std(fq) < np.std(f1)


def test_noise_and_longer_horizon_claim_rows_state_their_sizes():
    """The claims rows of the noise settings and noise_levels name the noise RMS (and the filter); the
    longer-horizon row is judged on the settle times against the known-friction loop, not on a typed number."""
    from idapbc.experiments.estimation_claims import _long_horizon_claim, _noise_level_row, _noise_row

    v = {"sigma_q": 1e-3, "sigma_p": 2e-3, "filter_order": 2, "q_momentum": True, "relative_bias": -0.003,
         "spread_std": 0.0002, "seeds": [0, 1]}
    row = _noise_row("disk_on_disk", "k", v, 0.05, "rid")
    assert "0.001 rad on q" in row["statement"] and "0.002 on p" in row["statement"] and "momentum from q" in row["statement"]
    assert row["verdict"] == "reproduced"
    assert _noise_row("disk_on_disk", "k", v | {"relative_bias": 0.02}, 0.05, "rid")["verdict"] == "not reproduced"
    lv = {"sigma_q": 3e-4, "sigma_p": 3e-4, "lam": 5.0, "eps": 1e-5, "mean": 0.02, "se": 0.01, "std": 0.03,
          "rms": 0.04, "seeds": [0, 1, 2]}
    r = _noise_level_row(lv)
    assert "0.0003 rad on q" in r["statement"] and r["verdict"] == "not reproduced"

    def lh(t_main, t_known):
        rows = [{"loop": loop, "err_20": 0.037, "err_t1": 1e-3, "settled_from": t, "predicted_settle": 27.0}
                for loop, t in (("drem", t_main), ("known", t_known))]
        return {"t1": 40.0, "tol": 0.01, "slowest_eigenvalue": -0.181, "time_constant": 5.52, "rows": rows}
    assert _long_horizon_claim("acrobot", lh(27.2, 27.0))["verdict"] == "reproduced"
    assert _long_horizon_claim("acrobot", lh(29.0, 27.0))["verdict"] == "not reproduced"
    assert _long_horizon_claim("acrobot", lh(None, 27.0))["verdict"] == "not reproduced"
    assert "5.52 s" in _long_horizon_claim("acrobot", lh(27.2, 27.0))["why"]
