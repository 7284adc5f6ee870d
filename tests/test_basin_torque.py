"""Catch basin under a torque bound (idapbc.analysis.basin_torque, basin_grid, basin_fibre)."""

import json
import math

import numpy as np
import pytest

import idapbc

if hasattr(idapbc, "configure"):
    idapbc.configure()

from idapbc import Plant, simulate  # noqa: E402
from idapbc.analysis.basin import certified_basin  # noqa: E402
from idapbc.analysis.basin_fibre import abs_ball_max, ball_max, ball_parts, fibre_abs_max  # noqa: E402
from idapbc.analysis.basin_torque import catch_basin  # noqa: E402
from idapbc.control.controllers import make_controller  # noqa: E402
from idapbc.core.lambdify import numpy_function  # noqa: E402
from idapbc.errors import OptionError  # noqa: E402
from idapbc.runs import zoo  # noqa: E402

#: Coarser than the defaults, for speed; the properties tested hold at any resolution.
RES, TRES = 201, 121


def _loaded(name):
    design = zoo.get(name).design()
    ctrl = make_controller("ida-pbc", design)
    return design, ctrl, certified_basin(ctrl, resolution=RES)


@pytest.fixture(scope="module")
def acro():
    return _loaded("acrobot")


@pytest.fixture(scope="module")
def disk():
    return _loaded("disk-on-disk")


@pytest.fixture(scope="module")
def acro6(acro):
    _design, ctrl, est = acro
    return catch_basin(ctrl, u_max=6.0, basin=est, torque_resolution=TRES)


def _numeric(design):
    """Independent evaluations: u (eqs. 7-10), Hd (eq. 4), Vd - Vd(q_e) and Md, straight from SymPy."""
    s = design.system
    u = numpy_function([s.q, s.p], design.numeric(design.u))
    Hd = numpy_function([s.q, s.p], design.numeric(design.Hd))
    V = numpy_function([s.q], design.numeric(design.Vd_shifted))
    Md = numpy_function([s.q], design.numeric(design.Md))
    return (lambda q, p: np.abs(np.asarray(u(q, p), float)).reshape(len(q), -1)), Hd, V, Md


# --------------------------------------------------------------------------- the fibre maximum

@pytest.mark.parametrize("n", [1, 2, 3])
def test_dual_bound_is_an_upper_bound_attained_by_a_feasible_point(n):
    rng = np.random.default_rng(n)
    for trial in range(300):
        a = rng.normal()
        bt = rng.normal(size=n) * rng.choice([0.0, 1e-6, 1.0, 30.0])
        k = rng.normal(size=n) * rng.choice([0.0, 0.1, 1.0, 30.0])
        if trial % 5 == 0:
            bt[np.argmax(k)] = 0.0  # the "hard case" of the trust-region subproblem
        up, lo, w = ball_max(np.array(a), bt, k)
        assert np.linalg.norm(w) <= 1 + 1e-12
        assert lo == pytest.approx(a + bt @ w + k @ (w * w), abs=1e-12)
        W = rng.normal(size=(20000, n))
        W /= np.linalg.norm(W, axis=1)[:, None]
        W[::2] *= rng.uniform(size=(10000, 1)) ** (1 / n)
        sampled = np.max(a + W @ bt + (W * W) @ k)
        scale = 1 + abs(a) + np.abs(bt).sum() + np.abs(k).sum()
        assert up >= sampled - 1e-12 * scale
        assert up - lo <= 1e-7 * scale  # the bound is the maximum


def test_affine_case_is_the_closed_form(disk):
    """Disk-on-disk: M and Md constant, u affine in p: max |u| over the ellipsoid is
    |u(q, 0)| + r sqrt(b^T Md b), b = du/dp."""
    design, _ctrl, _est = disk
    u, _Hd, _V, Md = _numeric(design)
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, size=(50, 2))
    r = rng.uniform(0, 0.1, size=50)
    a = np.asarray(_signed_u(design)(q, np.zeros_like(q)), float)[:, 0]
    b = np.stack([_signed_u(design)(q, np.eye(2)[j][None].repeat(50, 0))[:, 0] - a for j in range(2)], -1)
    M = np.asarray(Md(q), float).reshape(50, 2, 2)
    closed = np.abs(a) + r * np.sqrt(np.einsum("yi,yij,yj->y", b, M, b))
    got = _fibre_bound(design, q, r)
    assert np.allclose(got, closed, rtol=1e-12, atol=1e-15)


def _signed_u(design):
    s = design.system
    f = numpy_function([s.q, s.p], design.numeric(design.u))
    return lambda q, p: np.asarray(f(q, p), float).reshape(len(q), -1)


def _fibre_bound(design, q, r, family=0):
    from idapbc.analysis.basin_grid import Setup

    setup = Setup(design)
    a, b, C = setup.coef(q)
    L = np.linalg.cholesky(np.asarray(setup.Md(q), float).reshape(len(q), 2, 2))
    beta0, k0, _V = ball_parts(b, C, L)
    up, _lo, _w = fibre_abs_max(a[:, [family]], beta0[:, [family]], k0[:, [family]], r)
    return up[:, 0]


def test_quadratic_case_agrees_with_dense_sampling(acro):
    """Acrobot: M(q2) makes u quadratic in p.  On random q the bound equals the maximum of |u|
    sampled densely over the ellipsoid 1/2 p^T Md^-1 p <= r^2 / 2 (boundary and interior)."""
    design, _ctrl, _est = acro
    u, _Hd, _V, Md = _numeric(design)
    rng = np.random.default_rng(1)
    q = rng.uniform(-3, 3, size=(20, 2))
    r = rng.uniform(0.5, 6.0, size=20)
    got = _fibre_bound(design, q, r)
    th = np.linspace(0, 2 * np.pi, 4001)
    W = np.concatenate([np.stack([np.cos(th), np.sin(th)], -1)[None] * s for s in (1.0, 0.6, 0.2)], 1)[0]
    for qi, ri, g in zip(q, r, got):
        L = np.linalg.cholesky(np.asarray(Md(qi[None]), float).reshape(2, 2))
        P = ri * W @ L.T
        sampled = u(np.repeat(qi[None], len(P), 0), P).max()
        assert g >= sampled * (1 - 1e-12)
        assert g <= sampled * (1 + 1e-6)


def test_abs_bound_is_the_larger_side():
    up, lo, _w = abs_ball_max(np.array([-2.0]), np.array([[0.5, 0.0]]), np.array([[0.0, 0.0]]))
    assert up[0] == pytest.approx(2.5) and lo[0] == pytest.approx(2.5)


# --------------------------------------------------------------------------- the set

def test_without_a_bound_c_is_the_certified_basin_level(acro):
    design, ctrl, est = acro
    cb = catch_basin(ctrl, u_max=math.inf, resolution=RES, torque_resolution=TRES)
    assert cb.certified and cb.c == est.c_star and cb.c_basin == est.c_star
    assert cb.limited_by["kind"] == "saddle"
    # a bound far above the worst |u| over the basin changes nothing either
    big = catch_basin(ctrl, u_max=1e6, basin=est, torque_resolution=TRES)
    assert big.c == est.c_star and big.worst_u[0] < 1e6


def test_c_does_not_grow_as_the_bound_shrinks(disk):
    _design, ctrl, est = disk
    cs = [catch_basin(ctrl, u_max=u, basin=est, torque_resolution=TRES).c for u in (1.0, 0.1, 0.03, 0.01)]
    assert cs[0] == est.c_star  # 1 N m is above the worst |u| over the basin (about 0.15)
    assert all(b < a for a, b in zip(cs, cs[1:])), cs
    # near the target |u| is about linear in the state and Hd quadratic: c scales like u_max^2
    assert cs[2] / cs[3] == pytest.approx(9.0, rel=0.1)


def _sample_in_set(cb, design, n_try, seed, level=None):
    """Uniform states in the box of the set's extent (scaled to ``level``), kept when Hd <= level
    and, at level c, when the set holds them."""
    _u, Hd, _V, _Md = _numeric(design)
    level = cb.c if level is None else level
    grow = math.sqrt(level / cb.c)
    lo = np.array([v[0] for v in cb.extent.values()]) * grow
    hi = np.array([v[1] for v in cb.extent.values()]) * grow
    X = np.random.default_rng(seed).uniform(lo, hi, size=(n_try, len(lo)))
    n = len(lo) // 2
    keep = np.asarray(Hd(X[:, :n], X[:, n:]), float) <= level
    X = X[keep]
    if level == cb.c:
        X = X[[cb.contains(x) for x in X]]
    return X


def test_sampled_states_inside_respect_the_bound(acro, acro6):
    design, _ctrl, _est = acro
    cb = acro6
    assert cb.certified and cb.limited_by["kind"] == "torque bound"
    u, Hd, V, Md = _numeric(design)
    X = _sample_in_set(cb, design, 40000, 0)
    assert len(X) > 500
    n = 2
    worst = u(X[:, :n], X[:, n:]).max()
    # the worst states are on the fibres' boundary: push the samples' momenta onto it
    q = X[:, :n]
    r = np.sqrt(2 * np.maximum(cb.c - np.asarray(V(q), float), 0.0))
    L = np.linalg.cholesky(np.asarray(Md(q), float).reshape(-1, 2, 2))
    th = np.random.default_rng(1).uniform(0, 2 * np.pi, len(q))
    P = r[:, None] * np.einsum("yij,yj->yi", L, np.stack([np.cos(th), np.sin(th)], -1))
    assert np.all(np.asarray(Hd(q, P), float) <= cb.c * (1 + 1e-9))
    worst = max(worst, u(q, P).max())
    assert worst <= 6.0
    assert worst > 0.9 * 6.0  # the samples reach the bound: the test has teeth
    assert cb.worst_u[0] <= 6.0 and cb.worst_state_u[0] <= cb.worst_u[0]
    assert Hd(np.array(cb.worst_state[:2]), np.array(cb.worst_state[2:])) <= cb.c * (1 + 1e-9)


def test_states_just_above_c_exceed_the_bound(acro, acro6):
    design, _ctrl, _est = acro
    cb = acro6
    assert cb.c_upper is not None and cb.c < cb.c_upper < 1.1 * cb.c
    u, _Hd, V, Md = _numeric(design)
    level = 1.1 * cb.c
    X = _sample_in_set(cb, design, 40000, 2, level=level)
    q = X[:, :2]
    r = np.sqrt(2 * np.maximum(level - np.asarray(V(q), float), 0.0))
    L = np.linalg.cholesky(np.asarray(Md(q), float).reshape(-1, 2, 2))
    th = np.linspace(0, 2 * np.pi, 64, endpoint=False)
    W = np.stack([np.cos(th), np.sin(th)], -1)
    P = r[:, None, None] * np.einsum("yij,kj->yki", L, W)
    over = u(np.repeat(q, len(th), 0), P.reshape(-1, 2)).max()
    assert over > 6.0


def test_extent_and_report(acro6):
    cb = acro6
    assert set(cb.extent) == {"q1", "q2", "p1", "p2"}
    assert all(lo < 0 < hi for lo, hi in cb.extent.values())
    d = cb.to_dict()
    json.dumps(d, allow_nan=False)
    for key in ("c", "extent", "worst_u", "u_max", "margin", "resolution", "method", "c_upper"):
        assert key in d
    assert d["worst_u"][0] == pytest.approx(d["worst_u_nodes"][0], rel=0.05)
    text = cb.format()
    assert "limited by the torque bound" in text and "extent" in text


def test_simulation_from_states_inside_converges_under_saturation(acro, acro6):
    from idapbc.analysis.outcome import outcome_for

    design, ctrl, _est = acro
    cb = acro6
    plant = Plant.of(design.system, u_max=6.0)
    X = _sample_in_set(cb, design, 20000, 3)
    starts = [X[0], X[len(X) // 2], np.array(cb.worst_state)]
    for x0 in starts:
        assert cb.contains(x0)
        sol = simulate(plant, ctrl, x0, 20.0)
        assert outcome_for(sol, ctrl, plant=plant, linearise=False).verdict == "converged"
        m = sol.input_metrics()
        assert m["peak_abs_u"] <= 6.0 and m["saturated_fraction"] == 0.0
        assert np.nanmax(np.diff(sol.Hd)) <= 1e-9 * max(1.0, abs(sol.Hd[0]))


# --------------------------------------------------------------------------- refusals

def test_refusals(acro):
    design, ctrl, est = acro
    for bad in (0.0, -1.0, float("nan"), [1.0, 2.0], "x"):
        with pytest.raises(OptionError):
            catch_basin(ctrl, u_max=bad, basin=est)
    with pytest.raises(OptionError):
        catch_basin(ctrl, basin=est)  # no bound and no plant with one
    af = make_controller("adaptive-friction", design, gamma=20.0)
    out = catch_basin(af, u_max=6.0)
    assert not out.certified and "classical IDA-PBC" in out.reason
    fr = catch_basin(ctrl, Plant.of(design.system, friction=2.0), u_max=6.0, resolution=RES)
    assert not fr.certified and "Md != M" in fr.reason
    assert fr.format().startswith("no certified catch basin")
    json.dumps(fr.to_dict(), allow_nan=False)


def test_cli_verify_prints_the_catch_basin(capsys):
    from idapbc.cli import main

    assert main(["verify", "disk-on-disk", "--u-max", "0.01", "--json", "--starts", "64"]) == 0
    d = json.loads(capsys.readouterr().out)["catch_basin"]
    assert d["certified"] and d["u_max"] == [0.01] and d["worst_u"][0] <= 0.01
    assert d["limited_by"]["kind"] == "torque bound"
    for bad, msg in (("0", "positive"), ("inf", "finite"), ("1,2", "one bound")):
        assert main(["verify", "disk-on-disk", "--u-max", bad]) == 2
        err = capsys.readouterr().err.strip()
        assert msg in err and len(err.splitlines()) == 1
