"""The estimation experiment's figure: each estimator's estimate against the true value, and beneath it
one log-scale panel per kind of excitation signal (:data:`EXCITATION_LABELS`, with their units), with
the estimated parameter's symbol and unit on the top axis (:func:`_estimate_axis`).
"""

from __future__ import annotations

import os

import numpy as np

#: Axis label (mathtext, with its unit) of each estimator's excitation signal.  The estimators use the
#: normalised regressor Phi_f / m, m^2 = eps + |Phi_f|^2 (idapbc.control.estimation.estimators), which is
#: dimensionless: det(Phi_f^T Phi_f) and lambda_min(S) are pure numbers, Delta = Phi_e, the filtered
#: integral of phi phi^T, is in seconds.
EXCITATION_LABELS = {"Delta": r"DREM $|\Delta|$ [s]",
                     "det(Phi_f^T Phi_f)": r"gradient $\det(\bar\Phi_f^\top \bar\Phi_f)$ [1]",
                     "lambda_min(S)": r"concurrent $\lambda_{\min}(S)$ [1]", "det(S)": r"concurrent $\det S$ [1]"}
_LINES = ("-", "--", "-.", (0, (1, 1)), (0, (5, 1, 1, 1)))


def _estimate_axis(design, base, name: str) -> tuple[str, str]:
    """(mathtext symbol, unit) of the estimated parameter: the friction r (eq. 13) or a potential parameter."""
    from idapbc.analysis.plotting import math_label, quantity_units

    if base == "adaptive-friction":
        return r"$\hat r$", quantity_units(design.system)["friction"][0]
    unit = next((p.unit for p in design.system.parameters if p.name == name), "1")
    return math_label(f"{name}_hat"), unit


def _figure(title, curves, true, path, exc_label="excitation", *, symbol="estimate", unit="1"):
    """The estimate of every estimator against the true value (top, in the parameter's unit), and
    beneath one log-scale panel per kind of excitation signal (:data:`EXCITATION_LABELS`); one
    legend below the panels.  ``curves``: (label, t, estimate, excitation[, excitation name]).
    Writes ``path + ".png"`` and the vector copy ``path + ".pdf"``; returns both names."""
    from idapbc.analysis.plotting import legend_below, reference_line, save_figure, subplots

    kinds = list(dict.fromkeys(c[4] if len(c) > 4 else exc_label for c in curves))
    fig, axes = subplots(1 + len(kinds), 1, figsize=(7.5, 3.0 + 1.7 * len(kinds)), sharex=True, squeeze=False,
                         gridspec_kw={"height_ratios": [1.6] + [1.0] * len(kinds)})
    axes = axes[:, 0]
    for k, c in enumerate(curves):
        label, t, est, exc = c[:4]
        line = dict(color=f"C{k % 10}", ls=_LINES[k % len(_LINES)], lw=1.3)
        axes[0].plot(t, est, label=label, **line)
        ax = axes[1 + kinds.index(c[4] if len(c) > 4 else exc_label)]
        ax.semilogy(t, np.maximum(np.abs(exc), 1e-12), label=label, **line)
    reference_line(axes[0], true, f"true value {true:.4g} {unit}")
    axes[0].set_ylabel(f"{symbol} [{unit}]")
    axes[0].set_title(title, fontsize=10)
    for ax, kind in zip(axes[1:], kinds):
        ax.set_ylim(1e-10, None)
        ax.set_ylabel(EXCITATION_LABELS.get(kind, kind), fontsize=9)
    axes[-1].set_xlabel("$t$ [s]")
    for a in axes:
        a.grid(True, alpha=0.3)
    legend_below(fig, axes, ncols=2)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    save_figure(fig, path + ".png")
    return [path + ".png", path + ".pdf"]
