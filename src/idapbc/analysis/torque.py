"""What a real machine limits: the peak torque of a swing-up, and the controller's sample period.

* :func:`search_gains` evaluates IDA-PBC gain sets (the design's free parameters, e.g. the
  Acrobot's k0, ku, kv of §6.1, given as the values the controller is built with,
  ``IDAPBC(design, model_values=...)``) and keeps the one with the smallest peak |u| among
  those whose run is verdict ``converged`` (:func:`idapbc.analysis.outcome.outcome_for`).  A gain set
  for which the design fails verification (Md > 0, Vd's minimum, eqs. 5-8) is refused by the
  controller and recorded as ``invalid``.  The gains are not plant parameters, so each set is
  its own compiled loop (:func:`idapbc.sim.runner`); gradients through the simulation were not
  used: the peak is a max over samples and the verdict a discrete constraint.
* :func:`smallest_bound` bisects the torque limit ``u_max`` (saturation, ``Plant.of(u_max=...)``)
  between a bound that fails and one that converges.  Under saturation the closed loop is not
  eq. 4 and Hd may rise, so convergence is checked, not certified.
* :func:`largest_sample_period` bisects the sample period T of the sampled-data loop
  (``simulate(sample_period=T)``, zero-order hold) for the largest T still ``converged``.

Convergence need not be monotone in the bound or the period; the bisections report every
value tried so a reader can see where the verdict changed.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from idapbc.core import defaults as D
from idapbc.errors import DesignError, SimulationInputError


@dataclass(frozen=True)
class Trial:
    """One evaluated run: what was set, the verdict and the input metrics."""

    setting: Mapping[str, Any]
    verdict: str
    peak_abs_u: float
    rms_u: float
    saturated_fraction: float
    final_error: float

    def to_dict(self) -> dict:
        return {"setting": dict(self.setting), "verdict": self.verdict, "peak_abs_u": self.peak_abs_u,
                "rms_u": self.rms_u, "saturated_fraction": self.saturated_fraction, "final_error": self.final_error}


@dataclass(frozen=True)
class SearchResult:
    """Every trial, and the best converged one (``None`` if none converged)."""

    trials: tuple
    best: Trial | None
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"best": self.best.to_dict() if self.best else None, "trials": [t.to_dict() for t in self.trials],
                **self.extra}


def _run(plant, controller, x0, t1, tol, **kw) -> Trial:
    from idapbc.analysis.outcome import outcome_for
    from idapbc.sim.runner import simulate

    sol = simulate(plant, controller, x0, t1, **kw)
    out = outcome_for(sol, controller, plant=plant, linearise=False, tol=tol)
    m = sol.input_metrics()
    return Trial({}, out.verdict, m["peak_abs_u"], m["rms_u"], m["saturated_fraction"], float(out.final_error))


def _with(trial: Trial, setting: Mapping[str, Any]) -> Trial:
    return Trial(dict(setting), trial.verdict, trial.peak_abs_u, trial.rms_u, trial.saturated_fraction,
                 trial.final_error)


def gain_grid(grid: Mapping[str, Sequence[float]]) -> list[dict]:
    """Every combination of the per-parameter value lists (a full grid)."""
    names = list(grid)
    return [dict(zip(names, vals)) for vals in itertools.product(*(grid[k] for k in names))]


def search_gains(design, plant, x0, t1: float, candidates: Sequence[Mapping[str, float]], *,
                 tol: float = D.CONVERGENCE_TOL, **sim) -> SearchResult:
    """Smallest peak |u| over ``candidates`` (gain sets for ``IDAPBC(design, model_values=...)``)
    subject to the outcome verdict ``converged`` at ``t1`` (unsaturated unless ``plant`` has
    ``u_max``)."""
    from idapbc.control.controllers import IDAPBC

    if not candidates:
        raise SimulationInputError("candidates: give at least one gain set")
    trials = []
    for gains in candidates:
        try:
            ctrl = IDAPBC(design, model_values=dict(gains))
        except DesignError:
            trials.append(Trial(dict(gains), "invalid", math.nan, math.nan, math.nan, math.nan))
            continue
        trials.append(_with(_run(plant, ctrl, x0, t1, tol, **sim), gains))
    ok = [t for t in trials if t.verdict == "converged"]
    best = min(ok, key=lambda t: t.peak_abs_u) if ok else None
    return SearchResult(tuple(trials), best)


def smallest_bound(plant, controller, x0, t1: float, *, low: float, high: float | None = None,
                   iterations: int = 6, tol: float = D.CONVERGENCE_TOL, **sim) -> SearchResult:
    """Bisect the torque limit between ``low`` and ``high`` (default: the unsaturated peak,
    which by construction converges if the unsaturated run does).  ``best`` is the smallest
    limit tried whose run converged; ``extra['bracket']`` the final (fails, converges) pair."""
    base = _run(plant.with_u_max(None), controller, x0, t1, tol, **sim)
    trials = [_with(base, {"u_max": None})]
    if base.verdict != "converged":
        return SearchResult(tuple(trials), None, {"bracket": None, "unsaturated_peak": base.peak_abs_u})
    hi = base.peak_abs_u if high is None else float(high)
    lo = float(low)
    probe = _run(plant.with_u_max(lo), controller, x0, t1, tol, **sim)
    trials.append(_with(probe, {"u_max": lo}))
    if probe.verdict == "converged":
        return SearchResult(tuple(trials), trials[-1], {"bracket": (None, lo), "unsaturated_peak": base.peak_abs_u})
    for _ in range(iterations):
        mid = math.sqrt(lo * hi)  # geometric: the bounds span orders of magnitude
        t = _with(_run(plant.with_u_max(mid), controller, x0, t1, tol, **sim), {"u_max": mid})
        trials.append(t)
        if t.verdict == "converged":
            hi = mid
        else:
            lo = mid
    ok = [t for t in trials if t.verdict == "converged" and t.setting["u_max"] is not None]
    best = min(ok, key=lambda t: t.setting["u_max"]) if ok else trials[0]
    return SearchResult(tuple(trials), best, {"bracket": (lo, hi), "unsaturated_peak": base.peak_abs_u})


def largest_sample_period(plant, controller, x0, t1: float, *, low: float = 1e-3, high: float = 1.0,
                          iterations: int = 7, tol: float = D.CONVERGENCE_TOL, noise: dict | None = None,
                          **sim) -> SearchResult:
    """Bisect (geometrically) the sample period between ``low`` (must converge) and ``high``;
    ``best`` is the largest period tried whose run converged, ``extra['bracket']`` the final
    (converges, fails) pair."""
    def at(T):
        return _with(_run(plant, controller, x0, t1, tol, sample_period=T, noise=noise, **sim), {"sample_period": T})

    lo, hi = float(low), float(high)
    trials = [at(lo)]
    if trials[0].verdict != "converged":
        return SearchResult(tuple(trials), None, {"bracket": None})
    top = at(hi)
    trials.append(top)
    if top.verdict == "converged":
        return SearchResult(tuple(trials), top, {"bracket": (hi, None)})
    for _ in range(iterations):
        mid = math.sqrt(lo * hi)
        t = at(mid)
        trials.append(t)
        if t.verdict == "converged":
            lo = mid
        else:
            hi = mid
    ok = [t for t in trials if t.verdict == "converged"]
    best = max(ok, key=lambda t: t.setting["sample_period"])
    return SearchResult(tuple(trials), best, {"bracket": (lo, hi)})


def acrobot_candidates(seed: int = 0, count: int = 8) -> list[dict]:
    """The paper's gains (§6.2: k0 = -350, ku = 10, kv = 12) and ``count - 1`` random sets
    around them (k0 in [-700, -100], ku in [2, 40], kv in [3, 48], log-uniform magnitudes)."""
    rng = np.random.default_rng(seed)
    out = [{"k0": -350.0, "ku": 10.0, "kv": 12.0}]
    for _ in range(count - 1):
        out.append({"k0": -float(np.exp(rng.uniform(np.log(100), np.log(700)))),
                    "ku": float(np.exp(rng.uniform(np.log(2), np.log(40)))),
                    "kv": float(np.exp(rng.uniform(np.log(3), np.log(48))))})
    return out


__all__ = ["Trial", "SearchResult", "gain_grid", "search_gains", "smallest_bound", "largest_sample_period",
           "acrobot_candidates"]
