"""The warm CLI path of the C engine: everything a ``simulate`` prints besides the integration
(names, the realised scenario, the outcome's equilibrium and linearisation, the monitor's claim)
stored with the generated source, keyed by the scenario, so a warm run imports neither JAX nor SymPy.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from idapbc.core import cache
from idapbc.errors import CEngineUnsupported, SimulationInputError
from idapbc.sim.engine_c import _SUPPORTS, ABI, CLoop, generate, solution_from, solution_meta, supported


@dataclass
class Plan:
    """Everything a warm ``idapbc simulate --engine c`` needs, without SymPy or JAX."""

    loop: CLoop
    scenario: dict  # the realised scenario (every default filled in)
    start: np.ndarray
    t1: float
    options: dict
    meta: dict
    q_e: tuple
    angles: tuple
    eigs: Any  # linearisation eigenvalues (classical controllers), or None
    monitor: dict  # equation, blocks, notes, controller key
    plant_info: dict = field(default_factory=dict)  # names, values, kinds, units (the sweep's parameters)
    uncertain_names: tuple = ()
    inertia: Any = None  # M(q) at the plant's values (NumpyCode): x0 is checked with it

    def classical_eigs(self):
        """The linearisation eigenvalues computed with the plan (classical controllers), else None."""
        return self.eigs if self.loop.k == 0 else None

_REALISED: dict = {}
_DESIGNS: dict = {}


def _plan_from(realised, varying=()) -> Plan:
    from idapbc.analysis.monitor import _notes
    from idapbc.sim.solution import SOLVER_FIELDS, solver_options

    opts_d = dict(realised.options)
    reason = supported(realised.controller, solver=opts_d.get("solver", "tsit5"),
                       sample_period=opts_d.get("sample_period"), noise=opts_d.get("noise"))
    if reason:
        raise CEngineUnsupported(reason)
    loop = generate(realised.plant, realised.controller, opts_d.get("solver", "tsit5"), varying)
    loop.library()
    plant = realised.plant
    ctrl = realised.controller
    design = ctrl.design
    eigs = None
    if ctrl.n_states == 0:  # the equilibrium does not depend on the run: linearise once, here
        try:
            from idapbc.analysis.robustness import linearise

            eigs = np.asarray(linearise(ctrl, realised.plant)["eigenvalues"])
        except Exception:  # noqa: BLE001 - as outcome_for: no equilibrium, no time constant
            eigs = None
    pch = ctrl.closed_loop()
    solver_options(0.0, realised.t1, **{k: opts_d[k] for k in SOLVER_FIELDS})
    return Plan(loop, realised.scenario.to_dict(), np.concatenate([np.ravel(realised.x0), np.ravel(realised.xi0)]),
                float(realised.t1), opts_d, solution_meta(realised.plant, ctrl, 0.0, realised.t1),
                tuple(float(v) for v in design.q_e), tuple(bool(a) for a in design.system.angles), eigs,
                {"controller": ctrl.key, "equation": pch.equation,
                 "blocks": tuple((str(nm), tuple(int(i) for i in idx), bool(c)) for nm, idx, c in pch.blocks),
                 "notes": _notes(ctrl, realised.plant)},
                {"names": tuple(plant.parameter_names), "base": np.asarray(plant.parameter_vector(), dtype=float),
                 "parameters": tuple((p.name, p.kind, p.unit) for p in plant.parameters),
                 "system_parameter_names": tuple(plant.system.parameter_names), "u_max": plant.u_max,
                 "system": plant.system.name},
                tuple(ctrl.uncertain_names), _inertia(plant))


def _inertia(plant):
    from idapbc.errors import ExportUnsupported
    from idapbc.sim.exported import inertia_code

    try:
        return inertia_code(plant)
    except ExportUnsupported:  # no stored code: the traced path (simulate) checks x0 instead
        return None


def cli_plan(scenario, varying=()) -> Plan:
    """The :class:`Plan` of a (not yet realised) scenario: from the artefact cache when warm.
    ``varying``: plant parameters that stay per-trajectory arguments (a sweep's ``--param``)."""
    from idapbc.runs.scenario import Scenario

    reason = supported(None, solver=scenario.solver, sample_period=scenario.sample_period,
                       noise=scenario.noise_std > 0)
    if reason is None and scenario.estimator is not None:
        reason = f"estimator: {_SUPPORTS}; use --engine jax"
    if reason:
        raise CEngineUnsupported(reason)
    from idapbc.core import defaults as D

    # The plan does not depend on the initial state, horizon or tolerances: one plan serves every
    # run of a closed loop (a new --x0 must not pay SymPy printing and a linearisation again).
    generic = scenario.replace(x0=None, xi0=None, t1=None, rtol=D.RTOL, atol=D.ATOL, max_steps=D.MAX_STEPS,
                               samples=D.SAMPLES, divergence=D.DIVERGENCE)
    parts = {"scenario": generic.to_dict(), "abi": ABI, "varying": sorted(varying)}

    def build_plan():
        from idapbc.core._jax import configure

        configure(x64=True)
        return _plan_from(Scenario.from_dict(generic.to_dict()).realise(), tuple(varying))

    return specialise(cache.cached("cplan", parts, build_plan), scenario)


def specialise(plan: Plan, scenario) -> Plan:
    """The plan of a generic scenario with this run's x0, xi0, t1 and solver options, checked and
    filled in as :meth:`idapbc.runs.scenario.Scenario.realise` does."""
    import dataclasses

    from idapbc.runs.scenario import Scenario
    from idapbc.sim.solution import SOLVER_FIELDS

    n2, k = 2 * plan.loop.n, plan.loop.k
    x0 = tuple(float(v) for v in scenario.x0) if scenario.x0 is not None else tuple(plan.start[:n2].tolist())
    if len(x0) != n2:
        raise SimulationInputError(f"x0: needs {n2} numbers (q then p), got {len(x0)}")
    if plan.inertia is not None:
        from idapbc.sim.exported import check_start_code

        check_start_code(plan.inertia, x0, plan.meta["coordinate_names"])
    xi0 = tuple(float(v) for v in scenario.xi0) if scenario.xi0 is not None else tuple(plan.start[n2:].tolist())
    if len(xi0) != k:
        raise SimulationInputError(f"xi0: needs {k} numbers (the controller states "
                                   f"{', '.join(plan.meta['state_names']) or 'none'}), got {len(xi0)}")
    t1 = float(scenario.t1) if scenario.t1 is not None else plan.t1
    run = {name: getattr(scenario, name) for name in SOLVER_FIELDS}
    full = Scenario.from_dict(plan.scenario).replace(x0=x0, xi0=xi0, t1=t1, **run)
    return dataclasses.replace(plan, scenario=full.to_dict(), start=np.asarray(x0 + xi0, dtype=float), t1=t1,
                               options=dict(plan.options, **run), meta=dict(plan.meta, t1=t1))


class LazyDesign:
    """A cached plan's design: ``q_e`` from the plan; any other attribute realises the scenario
    (SymPy) once, through ``realise(plan)``.  The JAX engine's warm path uses it as it is."""

    def __init__(self, plan, realise: Callable):
        self._plan = plan
        self._realise_plan = realise
        self._design = None
        self.q_e = plan.q_e

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        if self._design is None:
            self._design = self._realise_plan(self._plan).controller.design
        return getattr(self._design, name)


class _LazyDesign(LazyDesign):
    """The scenario's design for the outcome's rest-point check: Vd, its gradient and Hessian
    from the generated C (nominal values); anything else realises the design (SymPy)."""

    def __init__(self, plan: Plan):
        super().__init__(plan, _realise)

    def critical_functions(self, vd_values=None):
        """``(Vd, grad Vd, Hessian)`` functions of q, as :func:`idapbc.design.critical_points.vd_functions`."""
        if vd_values:
            from idapbc.design.critical_points import vd_functions

            return vd_functions(_realise(self._plan).controller.design, vd_values)[:3]
        loop = self._plan.loop
        return (lambda q: loop.vd(q)[0], lambda q: loop.vd(q)[1], lambda q: loop.vd(q)[2])


def _lazy_design(plan: Plan) -> _LazyDesign:
    """One lazy design per plan (the outcome module caches Vd's functions per design object)."""
    hit = _DESIGNS.get(id(plan))
    if hit is None or hit._plan is not plan:
        hit = _DESIGNS[id(plan)] = _LazyDesign(plan)
    return hit


def _realise(plan: Plan):
    key = id(plan)
    if key not in _REALISED:
        from idapbc.core._jax import configure
        from idapbc.runs.scenario import Scenario

        configure(x64=True)
        _REALISED[key] = Scenario.from_dict(plan.scenario).realise()
    return _REALISED[key]


def run_plan(plan: Plan):
    """``(Solution, summary)`` of a plan: the run, its outcome verdict and certificate monitor,
    as :func:`idapbc.analysis.summary.run_summary` computes them for the JAX engine."""
    from idapbc.sim.solution import SOLVER_FIELDS, solver_options

    o = plan.options
    opts = solver_options(0.0, plan.t1, **{k: o[k] for k in SOLVER_FIELDS})
    if np.abs(plan.start).max(initial=0.0) > opts.divergence:  # as simulate()
        names = plan.meta["state_names_full"]
        j = int(np.argmax(np.abs(plan.start)))
        raise SimulationInputError(
            f"the initial {names[j]} = {plan.start[j]:g} is already beyond divergence = {opts.divergence:g}; "
            "pass a larger divergence bound")
    out = plan.loop.run(plan.start[None, :], None, 0.0, plan.t1, opts, threads=1)
    sol = solution_from(plan.loop, out, opts, plan.meta)
    return sol, summary(plan, sol)


class PlanEvaluator:
    """What :func:`idapbc.analysis.summary.summarise` needs, from a C plan: q_e, the linearisation
    computed with the plan, and the monitor's series from the compiled library."""

    def __init__(self, plan: Plan):
        self.plan = plan
        self.q_e, self.angles = plan.q_e, plan.angles
        self.design = _lazy_design(plan)

    def equilibrium_eigs(self, sol):
        return None  # classify reads the plan's own linearisation (Plan.classical_eigs)

    def eigenvalues_at_end(self, sol):
        plan = self.plan
        if not plan.loop.k:
            return plan.eigs
        from idapbc.analysis.robustness import linearise

        r = _realise(plan)  # adaptive: linearised at the estimate the run ended with
        return linearise(r.controller, r.plant, xi_e=sol.xi[-1])["eigenvalues"]

    def certificate(self, sol) -> dict:
        from idapbc.analysis.monitor import report

        plan = self.plan
        x = np.asarray(sol.x, dtype=float)
        fin = np.all(np.isfinite(x), axis=1)
        mo = plan.loop.monitor(np.where(fin[:, None], x, 0.0))
        dz = plan.loop.dz
        return report(plan.monitor["controller"], plan.monitor["equation"], plan.monitor["blocks"],
                      list(plan.monitor["notes"]), sol.t, fin, np.where(fin, sol.Hd, np.nan),
                      np.where(fin, mo[:, 0], np.nan), np.where(fin, mo[:, 1], np.nan),
                      mo[:, 2:].reshape(-1, dz, dz), series=False)


def summary(plan: Plan, sol) -> dict:
    """The run's verdict and certificate (:func:`idapbc.analysis.summary.summarise`) from the plan."""
    from idapbc.analysis.summary import summarise

    return summarise(sol, PlanEvaluator(plan))
