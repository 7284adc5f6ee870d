"""The Python API, the Scenario and the command line name the same run options (as python-control
keeps its keyword arguments in step): the solver keywords of ``simulate``/``simulate_batch`` are the
fields of :class:`idapbc.SolverOptions`, every one is a Scenario field, and every Scenario field is
set by an option of ``idapbc simulate`` or is named here as set by a scenario file alone."""

import inspect
from dataclasses import fields

import numpy as np
import pytest

import idapbc
from idapbc.core import defaults as D
from idapbc.errors import SimulationInputError
from idapbc.sim.solution import SOLVER_FIELDS

#: Scenario fields with no flag of their own: set by the system argument, by a scenario file, or
#: derived from a model file.  Each entry says why.
FILE_ONLY = {
    "system": "the positional SYSTEM argument",
    "system_hash": "recorded from the model file's bytes",
    "design": "the design of a registered system (one per system today)",
    "design_parameters": "a registered design's parameters (a model file has its [design] section)",
    "divergence": "a safety bound a scenario file may change",
    "dt0": "the first step size a scenario file may change",
}


def _keywords(fn) -> set:
    return {p.name for p in inspect.signature(fn).parameters.values() if p.kind is p.KEYWORD_ONLY}


def test_solver_keywords_are_the_solver_options_fields():
    assert set(SOLVER_FIELDS) == {f.name for f in fields(idapbc.SolverOptions)}
    for fn in (idapbc.simulate, idapbc.simulate_batch):
        kw = _keywords(fn)
        assert set(SOLVER_FIELDS) <= kw, (fn.__name__, set(SOLVER_FIELDS) - kw)
        assert "options" in kw, fn.__name__
        defaults = {k: p.default for k, p in inspect.signature(fn).parameters.items()}
        for k in SOLVER_FIELDS:  # the keyword defaults are the SolverOptions defaults
            assert defaults[k] == getattr(idapbc.SolverOptions(), k), (fn.__name__, k)


def test_every_solver_field_is_a_scenario_field_with_the_same_default():
    sc = {f.name: f.default for f in fields(idapbc.Scenario)}
    for k in SOLVER_FIELDS:
        assert k in sc, k
        assert sc[k] == getattr(idapbc.SolverOptions(), k), k


def test_every_scenario_field_has_an_option_or_a_reason():
    from idapbc.cli import simulate as cmd

    set_by_flags = {o.field.split(".")[0] for o in cmd.options() if o.field}
    names = {f.name for f in fields(idapbc.Scenario)}
    missing = names - set_by_flags - set(FILE_ONLY)
    assert not missing, f"Scenario fields with neither a flag nor a reason: {sorted(missing)}"
    stale = (set(FILE_ONLY) & set_by_flags) | (set(FILE_ONLY) - names)
    assert not stale, f"FILE_ONLY entries that have a flag or are no field: {sorted(stale)}"
    unknown = set_by_flags - names - {"scenario"}  # --scenario FILE: the whole scenario
    assert not unknown, f"options naming no Scenario field: {sorted(unknown)}"


def test_scenario_solver_options_round_trip():
    s = idapbc.Scenario(system="acrobot", rtol=1e-7, max_steps=5000, dt0=1e-4)
    opts = s.solver_options
    assert isinstance(opts, idapbc.SolverOptions)
    assert (opts.rtol, opts.max_steps, opts.dt0) == (1e-7, 5000, 1e-4)
    back = idapbc.Scenario(system="acrobot").with_options(opts)
    assert back == s
    d = s.to_dict()
    assert d["dt0"] == 1e-4 and idapbc.Scenario.from_dict(d) == s
    assert "dt0" not in idapbc.Scenario(system="acrobot").to_dict()  # files without it still read alike
    with pytest.raises(SimulationInputError, match="options: expected an idapbc.SolverOptions"):
        s.with_options({"rtol": 1e-7})
    with pytest.raises(SimulationInputError, match="dt0"):
        idapbc.Scenario(system="acrobot", dt0=-1.0)


@pytest.fixture(scope="module")
def loop():
    from idapbc.design.acrobot import acrobot_design

    d = acrobot_design()
    return d, idapbc.IDAPBC(d)


def test_options_argument_runs_the_same_run_as_the_keywords(loop):
    d, ctrl = loop
    x0 = [0.3, 0.0, 0.0, 0.0]
    opts = idapbc.SolverOptions(rtol=1e-7, atol=1e-9, samples=21)
    for engine in ("jax", "auto"):
        a = idapbc.simulate(d.system, ctrl, x0, 2.0, options=opts, engine=engine)
        b = idapbc.simulate(d.system, ctrl, x0, 2.0, rtol=1e-7, atol=1e-9, samples=21, engine=engine)
        assert a.t.size == 21 and a.steps == b.steps
        np.testing.assert_array_equal(a.y, b.y)
    a = idapbc.simulate_batch(d.system, ctrl, [x0, [0.2, 0.1, 0.0, 0.0]], 2.0, options=opts, engine="jax")
    b = idapbc.simulate_batch(d.system, ctrl, [x0, [0.2, 0.1, 0.0, 0.0]], 2.0, rtol=1e-7, atol=1e-9, samples=21,
                              engine="jax")
    np.testing.assert_array_equal(a.y, b.y)


def test_a_keyword_beside_options_is_refused_not_dropped(loop):
    d, ctrl = loop
    opts = idapbc.SolverOptions(rtol=1e-7)
    with pytest.raises(SimulationInputError, match="options: atol given both"):
        idapbc.simulate(d.system, ctrl, [0.3, 0, 0, 0], 1.0, options=opts, atol=1e-3)
    with pytest.raises(SimulationInputError, match="options: samples given both"):
        idapbc.simulate_batch(d.system, ctrl, [[0.3, 0, 0, 0]], 1.0, options=opts, samples=5)
    with pytest.raises(SimulationInputError, match="options must be an idapbc.SolverOptions"):
        idapbc.simulate(d.system, ctrl, [0.3, 0, 0, 0], 1.0, options={"rtol": 1e-7})
    with pytest.raises(SimulationInputError, match="rtol"):
        idapbc.simulate(d.system, ctrl, [0.3, 0, 0, 0], 1.0, options=idapbc.SolverOptions(rtol=-1.0))
    assert D.RTOL == idapbc.SolverOptions().rtol
