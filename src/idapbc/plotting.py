"""Figures, drawn on :class:`matplotlib.figure.Figure` objects without pyplot: no backend is
selected and no global matplotlib state changes; nothing is ever shown on screen."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

#: Line styles of the paper's figures: dashed blue, dash-dot red, solid black, then more.
STYLES = [dict(color="tab:blue", ls="--"), dict(color="tab:red", ls="-."), dict(color="black", ls="-"),
          dict(color="tab:green", ls=":"), dict(color="tab:purple", ls="-"), dict(color="tab:orange", ls="--")]


def subplots(nrows: int = 1, ncols: int = 1, *, figsize=(7, 3), **kw):
    """``(Figure, axes)`` as :func:`matplotlib.pyplot.subplots` returns them, without pyplot."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(nrows, ncols, **kw)


def save_figure(fig, path: str) -> str:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    os.replace(tmp, path)
    return path


def plot_series(cases: Sequence[tuple[str, Any]], attr: str, path: str, *, title: str,
                ylabels: Sequence[str], scale: float = 1.0, references: Sequence[float | None] | None = None,
                reference_label: str = "true value", styles: Sequence[dict] | None = None) -> str:
    """One subplot per column of ``sol.<attr>`` (q, p, u or xi), one line per case."""
    styles = list(styles) if styles is not None else STYLES
    first = getattr(cases[0][1], attr)
    ncol = first.shape[1] if first.ndim == 2 else 1
    fig, axes = subplots(ncol, 1, figsize=(7, 2.4 * ncol + 0.6), sharex=True, squeeze=False)
    for k, (label, sol) in enumerate(cases):
        data = getattr(sol, attr)
        data = data.reshape(data.shape[0], -1)
        for j in range(ncol):
            if j < data.shape[1]:
                axes[j, 0].plot(sol.t, data[:, j] * scale, label=label, **styles[k % len(styles)])
    for j in range(ncol):
        ax = axes[j, 0]
        ax.set_ylabel(ylabels[j] if j < len(ylabels) else f"{attr}{j + 1}")
        ax.grid(True, alpha=0.3)
        ref = references[j] if references is not None and j < len(references) else None
        if ref is not None:
            ax.axhline(ref * scale, color="gray", lw=1.0, ls=":", label=reference_label)
    axes[0, 0].set_title(title)
    axes[-1, 0].set_xlabel("t [s]")
    axes[0, 0].legend(loc="best", fontsize=8)
    return save_figure(fig, path)


def plot_solution(sol, directory: str, prefix: str = "") -> list[str]:
    """Standard figures of one simulation: coordinates, momenta, inputs, energies, controller states."""
    case = [(sol.controller, sol)]
    out = [
        plot_series(case, "q", os.path.join(directory, f"{prefix}coordinates.png"), title=f"{sol.system}: coordinates",
                    ylabels=[f"{n} [rad]" for n in sol.coordinate_names]),
        plot_series(case, "p", os.path.join(directory, f"{prefix}momenta.png"), title=f"{sol.system}: momenta",
                    ylabels=list(sol.momentum_names)),
        plot_series(case, "u", os.path.join(directory, f"{prefix}input.png"), title=f"{sol.system}: control input",
                    ylabels=[f"u{i + 1}" for i in range(sol.u.shape[1])]),
    ]
    fig, ax = subplots(figsize=(7, 3))
    ax.plot(sol.t, sol.Hd, color="black", label="closed-loop storage (Hd / H_z)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("storage")
    ax.grid(True, alpha=0.3)
    ax.legend()
    out.append(save_figure(fig, os.path.join(directory, f"{prefix}storage.png")))
    if sol.xi.shape[1]:
        out.append(plot_series(case, "xi", os.path.join(directory, f"{prefix}estimates.png"),
                               title=f"{sol.system}: controller states", ylabels=list(sol.state_names)))
    return out


def plot_map(x, y, values, path: str, *, xlabel: str, ylabel: str, title: str, cbar: str) -> str:
    """Scatter map of a per-sample value over two swept quantities (basin of attraction)."""
    fig, ax = subplots(figsize=(5.5, 4.5))
    sc = ax.scatter(x, y, c=values, s=12, cmap="RdYlGn", vmin=0, vmax=1)
    fig.colorbar(sc, ax=ax, label=cbar)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    return save_figure(fig, path)


def plot_binned_rate(values, success, path: str, *, xlabel: str, title: str, bins: int = 20) -> str:
    """Success rate of samples binned along one swept quantity."""
    values, success = np.asarray(values, float), np.asarray(success, bool)
    edges = np.linspace(values.min(), values.max(), bins + 1) if values.max() > values.min() else \
        np.array([values.min() - 0.5, values.min() + 0.5])
    idx = np.clip(np.digitize(values, edges) - 1, 0, len(edges) - 2)
    centers = (edges[:-1] + edges[1:]) / 2
    rate = np.array([success[idx == i].mean() if np.any(idx == i) else np.nan for i in range(len(centers))])
    fig, ax = subplots(figsize=(6, 3.2))
    ax.plot(centers, rate, marker="o", color="black")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("success rate")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    return save_figure(fig, path)
