"""idapbc.analysis.torque: gain search for the smallest peak torque, torque-bound and sample-period bisections."""

import math

import numpy as np
import pytest

from idapbc.analysis import torque
from idapbc.errors import SimulationInputError
from idapbc.runs.scenario import Scenario


@pytest.fixture(scope="module")
def acrobot():
    return Scenario("acrobot", t1=40.0).realise()


def test_gain_grid_is_the_full_product():
    g = torque.gain_grid({"k0": [-350, -300], "kv": [6, 12, 24]})
    assert len(g) == 6 and {tuple(sorted(d.items())) for d in g} == {
        (("k0", a), ("kv", b)) for a in (-350, -300) for b in (6, 12, 24)}


def test_candidates_where_the_design_fails_are_invalid_not_run(acrobot):
    r = acrobot
    # k0 = +350 turns Vd's minimum at the upright position into a saddle (eq. 5)
    res = torque.search_gains(r.design, r.plant, r.x0, r.t1, [{"k0": 350.0}, {"k0": 350.0, "kv": 5.0}])
    assert res.best is None and [t.verdict for t in res.trials] == ["invalid", "invalid"]
    assert all(math.isnan(t.peak_abs_u) for t in res.trials)
    with pytest.raises(SimulationInputError, match="at least one"):
        torque.search_gains(r.design, r.plant, r.x0, r.t1, [])


def test_acrobot_candidates_start_at_the_paper_gains():
    c = torque.acrobot_candidates(seed=1, count=4)
    assert c[0] == {"k0": -350.0, "ku": 10.0, "kv": 12.0} and len(c) == 4
    assert all(-700 <= d["k0"] <= -100 and 2 <= d["ku"] <= 40 and 3 <= d["kv"] <= 48 for d in c[1:])


@pytest.mark.slow
def test_search_and_bound_on_the_acrobot_swing_up(acrobot):
    """The search keeps a converged candidate with the smallest peak; the bisection's best bound
    converges with |u| <= bound, and every bound below it that was tried did not converge."""
    from idapbc.control.controllers import IDAPBC

    r = acrobot
    cands = [{"k0": -350.0, "ku": 10.0, "kv": 12.0}, {"k0": -530.384316713139, "ku": 2.2116980577652336,
                                                       "kv": 22.683703304494102}]
    res = torque.search_gains(r.design, r.plant, r.x0, r.t1, cands, samples=2001)
    conv = [t for t in res.trials if t.verdict == "converged"]
    assert res.best is not None and res.best.peak_abs_u == min(t.peak_abs_u for t in conv)
    ctrl = IDAPBC(r.design, model_values=dict(res.best.setting))
    b = torque.smallest_bound(r.plant, ctrl, r.x0, r.t1, low=2.0, iterations=3, samples=2001)
    best = b.best
    assert best.verdict == "converged" and best.setting["u_max"] is not None
    assert best.peak_abs_u <= best.setting["u_max"] < b.extra["unsaturated_peak"]
    for t in b.trials[1:]:
        assert t.peak_abs_u <= t.setting["u_max"] * (1 + 1e-12)
        if t.setting["u_max"] < best.setting["u_max"]:
            assert t.verdict != "converged"
    assert np.isfinite(best.rms_u) and best.saturated_fraction > 0
