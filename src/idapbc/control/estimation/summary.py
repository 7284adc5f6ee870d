"""Final-estimate statistics of a batch of estimator runs (``idapbc sweep --estimator``).

The sweep integrates N closed loops whose plants differ; each run's estimator sees only its own
measurements.  Here the final estimate of every run is compared with that run's true plant
value (reporting only), per sample and as a distribution (docs/estimation.md §11).  For one run
(``simulate --json``), :func:`estimation_block` adds the estimate's own verdict
(:func:`estimate_verdict`), distinct from the state verdict.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

#: Percentiles of the relative error reported in a sweep summary.
PERCENTILES = (5, 50, 95)


def is_estimated(controller) -> bool:
    return hasattr(controller, "estimate_of") and hasattr(controller, "estimator_object")


#: Fraction of the horizon at the end of the run the estimate must have stayed within its
#: tolerance for ``estimate_verdict`` "converged" (as the state verdict's final window).
FINAL_WINDOW = 0.1


def _within_key(block: Mapping) -> tuple[str, float] | None:
    """``(key, rel)`` of the block's "stays within rel from" times: ``within_1pct_from`` (rel 0.01)
    or ``within_{rel:g}_from`` (``EstimatedController.summary``); None when it has none."""
    for key in block:
        if key == "within_1pct_from":
            return key, 0.01
        if key.startswith("within_") and key.endswith("_from"):
            try:
                return key, float(key[len("within_"):-len("_from")])
            except ValueError:
                continue
    return None


def estimate_verdict(block: Mapping, t) -> dict:
    """Verdict on the estimate itself (not on the states) of one run's estimation block.

    ``"converged"``: the true values are known and every unknown's estimate is within its stated
    relative tolerance (``within_1pct_from``: 1 %) of its true value at t1 and has stayed there
    over at least the final ``FINAL_WINDOW`` of the horizon; ``"not_converged"``: the true values
    are known and some estimate is not; ``"unknown"``: no true value to compare with.  Returns
    ``{"estimate_verdict", "estimate_tol", "estimate_within_from"}``."""
    t = np.asarray(t, dtype=float)
    found = _within_key(block)
    true = block.get("true")
    if true is None or found is None or t.size == 0:
        return {"estimate_verdict": "unknown", "estimate_tol": None if found is None else found[1],
                "estimate_within_from": None}
    key, rel = found
    since = list(block[key])
    deadline = float(t[-1] - FINAL_WINDOW * (t[-1] - t[0]))
    # the time from which every unknown's estimate stays within rel (None: one is not within at t1)
    all_from = None if any(v is None for v in since) else max((float(v) for v in since), default=float(t[0]))
    rel_err = block.get("relative_error") or []
    ok = all_from is not None and all_from <= deadline and all(
        e is not None and math.isfinite(e) and e <= rel for e in rel_err)
    return {"estimate_verdict": "converged" if ok else "not_converged", "estimate_tol": rel,
            "estimate_within_from": all_from}


def estimation_block(block: Mapping, t) -> dict:
    """``simulate --json``'s ``estimation`` object: the estimator's outputs (``block``, from
    :meth:`idapbc.runs.scenario.Realised.estimation_summary`) with the estimate's own verdict
    (:func:`estimate_verdict`) and the state verdict under a name that says so: the block's
    ``outcome`` (the outcome module's verdict on (q, p), not on the estimate) becomes
    ``state_verdict``."""
    out = {k: v for k, v in block.items() if k != "outcome"}
    out.update(estimate_verdict(block, t))
    if "outcome" in block:
        out["state_verdict"] = block["outcome"]
    return out


def sweep_arrays(controller, results: Mapping[str, np.ndarray], n_plant_states: int) -> dict[str, np.ndarray]:
    """Per-sample arrays for ``results.npz``: ``estimate_final`` (N, l), ``estimate_true`` (N, l),
    ``estimate_signed_error`` (estimate - true) and ``estimate_rel_error`` (|error| / |true|);
    NaN rows for runs that did not finish.  Empty dict for a controller without an estimator."""
    if not is_estimated(controller):
        return {}
    y = np.asarray(results["y_t1"], dtype=float)
    true = np.asarray(results["theta"], dtype=float).reshape(y.shape[0], -1)
    ok = (np.asarray(results["codes"]) == 0) & np.all(np.isfinite(y), axis=1)
    est = np.full(true.shape, np.nan)
    if ok.any():
        est[ok] = controller.estimate_of(y[ok, n_plant_states:])
    err = est - true
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(err) / np.abs(true)
    return {"estimate_final": est, "estimate_true": true, "estimate_signed_error": err, "estimate_rel_error": rel}


def sweep_summary(controller, results: Mapping[str, np.ndarray], n_plant_states: int, rel: float = 0.01) -> dict | None:
    """Distribution of the final estimate's error over the finished runs, per unknown: count,
    mean and std of the signed error and of the relative signed error (bias, spread), percentiles
    and max of the relative error, and the fraction of runs within ``rel``.  None without an estimator."""
    arr = sweep_arrays(controller, results, n_plant_states)
    if not arr:
        return None
    out = {"estimator": controller.estimator, "mode": controller.mode, "finite_time": bool(controller.finite_time),
           "within_tol": rel, "unknowns": {}}
    true = arr["estimate_true"]
    for j, name in enumerate(controller.uncertain_names):
        e, r = arr["estimate_signed_error"][:, j], arr["estimate_rel_error"][:, j]
        good = np.isfinite(e) & np.isfinite(r)
        if not good.any():
            out["unknowns"][name] = {"count": 0}
            continue
        e, r = e[good], r[good]
        signed_rel = e / np.abs(true[good, j])
        d = {"count": int(good.sum()), "mean_error": float(e.mean()), "std_error": float(e.std()),
             "mean_rel_error_signed": float(signed_rel.mean()), "std_rel_error_signed": float(signed_rel.std()),
             "max_rel_error": float(r.max()), "fraction_within_tol": float(np.mean(r <= rel))}
        d.update({f"rel_error_p{p}": float(np.percentile(r, p)) for p in PERCENTILES})
        out["unknowns"][name] = d
    return out


def format_lines(summary: Mapping) -> list[str]:
    """Human-readable lines of :func:`sweep_summary`'s dict."""
    lines = []
    for name, d in summary["unknowns"].items():
        if not d.get("count"):
            lines.append(f"  {summary['estimator']} estimate of {name}: no finished run")
            continue
        lines.append(f"  {summary['estimator']} estimate of {name} vs each run's true value: bias "
                     f"{100 * d['mean_rel_error_signed']:+.3g}%, spread {100 * d['std_rel_error_signed']:.3g}%, "
                     "|rel. error| " + ", ".join(f"p{p} {d[f'rel_error_p{p}']:.3g}" for p in PERCENTILES)
                     + f", max {d['max_rel_error']:.3g}; within {100 * summary['within_tol']:g}%: "
                       f"{100 * d['fraction_within_tol']:.1f}% (n = {d['count']})")
    return lines
