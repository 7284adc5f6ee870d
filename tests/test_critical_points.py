"""Global analysis of Vd (idapbc.design.critical_points) and the certified basin (idapbc.analysis.basin)."""

import json
import math

import numpy as np
import pytest
import sympy as sp

import idapbc

if hasattr(idapbc, "configure"):
    idapbc.configure()

from idapbc import Plant, simulate
from idapbc.analysis.outcome import outcome_for  # noqa: E402
from idapbc.control.controllers import make_controller  # noqa: E402
from idapbc.design.critical_points import analyse_vd, classify_hessian  # noqa: E402
from idapbc.errors import DesignError  # noqa: E402
from idapbc.runs import zoo  # noqa: E402


@pytest.fixture(scope="module")
def acro():
    design = zoo.get("acrobot").design()
    return design, analyse_vd(design)


def _sympy_grad_hess(design, q):
    """Independent evaluation: SymPy derivatives substituted exactly, no lambdify."""
    s = design.system
    Vd = design.numeric(design.Vd)
    at = dict(zip(s.q, [sp.Float(v, 30) for v in q]))
    grad = np.array([float(sp.diff(Vd, qi).subs(at)) for qi in s.q])
    H = np.array([[float(sp.diff(Vd, a, b).subs(at)) for b in s.q] for a in s.q])
    return float(Vd.subs(at)), grad, H


def test_acrobot_lower_minimum_found_and_warned(acro):
    design, an = acro
    lows = an.lower_minima
    assert lows, an.format()
    near = min(lows, key=lambda p: np.hypot(p.q[0] + 5.955, p.q[1] - 9.601))
    assert np.hypot(near.q[0] + 5.955, near.q[1] - 9.601) < 5e-3
    # Independent check of the point, its value and its Hessian.
    v, grad, H = _sympy_grad_hess(design, near.q)
    vqe, grad_e, _ = _sympy_grad_hess(design, design.q_e)
    assert np.abs(grad).max() < 1e-8 * max(1.0, np.abs(H).max())
    assert v - vqe == pytest.approx(near.Vd_shifted, abs=1e-9)
    assert v - vqe == pytest.approx(-122.7, abs=0.05)
    eig = np.linalg.eigvalsh(H)
    assert np.allclose(eig, near.eigenvalues, rtol=1e-8)
    assert eig[0] == pytest.approx(57.27, abs=0.05) and eig[1] == pytest.approx(665.2, abs=0.5)
    assert near.kind == "minimum"
    assert any("only a local minimum" in w for w in an.warnings)
    text = an.format()
    assert "WARNING" in text and "<- q_e" in text
    assert not an.global_minimum_at_target
    d = an.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["lower_minima"] and d["counts"]["minimum"] >= 3


def test_every_reported_point_is_critical_and_target_matches_verify(acro):
    design, an = acro
    # A spread of the points (every kind, both ends of the Vd range): SymPy evaluation is slow.
    for p in an.points[::4]:
        _v, grad, H = _sympy_grad_hess(design, p.q)
        assert np.abs(grad).max() < 1e-7 * max(1.0, np.abs(H).max())
        assert classify_hessian(np.linalg.eigvalsh(H)) == p.kind
    tgt = an.target
    assert tgt is not None and tgt.kind == "minimum"
    hess_check = [c for c in design.verify(samples=8, symbolic=False).checks if c.name == "Vd strict minimum at q_e"]
    assert hess_check and hess_check[0].passed
    # No two reported points coincide.
    Q = np.array([p.q for p in an.points])
    dist = np.linalg.norm(Q[:, None] - Q[None], axis=-1) + np.eye(len(Q)) * 1e9
    assert dist.min() > 1e-4


def test_classify_hessian_kinds():
    assert classify_hessian([1.0, 2.0]) == "minimum"
    assert classify_hessian([-1.0, -2.0]) == "maximum"
    assert classify_hessian([-1.0, 2.0]) == "saddle"
    assert classify_hessian([0.0, 2.0]) == "degenerate"


def test_disk_critical_points_match_the_analytic_ones():
    """Vd = c theta cos q2 + kp (q1 - alpha3 q2)^2 / 2: critical points at q2 = k pi, q1 = alpha3 k pi."""
    design = zoo.get("disk-on-disk").design()
    a3 = design.constant_values()["alpha3"]
    small = analyse_vd(design, starts=256)
    assert [p.is_target for p in small.points] == [True]  # alpha3 * pi = 43.8 is outside |q| <= 4 pi
    an = analyse_vd(design, box=((-100, 100), (-2 * math.pi - 1, 2 * math.pi + 1)), starts=256)
    expected = {(round(a3 * k * math.pi, 3), round(k * math.pi, 3)) for k in (-2, -1, 0, 1, 2)}
    got = {(round(p.q[0], 3), round(p.q[1], 3)) for p in an.points}
    assert got == expected
    kinds = {round(p.q[1] / math.pi): p.kind for p in an.points}
    assert kinds == {-2: "minimum", -1: "saddle", 0: "minimum", 1: "saddle", 2: "minimum"}
    # Minima at q2 = +-2 pi have exactly Vd(q_e): warned.
    assert len(an.lower_minima) == 2 and an.warnings


def test_bad_box_is_one_line_error(acro):
    design, _ = acro
    with pytest.raises(DesignError, match="box"):
        analyse_vd(design, box=((0, 1),))
    with pytest.raises(DesignError, match="hi > lo"):
        analyse_vd(design, box=((1, 0), (0, 1)))


# --------------------------------------------------------------------------- certified basin

@pytest.fixture(scope="module")
def basin(acro):
    from idapbc.analysis.basin import certified_basin

    design, an = acro
    ctrl = make_controller("ida-pbc", design)
    return ctrl, certified_basin(ctrl, analysis=an)


def test_acrobot_basin_level_is_the_lowest_connecting_saddle(basin, acro):
    _design, an = acro
    ctrl, est = basin
    assert est.certified
    assert est.limited_by["kind"] == "saddle"
    saddle = [p for p in an.points if np.allclose(p.q, est.limited_by["q"])][0]
    assert est.c_star == pytest.approx(saddle.Vd_shifted)
    # The certified component holds the target and no other critical point.
    inside = [p for p in an.points if est.contains_q(p.q)]
    assert [p.is_target for p in inside] == [True]
    json.dumps(est.to_dict(), allow_nan=False)
    fig = _plot(est)
    assert fig.axes


def _plot(est):
    from idapbc.analysis.basin import plot_basin

    pts = np.array([[0.1, 0.2], [-5.9, 9.6], [3.0, -3.0]])
    return plot_basin(est, empirical=(pts, ["converged", "settled_elsewhere", "diverging"]))


def test_trajectory_inside_certified_set_converges_and_one_at_another_minimum_does_not(basin, acro):
    design, an = acro
    ctrl, est = basin
    V, mask = est.Vd_grid, est.mask
    cand = np.argwhere(mask & (V > 0.8 * est.c_star))
    i = cand[len(cand) // 2]
    q0 = [float(est.axes[0][i[0]]), float(est.axes[1][i[1]])]
    x0 = q0 + [0.0, 0.0]
    assert est.contains(x0)
    plant = Plant.of(design.system)
    sol = simulate(plant, ctrl, x0, 60.0)
    assert outcome_for(sol, ctrl, linearise=False).verdict == "converged"
    low = an.lower_minima[0]
    x1 = list(low.q) + [0.0, 0.0]
    assert not est.contains(x1)
    sol1 = simulate(plant, ctrl, x1, 20.0)
    out = outcome_for(sol1, ctrl, linearise=False)
    assert out.verdict == "settled_elsewhere" and out.detail["critical_kind"] == "minimum"


def test_no_certificate_for_classical_with_friction_and_for_prop3(acro):
    from idapbc.analysis.basin import certified_basin

    design, an = acro
    ctrl = make_controller("ida-pbc", design)
    est = certified_basin(ctrl, Plant.of(design.system, friction=2.0), analysis=an)
    assert not est.certified and "Md != M" in est.reason
    assert "no certified basin" in est.format()
    af = make_controller("adaptive-friction", design, gamma=20.0)
    est1 = certified_basin(af, Plant.of(design.system, friction=2.0), analysis=an, resolution=201)
    assert est1.certified and est1.storage == "H_z"
    # The run (hanging start, r_hat = 0, r = 2) is not in the certified set.
    assert not est1.contains(zoo.get("acrobot").x0, [0.0])


@pytest.mark.slow
def test_prop1_certified_set_with_true_friction_converges(acro, basin):
    """Prop. 1, H_z with the true friction: a state inside {H_z < c*} (estimate error included) converges."""
    from idapbc.analysis.basin import certified_basin

    design, an = acro
    _ctrl, est0 = basin
    af = make_controller("adaptive-friction", design, gamma=20.0)
    plant = Plant.of(design.system, friction=2.0)
    est = certified_basin(af, plant, analysis=an)
    assert est.c_star == pytest.approx(est0.c_star)
    V, mask = est.Vd_grid, est.mask
    cand = np.argwhere(mask & (V > 0.7 * est.c_star) & (V < 0.8 * est.c_star))
    i = cand[len(cand) // 2]
    x0 = [float(est.axes[0][i[0]]), float(est.axes[1][i[1]]), 0.0, 0.0]
    assert est.contains(x0, [0.0])  # r_hat(0) = 0, r = 2: the estimate error is in H_z
    sol = simulate(plant, af, x0, 60.0, xi0=[0.0])
    assert outcome_for(sol, af, linearise=False).verdict == "converged"
    assert np.nanmax(np.diff(sol.Hd)) <= 1e-9 * max(1.0, abs(sol.Hd[0]))
