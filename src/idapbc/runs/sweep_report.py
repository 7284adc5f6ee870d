"""A finished sweep's summary and figures.

:func:`summarize` turns the concatenated results (:func:`idapbc.runs.sweep_store.load_results`)
into ``summary.json``'s dict: verdict tally, success rates and percentiles; :func:`format_summary`
prints it.  :func:`plot_sweep` draws the outcome against each swept quantity
(:func:`plot_outcome_vs`) and a basin map over two swept initial states
(:func:`plot_verdict_map`), coloured by outcome verdict (:data:`VERDICT_COLOURS`).  matplotlib is
imported only when a figure is drawn.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from idapbc.runs.sweep_spec import SweepContext, SweepSpec

#: Percentiles reported in the summary.
PERCENTILES = (5, 25, 50, 75, 95)


# --------------------------------------------------------------------------- summary and plots


def _percentiles(values: np.ndarray) -> dict:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"count": 0}
    out = {"count": int(v.size), "mean": float(v.mean())}
    out.update({f"p{p}": float(np.percentile(v, p)) for p in PERCENTILES})
    return out


def summarize(results: Mapping[str, np.ndarray], spec: SweepSpec, ctx: SweepContext) -> dict:
    """Verdict tally (:mod:`idapbc.analysis.outcome`), success rates and percentiles (settling time,
    estimate error, final error, |u|max)."""
    from idapbc.sim.results import Status

    _CODES = list(Status)  # as idapbc.sim.runner._CODES, without importing JAX
    codes = results["codes"]
    N = int(codes.size)
    endpoint = results["metric_converged"].astype(bool)  # |q(t1) - q_e|, |p(t1)| <= tol only
    counts = {s.label: int(np.sum(codes == i)) for i, s in enumerate(_CODES) if np.any(codes == i)}
    extra: dict[str, Any] = {}
    # success: the verdict "converged" (within tol at t1, storage settled, error not grown 10-fold
    # from its start: idapbc.analysis.outcome), not the end-point test, which accepts a run that stays in
    # the tolerance while it grows; chunks written before the verdicts have only the end-point test
    converged, rule = endpoint, f"|q(t1) - q_e| <= {spec.tol:g} (angles modulo 2 pi) and |p(t1)| <= {spec.tol:g}"
    if "verdict" in results:  # chunks written before the verdicts (docs/outcomes.md) have none
        from idapbc.analysis.outcome import VERDICTS

        v = np.asarray(results["verdict"])
        extra["verdicts"] = {name: int(np.sum(v == i)) for i, name in enumerate(VERDICTS) if np.any(v == i)}
        converged = v == VERDICTS.index("converged")
        rule = f"verdict converged (docs/outcomes.md; tol {spec.tol:g})"
        extra["endpoint_within_tol_rate"] = float(endpoint.mean())
    from idapbc.control.estimation.summary import sweep_summary

    est = sweep_summary(ctx.controller, results, ctx.x0.size)
    if est is not None:
        extra["estimation"] = est
    return {
        "scenario": spec.scenario, "system": spec.system, "controller": spec.controller, "samples": N, "seed": spec.seed, "grid": spec.grid,
        "swept": spec.swept_names, **extra, "status_counts": counts,
        "success_rate": float(converged.mean()),
        "integration_success_rate": float(np.mean(codes == 0)),
        "convergence": rule,
        "convergence_tol": spec.tol, "settling_band": spec.band,
        "settling_time": _percentiles(results["metric_settling_time"]),
        "estimate_error": _percentiles(results["metric_estimate_error"]),
        "final_error": _percentiles(results["metric_final_error"]),
        "max_abs_u": _percentiles(results["metric_max_abs_u"]),
    }


def format_summary(summary: Mapping) -> str:
    """Human-readable lines of :func:`summarize`'s dict."""
    lines = [f"sweep {summary['system']} / {summary['controller']}: {summary['samples']} samples "
             f"({'grid' if summary['grid'] else 'seed ' + str(summary['seed'])}; swept: "
             f"{', '.join(summary['swept']) or 'nothing'})",
             *(["  verdicts: " + ", ".join(f"{k} {v} ({100 * v / max(summary['samples'], 1):.1f}%)"
                                            for k, v in summary["verdicts"].items())
                + " (docs/outcomes.md)"] if "verdicts" in summary else []),
             f"  success rate {100 * summary['success_rate']:.1f}% (converged: {summary['convergence']})",
             f"  integration success {100 * summary['integration_success_rate']:.1f}%; statuses "
             + ", ".join(f"{k} {v}" for k, v in summary["status_counts"].items())]
    for key, label in (("settling_time", f"settling time [s] (band {summary['settling_band']:g})"),
                       ("estimate_error", "estimate error |theta_hat - theta|"), ("final_error", "final error"),
                       ("max_abs_u", "max |u|")):
        st = summary[key]
        if st.get("count"):
            lines.append(f"  {label}: " + ", ".join(f"p{p} {st[f'p{p}']:.4g}" for p in PERCENTILES)
                         + f" (n = {st['count']})")
    if "estimation" in summary:
        from idapbc.control.estimation.summary import format_lines

        lines += format_lines(summary["estimation"])
    if "wall_time_s" in summary:
        lines.append(f"  {summary.get('computed_chunks', 0)} chunk(s) computed, {summary.get('resumed_chunks', 0)} "
                     f"reused, {summary['wall_time_s']:.1f} s"
                     + (f" (engine {summary['engine']})" if "engine" in summary else ""))
    for f in summary.get("files", []):
        lines.append(f"  wrote {f}")
    return "\n".join(lines)


def _axis_label(name: str, ctx: SweepContext | None) -> str:
    """A swept quantity's axis label with its unit (plant parameters carry units; states are q or p)."""
    from idapbc.analysis.plotting import plain_label

    unit = None
    plant = getattr(ctx, "plant", None)
    for prm in getattr(plant, "parameters", ()) or ():
        if prm.name == name:
            unit = prm.unit
    label = plain_label(name) if not name.startswith("friction") else name.replace("_", " ")
    return f"{label} [{unit}]" if unit and unit != "1" else label


def plot_sweep(directory: str, results: Mapping[str, np.ndarray], spec: SweepSpec, ctx: SweepContext) -> list[str]:
    """Final error and settling time against each swept quantity, coloured by outcome verdict;
    a basin map over the first two swept initial states."""
    from idapbc.analysis.plotting import plot_map

    files = []
    success = results["metric_converged"].astype(bool)
    title = f"{spec.system} / {spec.controller}"
    for name in spec.swept_names:
        path = os.path.join(directory, f"outcome_vs_{name}.png")
        files.append(plot_outcome_vs(results[f"swept_{name}"], results, path, xlabel=_axis_label(name, ctx),
                                     title=f"{title}: outcome against {name}", tol=spec.tol, band=spec.band))
    x0_swept = [r.name for r in spec.x0_ranges if r.swept]
    if len(x0_swept) >= 2:
        a, b = x0_swept[:2]
        path = os.path.join(directory, f"basin_{a}_{b}.png")
        if "verdict" in results:
            files.append(plot_verdict_map(results[f"swept_{a}"], results[f"swept_{b}"], results["verdict"], path,
                                          xlabel=_axis_label(a, ctx) + "(0)", ylabel=_axis_label(b, ctx) + "(0)",
                                          title=f"{title}: basin of attraction (outcome verdicts)"))
        else:
            files.append(plot_map(results[f"swept_{a}"], results[f"swept_{b}"], success.astype(float), path,
                                  xlabel=f"{a}(0)", ylabel=f"{b}(0)", title=f"{title}: basin of attraction",
                                  cbar="converged"))
    return files


def plot_outcome_vs(x, results: Mapping[str, np.ndarray], path: str, *, xlabel: str, title: str, tol: float,
                    band: float) -> str:
    """Two panels against a swept quantity: final error |q(t1) - q_e| (log scale, the convergence
    tolerance drawn) and settling time (band on |q - q_e|), each sample coloured by its verdict.

    Up to :data:`idapbc.analysis.plotting.DENSITY_MIN` samples one marker each; above, an image whose
    cells mix the verdict colours of their samples (opacity: how many), so the figure's cost
    does not grow with N (the per-sample values are in results.npz)."""
    from idapbc.analysis.outcome import VERDICTS
    from idapbc.analysis.plotting import draw_categories, fixed_figure, log_axis, save_fixed

    x = np.asarray(x, float)
    err = np.asarray(results.get("metric_final_error", np.full(x.shape, np.nan)), float)
    settle = np.asarray(results.get("metric_settling_time", np.full(x.shape, np.nan)), float)
    codes = np.asarray(results["verdict"], np.int64) if "verdict" in results else np.zeros(x.shape, np.int64)
    names = list(VERDICTS) if "verdict" in results else ["all"]
    colours = [VERDICT_COLOURS.get(nm, "black") for nm in names]
    err = np.maximum(err, 1e-16)
    fig = fixed_figure((6.5, 5.5), left=1.0, top=0.65)
    a1, a2 = fig.subplots(2, 1, sharex=True)
    fin = np.isfinite(err)
    lo = float(min(err[fin].min(), tol)) if fin.any() else tol / 10
    hi = float(max(err[fin].max(), tol)) if fin.any() else tol * 10
    pad = (hi / lo) ** 0.04 if hi > lo else 2.0
    handles = draw_categories(a1, x, err, codes, names, colours, yedges=np.geomspace(lo / pad, hi * pad, 121))
    draw_categories(a2, x, settle, codes, names, colours)
    log_axis(a1, lo / pad, hi * pad)
    a1.axhline(tol, color="gray", ls=":", lw=1.0)
    from matplotlib.lines import Line2D

    handles.append(Line2D([], [], color="gray", ls=":", lw=1.0, label=f"tolerance {tol:g}"))
    a1.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=4, fontsize=7, frameon=False,
              borderaxespad=0.2, handlelength=1.2, columnspacing=1.0)
    fig.suptitle(title, fontsize=10, y=1 - 0.12 / 5.5)
    a1.set_ylabel("final error |q(t\u2081) \u2212 q\u2091| [rad or m]")  # Unicode: no mathtext parser
    a2.set_ylabel(f"settling time [s] (band {band:g})")
    a2.set_xlabel(xlabel)
    for ax, v in ((a1, err), (a2, settle)):
        ax.grid(True, alpha=0.3)
        missing = int(np.sum(~np.isfinite(v)))
        if missing:
            ax.text(0.99, 0.02, f"{missing} sample(s) without a finite value: not drawn", transform=ax.transAxes,
                    ha="right", va="bottom", fontsize=7)
    return save_fixed(fig, path)


#: Colour of each verdict in the basin maps.
VERDICT_COLOURS = {"converged": "tab:green", "settled_elsewhere": "tab:orange", "diverging": "tab:red",
                   "oscillating": "tab:purple", "not_settled": "tab:olive", "failed": "black"}


def plot_verdict_map(x, y, codes, path: str, *, xlabel: str, ylabel: str, title: str) -> str:
    """Map of the outcome verdicts (codes into :data:`idapbc.analysis.outcome.VERDICTS`) over two swept
    quantities: one marker per sample, or above :data:`idapbc.analysis.plotting.DENSITY_MIN` samples an
    image (a grid: one cell per grid point, exact)."""
    from idapbc.analysis.outcome import VERDICTS
    from idapbc.analysis.plotting import draw_categories, fixed_figure, save_fixed

    x, y, codes = np.asarray(x, float), np.asarray(y, float), np.asarray(codes, np.int64)
    fig = fixed_figure((5.5, 5.0), left=0.9, top=0.65)
    ax = fig.subplots()
    handles = draw_categories(ax, x, y, codes, list(VERDICTS), [VERDICT_COLOURS[nm] for nm in VERDICTS],
                              marker_size=12)
    ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3, fontsize=7, frameon=False,
              borderaxespad=0.2, handlelength=1.2, columnspacing=1.0)
    fig.suptitle(title, fontsize=10, y=1 - 0.12 / 5.0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    return save_fixed(fig, path)
