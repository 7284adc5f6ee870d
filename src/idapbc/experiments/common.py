"""Shared pieces of the paper experiments: cases, metrics, claims tables, metadata, output."""

from __future__ import annotations

import importlib.metadata
import json
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from idapbc.core import defaults as D
from idapbc.core.fileio import atomic_write_text, json_default
from idapbc.sim import metrics as M
from idapbc.sim.runner import Solution, simulate

#: The one convergence tolerance (the library's): final |q - q_e| (angles wrapped) and |p| below
#: it.  Asymptotic claims are judged on the long-horizon runs with the outcome verdict
#: (:func:`idapbc.analysis.outcome.outcome_for`), which uses the same tolerance.
CONVERGED_TOL = D.CONVERGENCE_TOL

#: How the reports define the settling time (printed in them).
SETTLING_DEFINITION = (
    "settling time: the first time after which |q - q_e| (Euclidean, angles wrapped to [-pi, pi)) stays "
    f"within {100 * D.SETTLING_BAND_FRACTION:g} % of its initial value until the end of the run; "
    "\"> T\" when the run of length T never settles so")

@dataclass
class Case:
    """One simulated scenario of an experiment: the built objects, with a label.

    :meth:`scenario` describes it as a serialisable :class:`idapbc.runs.scenario.Scenario` when
    it is one (a registered system and design, a registered controller with its gains); a
    case with modified laws or another model has none.
    """

    key: str
    label: str
    plant: Any
    controller: Any
    x0: Sequence[float]
    t1: float
    xi0: Sequence[float] | None = None
    theta_true: Sequence[float] | None = None
    note: str = ""
    #: Line role of :data:`idapbc.analysis.plotting.ROLE_STYLES` (the same style in every figure).
    role: str = "adaptive"

    @classmethod
    def from_scenario(cls, key: str, label: str, scenario, **kw) -> Case:
        """A case built from a scenario (realised)."""
        r = scenario.realise()
        return cls(key, label, r.plant, r.controller, tuple(r.x0), r.t1, xi0=tuple(r.xi0), **kw)

    def scenario(self, samples: int = D.SAMPLES):
        """This case as a :class:`Scenario` (with the default solver settings), or None."""
        from idapbc.core import registry
        from idapbc.runs.scenario import Scenario

        ctrl, system = self.controller, self.controller.design.system
        try:
            entry = registry.controller(ctrl.key)
            sys_entry = registry.system(system.name)
        except Exception:  # modified laws, or a model the registry does not hold
            return None
        # Equal, not identical: the registry's design may come from the artefact cache.
        if not isinstance(ctrl, entry.cls) or ctrl.design != sys_entry.design() \
                or self.plant.system != ctrl.design.system:
            return None
        gains = {}
        for g in entry.gains:
            value = getattr(ctrl, g.name, None)
            if value is None or (g.type == "mapping" and not value):
                continue
            if g.name == "psi1":  # an explicit Psi1 matrix is symbolic: not a gain value
                return None
            gains[g.name] = g.coerce(value, ctrl.key)
        xi0 = None if self.xi0 is None else list(np.ravel(self.xi0))
        return Scenario(system.name, controller=ctrl.key, gains=gains, params=dict(self.plant.values),
                        x0=tuple(self.x0), xi0=None if xi0 is None else tuple(xi0), t1=float(self.t1),
                        samples=samples)


@dataclass
class Claim:
    """A statement of the paper with what we measured and a verdict."""

    statement: str
    where: str
    measured: str
    verdict: str  # reproduced | not reproduced | partly
    why: str
    #: Stable identifier (``acrobot.prop1.states-converge``) and a short form of the statement.
    id: str = ""
    short: str = ""
    #: The horizon (s) whose run the verdict judges, and that run's outcome verdict.
    horizon: float | None = None
    outcome: str | None = None


#: The engine of the experiments' runs (``simulate``'s default, named here so the reports can say so):
#: the generated C where it applies and a compiler is found (a new controller costs about half of a
#: JAX compilation), the JAX engine (diffrax) otherwise.  The two agree to rounding
#: (tests/test_engine_c.py); the reports name the engine of each run's solver settings.
ENGINE = "auto"


def run_case(case: Case, *, samples: int, rtol: float = D.RTOL, atol: float = D.ATOL,
             solver: str = D.SOLVER) -> Solution:
    return simulate(case.plant, case.controller, case.x0, case.t1, xi0=case.xi0, samples=samples,
                    solver=solver, rtol=rtol, atol=atol, engine=ENGINE)


def solver_settings(sol: Solution, **extra) -> dict:
    """The solver settings a solution ran with (for metadata and report prose)."""
    o = sol.options
    return dict({"solver": o.solver, "rtol": o.rtol, "atol": o.atol, "max_steps": o.max_steps,
                 "engine": getattr(sol, "engine", "jax")}, **extra)


def solver_prose(solver: dict) -> str:
    """``Tsit5, rtol 1e-08, atol 1e-10`` from :func:`solver_settings`'s dict."""
    engine = solver.get("engine", "jax")
    by = "diffrax" if engine == "jax" else "the generated C engine, diffrax's method"
    return f"{solver['solver'].capitalize()} ({by}), rtol {solver['rtol']:g}, atol {solver['atol']:g}"


def case_metrics(sol: Solution, q_e, angles, *, theta_true=None,
                 band_fraction: float = D.SETTLING_BAND_FRACTION, controller=None, plant=None) -> dict:
    """The per-case metrics: outcome verdict, final error, settling time
    (:data:`SETTLING_DEFINITION`), int u^2, max |u|, final estimate and the storage check.

    With ``controller`` the run's outcome verdict (:func:`idapbc.analysis.outcome.outcome_for`) is added.
    No overshoot: for a swing-up that starts at q1 = pi the side of the initial offset is
    undefined (wrapping makes it +-pi), so "past the target" has no meaning there.
    """
    err = M.error_norm(sol.q, q_e, angles)
    band = band_fraction * max(float(err[0]), 1e-12) if err[0] > 0 else band_fraction
    out = {
        "status": sol.status.label,
        "t1": float(sol.t[-1]),
        "final_error": float(err[-1]),
        "final_momentum": float(np.linalg.norm(sol.p[-1])),
        "final_q": sol.q[-1].tolist(),
        "settling_time": _num(M.settling_time(sol.t, err, band)),
        "settling_band": band,
        "control_energy": float(M.control_energy(sol.t, sol.u)),
        "max_abs_u": float(M.max_abs_input(sol.u)),
        "storage_name": getattr(controller, "storage_label", "closed-loop storage"),
        "storage_initial": float(sol.Hd[0]),
        "storage_final": float(sol.Hd[-1]),
        "storage_max_increase": float(M.max_increase(sol.Hd)),
        "storage_nonincreasing": bool(M.nonincreasing(sol.Hd)),
        "converged": bool(M.converged(sol.q[-1], sol.p[-1], q_e, angles, CONVERGED_TOL)),
        "convergence_tol": CONVERGED_TOL,
        "steps": sol.steps,
    }
    if controller is not None:
        from idapbc.analysis.outcome import outcome_for

        o = outcome_for(sol, controller, plant=plant)
        out["verdict"] = o.verdict
        out["outcome"] = o.to_dict()
        out["outcome_text"] = o.format()
    if sol.xi.shape[1]:
        out["final_estimate"] = sol.xi[-1].tolist()
        if theta_true is not None:
            out["theta_true"] = list(np.atleast_1d(theta_true).astype(float))
            out["final_estimate_error"] = float(M.estimate_error(sol.xi[-1], theta_true))
    return out


def _num(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def oscillation_count(t, y, after: float) -> int:
    """Sign changes of ``y`` (mean removed) after time ``after``: a crude oscillation count."""
    sel = np.asarray(t) >= after
    z = np.asarray(y)[sel]
    if z.size < 3:
        return 0
    z = z - z.mean()
    s = np.sign(z[np.abs(z) > 1e-9 * max(1.0, np.abs(z).max())])
    return int(np.count_nonzero(np.diff(s)))


def md_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    def fmt(v):
        if isinstance(v, float):
            return "n/a" if not np.isfinite(v) else f"{v:.4g}"
        if v is None:
            return "n/a"
        return str(v).replace("|", "\\|")

    lines = ["| " + " | ".join(str(h).replace("|", "\\|") for h in headers) + " |",
             "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def claims_table(claims: Sequence[Claim | dict]) -> str:
    """Markdown claims table from Claim objects or their dicts (id, verdict, horizon and the
    run's outcome verdict included)."""
    rows = []
    for c in claims:
        d = c if isinstance(c, dict) else c.__dict__
        judged = "-" if d.get("horizon") is None else f"{d['horizon']:g} s"
        if d.get("outcome"):
            judged += f" ({d['outcome']})"
        rows.append([f"`{d.get('id', '')}`", d["statement"], d["where"], d["measured"], judged,
                     f"**{d['verdict']}**", d["why"]])
    return md_table(["id", "paper statement", "where", "measured", "run judged (outcome)", "verdict", "why"], rows)


def tally(claims: Sequence[Claim | dict]) -> dict:
    """Count of verdicts over the claims."""
    out: dict[str, int] = {}
    for c in claims:
        v = (c if isinstance(c, dict) else c.__dict__).get("verdict", "no verdict")
        out[v] = out.get(v, 0) + 1
    return out


def settling_text(ts, t1) -> str:
    """A settling time for a table: the value, or ``> T`` when the run never settled."""
    return f"> {t1:g}" if ts is None else f"{ts:.4g}"


def progress_step(progress, text: str) -> None:
    """Advance ``progress`` (a :class:`Progress`, or a tqdm bar) by one stage, showing ``text``; nothing without one."""
    if progress is None:
        return
    if isinstance(progress, (Progress, QueueProgress)):
        progress.step(text)
    else:
        progress.set_postfix_str(text, refresh=False)
        progress.update(1)


def _duration(seconds: float) -> str:
    seconds = max(0.0, float(seconds))
    if seconds < 60:
        return f"{seconds:.0f} s"
    m, s_ = divmod(int(round(seconds)), 60)
    return f"{m} min {s_:02d} s"


class Progress:
    """Stage-by-stage progress of a long run, one line per finished stage on ``stream``.

    ``stages``: ``(experiment, expected cost)`` of each stage (seconds on the reference 2-core
    machine, or any consistent weights).  Each line gives the stage, the elapsed time and an
    estimate of the time left: the remaining expected cost scaled by how fast this run has gone so
    far (stages of experiments that run side by side count as they finish).
    """

    def __init__(self, stages: Sequence[tuple[str, float]], *, stream=None, enabled: bool = True):
        self.stages: list[list[Any]] = [[name, float(w), False] for name, w in stages]
        self.started = time.monotonic()
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled

    @property
    def done(self) -> int:
        return sum(1 for st in self.stages if st[2])

    def _weights(self) -> tuple[float, float]:
        total = sum(st[1] for st in self.stages) or 1.0
        return sum(st[1] for st in self.stages if st[2]), total

    def left(self) -> float | None:
        """Estimated seconds left (None before the first stage has finished)."""
        done, total = self._weights()
        if done <= 0:
            return None
        return (time.monotonic() - self.started) / done * max(total - done, 0.0)

    def skip(self, name: str, text: str) -> None:
        """Every stage of ``name`` already done (a resumed run): counted, not timed."""
        self.stages = [st for st in self.stages if st[0] != name]
        self._print(f"{text} (kept from the earlier run)")

    def step(self, text: str, name: str | None = None) -> None:
        """One stage of ``name`` (default: the next stage in order) finished."""
        for st in self.stages:
            if not st[2] and (name is None or st[0] == name):
                st[2] = True
                break
        left = self.left()
        tail = "" if left is None or self.done >= len(self.stages) else f", about {_duration(left)} left"
        self._print(f"{text} done ({_duration(time.monotonic() - self.started)} elapsed{tail})")

    def note(self, text: str) -> None:
        self._print(text)

    def _print(self, text: str) -> None:
        if self.enabled:
            width = len(str(len(self.stages)))
            print(f"reproduce [{self.done:>{width}}/{len(self.stages)}] {text}", file=self.stream, flush=True)


class QueueProgress:
    """A worker process's :class:`Progress`: its stage lines go to the parent through ``queue``."""

    def __init__(self, queue, name: str):
        self.queue, self.name = queue, name

    def step(self, text: str) -> None:
        self.queue.put((self.name, text))


def run_metadata(started: float, *, solver: dict, seeds: dict | None = None) -> dict:
    versions = {}
    for pkg in ("idapbc", "jax", "jaxlib", "diffrax", "equinox", "sympy", "numpy", "matplotlib"):
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            versions[pkg] = "not installed"
    import jax

    return {"python": sys.version.split()[0], "platform": platform.platform(), "versions": versions,
            "jax_backend": jax.default_backend(), "solver": solver, "seeds": seeds or {},
            "wall_time_s": round(time.time() - started, 2),
            "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime())}


def write_json(path: str, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, allow_nan=False, default=json_default) + "\n")


def write_outputs(out_dir: str, payload: dict, report_markdown) -> dict:
    """Write ``metrics.json`` and ``report.md`` (rendered by ``report_markdown``) atomically; returns ``payload``."""
    import os

    write_json(os.path.join(out_dir, "metrics.json"), payload)
    atomic_write_text(os.path.join(out_dir, "report.md"), report_markdown(payload))
    return payload


def sanitize(obj):
    """Replace non-finite floats by None so the JSON is valid."""
    if isinstance(obj, dict):
        return {k: sanitize(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [sanitize(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    return obj
