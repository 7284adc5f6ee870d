"""The warm CLI path of the JAX engine: a :class:`JaxPlan` holds what a ``simulate`` needs as plain
data in the artefact cache (kind ``jplan``): the exported programs (:mod:`idapbc.sim.exported`),
the scenario with every default filled in, the solution's names and values, q_e and the
certificate's blocks.  A warm run imports JAX but neither SymPy, diffrax nor equinox.
"""

from __future__ import annotations

import contextlib
import os
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from idapbc.core import cache
from idapbc.core import defaults as D
from idapbc.core._memo import Memo
from idapbc.errors import ExportUnsupported, IDAPBCError
from idapbc.sim.exported import (
    NumpyCode,
    Program,
    _normal,
    enabled,
    eqx_on_error,
    exportable,
    inertia_code,
    runtime_parts,
    solution_meta,
    solution_of,
)

KIND = "jplan"


LIN_KIND = "jlin"  # a classical controller's linearisation at q_e, beside its plan (same key parts)


@dataclass
class JaxPlan:
    """Everything a warm JAX-engine ``idapbc simulate`` needs, without SymPy, diffrax or tracing."""

    parts: dict  # the key parts it was built for (checked again on load)
    scenario: dict  # the realised scenario (every default filled in)
    start: np.ndarray
    t1: float
    options: dict
    meta: dict  # solution_meta
    params: np.ndarray  # the plant parameter vector
    dims: tuple  # (2n, controller states)
    q_e: tuple
    angles: tuple
    monitor: dict  # controller key, equation, blocks, notes
    programs: dict  # simulate, storage, hdot, theta: Program
    claimed: tuple  # (dissipation, R): NumpyCode
    inertia: Any = None  # M(q) at the plant's values (NumpyCode): x0 is checked with it

    def classical_eigs(self):
        """A classical controller's linearisation at q_e, kept beside the plan (kind ``jlin``), else None."""
        if self.dims[1]:
            return None
        return cache.cached(LIN_KIND, self.parts, lambda: _linearisation(self, None))


def plan_parts(generic: dict) -> dict:
    """The key parts of a plan: the scenario without x0, xi0 and t1 (arguments of the programs)
    and :func:`runtime_parts`."""
    return {"scenario": generic, **runtime_parts()}


def _generic(scenario):
    if scenario.estimator is not None:
        raise ExportUnsupported("estimator")
    if scenario.sample_period is not None or scenario.noise_std > 0:
        raise ExportUnsupported("sampled-data loop")
    return scenario.replace(x0=None, xi0=None, t1=None)


def build_plan(generic, parts: dict) -> JaxPlan:
    """Realise ``generic`` (SymPy), export its programs and check the stored NumPy code."""
    from idapbc.analysis.monitor import _claimed_functions, _jax_parts, _notes
    from idapbc.control.compile import compile_loop
    from idapbc.runs.scenario import Scenario
    from idapbc.sim.runner import jitted_solver
    from idapbc.sim.solution import SOLVER_FIELDS, solver_options

    if not exportable():
        raise ExportUnsupported(f"EQX_ON_ERROR={eqx_on_error()} adds host callbacks, which jax.export cannot store")
    r = Scenario.from_dict(generic.to_dict()).realise()
    plant, ctrl = r.plant, r.controller
    o = dict(r.options)
    opts = solver_options(0.0, r.t1, **{k: o[k] for k in SOLVER_FIELDS})
    loop = compile_loop(plant, ctrl)
    start = np.concatenate([np.ravel(r.x0), np.ravel(r.xi0)]).astype(float)
    params = np.asarray(plant.parameter_vector(), dtype=float)
    xs = np.zeros((opts.samples, start.size))
    S_fn, hdot_fn, th_fn = _jax_parts(loop)
    try:
        programs = {"simulate": Program.export(jitted_solver(loop, opts), start, np.float64(0.0),
                                               np.float64(r.t1), params),
                    "storage": Program.export(S_fn, xs, params), "hdot": Program.export(hdot_fn, xs, params),
                    "theta": Program.export(th_fn, params)}
    except Exception as exc:  # noqa: BLE001 - e.g. host callbacks (EQX_ON_ERROR=raise) cannot be exported
        err = ExportUnsupported(f"jax.export: {exc}")
        # host callbacks although Equinox's mode says nan/off: programs this process traced before the
        # mode changed (JAX's trace caches); a fresh process exports them, so nothing is stored
        err.persistent = "host_callback" not in str(exc)
        raise err from None
    pch, diss_fn, R_fn = _claimed_functions(ctrl)
    sub = ctrl.subs()
    groups = [pch.x, pch.theta]
    claimed = (NumpyCode.of(groups, pch.dissipation.subs(sub)), NumpyCode.of(groups, pch.R.subs(sub)))
    # the stored code must compute what the fresh lambdification computes, bit for bit
    rng = np.random.default_rng(0)
    X = rng.normal(size=(7, len(pch.x)))
    TH = rng.normal(size=(7, len(pch.theta)))
    for stored, fresh in zip(claimed, (diss_fn, R_fn)):
        if not np.array_equal(np.asarray(stored(X, TH)), np.asarray(fresh(X, TH)), equal_nan=True):
            raise ExportUnsupported("stored NumPy code differs from the lambdified code")
    design = ctrl.design
    return JaxPlan(parts, r.scenario.to_dict(), start, float(r.t1), o, solution_meta(plant, ctrl, loop), params,
                   (2 * plant.system.n, ctrl.n_states), tuple(float(v) for v in design.q_e),
                   tuple(bool(a) for a in design.system.angles),
                   {"controller": ctrl.key, "equation": pch.equation, "blocks": pch.blocks,
                    "notes": _notes(ctrl, plant)}, programs, claimed, inertia_code(plant))


def _check(plan, parts: dict) -> JaxPlan:
    """``plan`` when it is an intact plan for ``parts`` (programs deserialise), else raise."""
    if isinstance(plan, dict) and plan.get("unsupported") and _normal(plan.get("parts")) == _normal(parts):
        raise ExportUnsupported(plan["unsupported"])
    if not isinstance(plan, JaxPlan):
        raise ValueError(f"not a plan ({type(plan).__name__})")
    if _normal(plan.parts) != _normal(parts):
        raise ValueError("the entry was built for other key parts")
    for prog in plan.programs.values():
        prog.load()
    return plan


def cli_plan(scenario) -> JaxPlan | None:
    """The plan of ``scenario`` (specialised to its x0, xi0, t1), from the artefact cache when warm
    and intact, else built and stored; None when the run takes the traced path."""
    if not enabled():
        return None
    try:
        generic = _generic(scenario)
    except ExportUnsupported:
        return None
    parts = plan_parts(generic.to_dict())
    key = cache.key_of(KIND, parts)
    hit, plan = cache.load(KIND, key)
    if hit:
        try:
            return specialise(_check(plan, parts), scenario)
        except ExportUnsupported:
            return None
        except Exception as exc:  # noqa: BLE001 - whatever is wrong with an entry, it is rebuilt, never used
            warnings.warn(f"idapbc cache: ignoring unusable exported plan {cache._path(KIND, key)} ({exc}); "
                          "rebuilding it", RuntimeWarning, stacklevel=2)
    try:
        plan = build_plan(generic, parts)
    except ExportUnsupported as exc:
        if exc.persistent:
            cache.store(KIND, key, {"unsupported": str(exc), "parts": parts})
        return None
    except IDAPBCError:  # the traced path reports the scenario's error itself
        return None
    except Exception as exc:  # noqa: BLE001 - exporting is an optimisation: the traced path still runs
        warnings.warn(f"idapbc: could not export the programs of this run ({type(exc).__name__}: {exc}); "
                      "running them traced", RuntimeWarning, stacklevel=2)
        return None
    cache.store(KIND, key, plan)
    return specialise(plan, scenario)


def run_cli(scenario):
    """``(plan, Solution, summary)`` of ``idapbc simulate``'s run from its exported plan, or None
    when the traced path runs it.  A plan whose programs fail to run is dropped with a warning (the
    traced path then runs and reports any error of the run itself)."""
    plan = cli_plan(scenario)
    if plan is None:
        return None
    try:
        ran = run_plan(plan)
    except IDAPBCError:
        return None
    except Exception as exc:  # noqa: BLE001 - a broken artefact: never trusted again
        key = cache.key_of(KIND, plan.parts)
        warnings.warn(f"idapbc cache: the exported plan {cache._path(KIND, key)} failed ({exc}); removing it",
                      RuntimeWarning, stacklevel=2)
        with contextlib.suppress(OSError):
            os.unlink(cache._path(KIND, key))
        return None
    return None if ran is None else (plan, *ran)


def specialise(plan: JaxPlan, scenario) -> JaxPlan | None:
    """The plan with this run's x0, xi0 and t1 (as :meth:`idapbc.runs.scenario.Scenario.realise` fills
    them in); None when they do not fit (the traced path then reports the error)."""
    import dataclasses

    from idapbc.runs.scenario import Scenario

    n2, k = plan.dims
    full = Scenario.from_dict(plan.scenario)
    x0 = scenario.x0 if scenario.x0 is not None else full.x0
    xi0 = scenario.xi0 if scenario.xi0 is not None else full.xi0
    t1 = scenario.t1 if scenario.t1 is not None else full.t1
    if x0 is None or xi0 is None or t1 is None or len(x0) != n2 or len(xi0) != k:
        return None
    if plan.inertia is not None:
        from idapbc.errors import SimulationInputError
        from idapbc.sim.exported import check_start_code

        try:
            check_start_code(plan.inertia, x0, plan.meta["coordinate_names"])
        except SimulationInputError:
            return None  # the traced path refuses x0 with the same one-line reason
    full = full.replace(x0=x0, xi0=xi0, t1=t1)
    start = np.concatenate([np.asarray(x0, dtype=float), np.asarray(xi0, dtype=float)])
    return dataclasses.replace(plan, scenario=full.to_dict(), start=start, t1=float(t1))


_REALISED = Memo()


def realise(plan: JaxPlan):
    """The plan's scenario realised (SymPy): for --out's figures and the rare outcome that needs it."""
    from idapbc.runs.scenario import Scenario

    return _REALISED.get(plan, "realised", lambda: Scenario.from_dict(plan.scenario).realise())


def run_plan(plan: JaxPlan):
    """``(Solution, summary)`` of the plan's run, as :func:`idapbc.sim.runner.simulate` and
    :func:`idapbc.analysis.summary.run_summary` give them on the traced path; None when the traced path
    should run instead (an initial state beyond the divergence bound: it raises the error)."""
    import jax

    from idapbc.sim.solution import solver_options

    o = plan.options
    opts = solver_options(0.0, plan.t1, solver=o["solver"], rtol=o["rtol"], atol=o["atol"],
                          max_steps=o["max_steps"], divergence=o["divergence"], samples=o["samples"])
    if np.abs(plan.start).max(initial=0.0) > opts.divergence:
        return None
    out = jax.device_get(plan.programs["simulate"](plan.start, 0.0, float(plan.t1), plan.params))
    sol = solution_of(out, plan.meta, opts)
    return sol, summary(plan, sol)


def _linearisation(plan: JaxPlan, xi_e):
    """outcome_for's linearisation eigenvalues (None where it fails); realises the scenario (SymPy)."""
    try:
        from idapbc.analysis.robustness import linearise

        r = realise(plan)
        return linearise(r.controller, r.plant, xi_e=xi_e)["eigenvalues"]
    except Exception:  # noqa: BLE001 - as outcome_for: the equilibrium may not exist for this plant
        return None


class PlanEvaluator:
    """What :func:`idapbc.analysis.summary.summarise` needs, from a JAX plan: q_e, the linearisation
    kept beside the plan (kind ``jlin``), and the monitor's series from the exported programs."""

    def __init__(self, plan: JaxPlan):
        from idapbc.runs.c_plan import LazyDesign

        self.plan = plan
        self.q_e, self.angles = plan.q_e, plan.angles
        self.design = LazyDesign(plan, realise)  # q_e from the plan; anything else realises it (SymPy)

    def equilibrium_eigs(self, sol):
        return None  # classify reads the plan's own linearisation (JaxPlan.classical_eigs)

    def eigenvalues_at_end(self, sol):
        plan = self.plan
        if plan.dims[1]:  # adaptive: linearised at the estimate the run ended with (SymPy)
            return _linearisation(plan, sol.xi[-1])
        # classical: at q_e whatever the run, so computed once and kept beside the plan
        return cache.cached(LIN_KIND, plan.parts, lambda: _linearisation(plan, None))

    def certificate(self, sol) -> dict:
        from idapbc.analysis.monitor import report

        plan = self.plan
        t = np.asarray(sol.t, dtype=float)
        x = np.asarray(sol.x, dtype=float)
        prm = plan.params
        fin = np.all(np.isfinite(x), axis=1)
        xs = np.where(fin[:, None], x, 0.0)
        P = plan.programs
        S = np.where(fin, np.asarray(P["storage"](xs, prm)), np.nan)
        measured = np.where(fin, np.asarray(P["hdot"](xs, prm)), np.nan)
        theta = np.asarray(P["theta"](prm), dtype=float)
        th_rows = np.broadcast_to(theta, (x.shape[0], theta.size))
        diss, R = plan.claimed
        claimed = np.where(fin, np.asarray(diss(xs, th_rows), dtype=float), np.nan)
        Rm = np.asarray(R(xs, th_rows), dtype=float)
        m = plan.monitor
        return report(m["controller"], m["equation"], m["blocks"], list(m["notes"]), t, fin, S, measured, claimed,
                      Rm, series=False)


def summary(plan: JaxPlan, sol, tol: float = D.CONVERGENCE_TOL) -> dict:
    """The run's verdict and certificate (:func:`idapbc.analysis.summary.summarise`) from the plan."""
    from idapbc.analysis.summary import summarise

    return summarise(sol, PlanEvaluator(plan), tol=tol)
