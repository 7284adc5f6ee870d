"""Figures, drawn on :class:`matplotlib.figure.Figure` objects without pyplot: no backend is
selected and no global matplotlib state changes; nothing is ever shown on screen.

Every figure is written twice: a PNG at :data:`DPI` (embedded in the HTML report) and a
vector copy (:data:`VECTOR_FORMAT`) beside it.  Line styles carry one meaning in every figure
(:data:`ROLE_STYLES`).
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure

#: Resolution of the PNG copies, and the vector format written beside each PNG.
DPI = 200
VECTOR_FORMAT = "pdf"

#: One legend style per role, the same in every figure of the library and the reports.
ROLE_STYLES: dict[str, dict] = {
    "classical": dict(color="tab:blue", ls="--", lw=1.4),        # classical IDA-PBC (with friction / as-is)
    "adaptive": dict(color="black", ls="-", lw=1.4),             # the paper's adaptive law of that figure
    "fixed": dict(color="tab:red", ls="-.", lw=1.4),             # a fixed (wrong) estimate
    "exact": dict(color="tab:green", ls="-", lw=1.2),            # classical IDA-PBC with the exact parameter
    "nominal": dict(color="tab:purple", ls=(0, (5, 1, 1, 1)), lw=1.2),  # classical IDA-PBC, no friction
    "other": dict(color="tab:orange", ls=(0, (1, 1)), lw=1.4),   # a second adaptive law (Prop. 2)
    "true": dict(color="gray", ls=":", lw=1.2),                  # true parameter value / q_e (reference line)
}
#: The roles in the order :data:`STYLES` lists them (for callers that index styles by position).
STYLES = [ROLE_STYLES[k] for k in ("classical", "fixed", "adaptive", "exact", "other", "nominal")]


def style(role: str) -> dict:
    """The line style of a role of :data:`ROLE_STYLES` (KeyError names the known roles)."""
    try:
        return dict(ROLE_STYLES[role])
    except KeyError:
        raise KeyError(f"unknown line role {role!r}; known: {', '.join(ROLE_STYLES)}") from None


def subplots(nrows: int = 1, ncols: int = 1, *, figsize=(7, 3), **kw):
    """``(Figure, axes)`` as :func:`matplotlib.pyplot.subplots` returns them, without pyplot."""
    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.subplots(nrows, ncols, **kw)


def vector_path(path: str) -> str:
    """The vector copy written beside the PNG ``path``."""
    return os.path.splitext(path)[0] + "." + VECTOR_FORMAT


def save_figure(fig, path: str) -> str:
    """Write ``fig`` as a PNG at :data:`DPI` to ``path`` and a vector copy beside it; returns ``path``."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    for target, fmt, dpi in ((path, "png", DPI), (vector_path(path), VECTOR_FORMAT, None)):
        tmp = target + ".tmp." + fmt
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format=fmt)
        os.replace(tmp, target)
    return path


def reference_line(ax, value: float, label: str | None = None) -> None:
    """A horizontal reference (q_e, or a true parameter) in the ``true`` style."""
    ax.axhline(value, label=label, **style("true"))


def plot_series(cases: Sequence[tuple[str, Any]], attr: str, path: str, *, title: str,
                ylabels: Sequence[str], scale: float = 1.0, references: Sequence[float | None] | None = None,
                reference_label: str = "true value", styles: Sequence[dict] | None = None,
                roles: Sequence[str] | None = None, inset: tuple[float, float] | None = None,
                storage: str | None = None) -> str:
    """One subplot per column of ``sol.<attr>`` (q, p, u or xi), one line per case.

    ``roles`` picks each case's style from :data:`ROLE_STYLES` (else ``styles``, else
    :data:`STYLES` by position); ``references`` draws a reference line per subplot (q_e or a true
    value); ``inset = (t0, t1)`` splits each row: a narrow panel zoomed on that time window (a
    crowded swing-up) beside the whole run; ``storage`` (an axis label) adds a last subplot with
    the closed-loop storage ``sol.Hd``.
    """
    if roles is not None:
        styles = [style(r) for r in roles]
    styles = list(styles) if styles is not None else STYLES
    first = getattr(cases[0][1], attr)
    ncol = first.shape[1] if first.ndim == 2 else 1
    nrow = ncol + (1 if storage else 0)
    if inset is None:
        fig, axes = subplots(nrow, 1, figsize=(7, 2.4 * nrow + 0.6), sharex=True, squeeze=False)
        panels = [axes[:, 0]]
    else:
        fig, axes = subplots(nrow, 2, figsize=(9, 2.4 * nrow + 0.6), sharex="col", sharey="row", squeeze=False,
                             gridspec_kw={"width_ratios": [1, 2]})
        panels = [axes[:, 0], axes[:, 1]]
    for col in panels:
        for j in range(ncol):
            ax = col[j]
            for k, (label, sol) in enumerate(cases):
                data = getattr(sol, attr)
                data = data.reshape(data.shape[0], -1)
                if j < data.shape[1]:
                    ax.plot(sol.t, data[:, j] * scale, label=label, **styles[k % len(styles)])
            ax.grid(True, alpha=0.3)
            ref = references[j] if references is not None and j < len(references) else None
            if ref is not None:
                reference_line(ax, ref * scale, reference_label)
        if storage:
            ax = col[ncol]
            for k, (label, sol) in enumerate(cases):
                ax.plot(sol.t, sol.Hd, label=label, **styles[k % len(styles)])
            ax.grid(True, alpha=0.3)
        col[-1].set_xlabel("$t$ [s]")
    for j in range(nrow):
        axes[j, 0].set_ylabel(storage if j == ncol else ylabels[j] if j < len(ylabels) else f"{attr}{j + 1}")
    if inset is not None:
        axes[0, 0].set_xlim(*inset)
        axes[0, 0].set_title(f"swing-up, ${inset[0]:g} \\leq t \\leq {inset[1]:g}$ s", fontsize=9)
        axes[0, 1].set_title("whole run", fontsize=9)
        fig.suptitle(title)
        axes[0, 1].legend(loc="upper right", fontsize=8)
    else:
        axes[0, 0].set_title(title)
        axes[0, 0].legend(loc="best", fontsize=8)
    return save_figure(fig, path)


#: Names written as Greek letters by :func:`math_label`.
GREEK = ("alpha", "beta", "gamma", "delta", "epsilon", "zeta", "eta", "theta", "iota", "kappa", "lambda", "mu",
         "nu", "xi", "pi", "rho", "sigma", "tau", "upsilon", "phi", "chi", "psi", "omega")


def _sym(base: str) -> str:
    return "\\" + base if base in GREEK else base


def math_label(name: str) -> str:
    """A mathtext label for a variable name: ``q1`` -> ``$q_{1}$``, ``r_hat`` -> ``$\\hat{r}$``,
    ``theta`` -> ``$\\theta$``, ``p_theta`` -> ``$p_{\\theta}$``, ``x`` -> ``$x$``; other names as given."""
    m = re.fullmatch(r"([A-Za-z]+)_?(\d+)", name)
    if m:
        return f"${_sym(m.group(1))}_{{{m.group(2)}}}$"
    m = re.fullmatch(r"([A-Za-z]+?)(\d*)_hat", name)
    if m:
        return f"$\\hat{{{_sym(m.group(1))}}}" + (f"_{{{m.group(2)}}}$" if m.group(2) else "$")
    m = re.fullmatch(r"([A-Za-z])_([A-Za-z]+|\d+)", name)
    if m and (len(m.group(2)) == 1 or m.group(2) in GREEK or m.group(2).isdigit()):
        return f"${m.group(1)}_{{{_sym(m.group(2))}}}$"
    if name in GREEK or re.fullmatch(r"[A-Za-z]", name):
        return f"${_sym(name)}$"
    return name


def storage_label(name: str) -> str:
    """The mathtext name of a run's storage (``Solution.storage_name``: ``"Hd"`` or ``"H_z"``, or a
    longer label that starts with one): ``$H_d$`` or ``$H_z$``."""
    head = str(name).split(" ")[0]
    return {"Hd": "$H_d$", "H_d": "$H_d$", "H_z": "$H_z$", "Hz": "$H_z$", "Hd_a": "$H_{d,a}$"}.get(head, math_label(head))


def _normalised(system) -> bool:
    """Whether M is a matrix of pure numbers (no parameter): the model is then normalised per unit mass
    or inertia (the PVTOL's M = I), its momenta are velocities and its inputs accelerations."""
    import sympy as sp

    return not (sp.Matrix(system.M).free_symbols - set(system.q))


def quantity_units(system) -> dict:
    """Units of the quantities of a run of ``system``, for axis labels (mathtext):

    * ``q``: ``system.coordinate_units`` (rad for angles, m otherwise by default);
    * ``p``: kg m^2/s per rad, kg m/s per m (a normalised model, M of pure numbers: rad/s, m/s);
    * ``u``: N m for an input that acts on angles only, N on lengths only (normalised: the
      acceleration of the coordinate it drives with a parameter-free entry of G, rad/s^2 or m/s^2);
    * ``friction``: of the viscous friction coefficient r on each input (eq. 13): N m s/rad, N s/m
      (normalised: 1/s);
    * ``storage``: J (normalised: J/kg).
    """
    import numpy as _np

    n, m = system.n, system.m
    angles = list(system.angles)
    qu = list(system.coordinate_units) if system.coordinate_units else ["rad" if a else "m" for a in angles]
    norm = _normalised(system)
    if norm:
        pu = [f"{u}/s" for u in qu]
    else:
        pu = ["kg m$^2$/s" if u == "rad" else "kg m/s" if u == "m" else f"kg m {u}/s" for u in qu]
    # G(q) (the VTOL): its structure at a generic q, where no entry vanishes by accident
    Gs = system.G
    G = _np.array(Gs.subs(system.nominal_subs()).subs({v: 0.5 for v in system.q}), dtype=float)
    params = {p.symbol for p in system.parameters}
    uu, fu = [], []
    for j in range(m):
        rows = [i for i in range(n) if abs(G[i, j]) > 0]
        if norm:
            plain = [i for i in rows if not (Gs[i, j].free_symbols & params)] or rows
            unit = f"{qu[plain[0]]}/s$^2$" if plain else "1"
            uu.append(unit)
            fu.append("1/s")
            continue
        kinds = {qu[i] for i in rows}
        if kinds == {"rad"}:
            uu.append("N m")
            fu.append("N m s/rad")
        elif kinds == {"m"}:
            uu.append("N")
            fu.append("N s/m")
        else:
            uu.append("N m or N")
            fu.append("SI")
    return {"q": qu, "p": pu, "u": uu, "friction": fu, "storage": "J/kg" if norm else "J"}


def _units(system, n: int, m: int) -> tuple[list[str], list[str], list[str]]:
    """Units of q, p and u (:func:`quantity_units`).  Without the system (``None``) the units stay
    generic (SI)."""
    if system is None:
        return ["SI"] * n, ["SI"] * n, ["SI"] * m
    u = quantity_units(system)
    return u["q"], u["p"], u["u"]


def friction_text(value: float, system) -> str:
    """``$r$ = 0.5 N s/m``: a viscous friction value with its unit (one per input when they differ)."""
    units = quantity_units(system)["friction"]
    if len(set(units)) == 1:
        return f"$r$ = {value:g} {units[0]}"
    return f"$r$ = {value:g} (" + ", ".join(f"{u} on $u_{{{j + 1}}}$" for j, u in enumerate(units)) + ")"


def legend_below(fig, axes, *, ncols: int | None = None, fontsize: float = 8, extra=()) -> None:
    """One legend for the whole figure, below its axes (off the data): the distinct labels of
    ``axes`` in order of appearance, then ``extra`` (handle, label) pairs."""
    seen: dict[str, Any] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab and not lab.startswith("_") and lab not in seen:
                seen[lab] = h
    for h, lab in extra:
        seen.setdefault(lab, h)
    if seen:
        fig.legend(list(seen.values()), list(seen), loc="outside lower center", fontsize=fontsize, frameon=False,
                   ncols=ncols or min(len(seen), 2))


def plot_solution(sol, directory: str, prefix: str = "", system=None, q_e=None) -> list[str]:
    """Standard figures of one simulation: coordinates, momenta, inputs, energies, controller states.

    ``system`` (the plant's :class:`MechanicalSystem`) gives the axes their units; ``q_e`` (the
    target) and p = 0 are drawn as reference lines."""
    case = [(sol.controller, sol)]
    qu, pu, uu = _units(system, len(sol.coordinate_names), sol.u.shape[1])
    out = [
        plot_series(case, "q", os.path.join(directory, f"{prefix}coordinates.png"), title=f"{sol.system}: coordinates",
                    ylabels=[f"{math_label(n)} [{u}]" for n, u in zip(sol.coordinate_names, qu)],
                    references=None if q_e is None else list(q_e), reference_label="$q_e$"),
        plot_series(case, "p", os.path.join(directory, f"{prefix}momenta.png"), title=f"{sol.system}: momenta",
                    ylabels=[f"{math_label(n)} [{u}]" for n, u in zip(sol.momentum_names, pu)],
                    references=None if q_e is None else [0.0] * len(pu), reference_label="$p = 0$"),
        plot_series(case, "u", os.path.join(directory, f"{prefix}input.png"), title=f"{sol.system}: control input",
                    ylabels=[f"$u_{{{i + 1}}}$ [{uu[i]}]" for i in range(sol.u.shape[1])]),
    ]
    fig, ax = subplots(figsize=(7, 3))
    name = storage_label(getattr(sol, "storage_name", "Hd"))
    ax.plot(sol.t, sol.Hd, label=f"closed-loop storage {name}", **style("adaptive"))
    ax.set_xlabel("$t$ [s]")
    ax.set_ylabel(f"{name} [{quantity_units(system)['storage'] if system is not None else 'J'}]")
    ax.set_title(f"{sol.system}: closed-loop storage")
    ax.grid(True, alpha=0.3)
    out.append(save_figure(fig, os.path.join(directory, f"{prefix}storage.png")))
    if sol.xi.shape[1]:
        out.append(plot_series(case, "xi", os.path.join(directory, f"{prefix}estimates.png"),
                               title=f"{sol.system}: controller states", ylabels=[math_label(n) for n in sol.state_names]))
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


# --------------------------------------------------------------------------- sweep figures

#: Above this many samples a sweep figure draws a per-cell image instead of one marker per
#: sample: the cost no longer grows with N, and the per-sample values stay in results.npz.
DENSITY_MIN = 1000
#: Most cells per axis of a sweep figure's image (a grid with at most this many values per axis
#: gets one cell per value: no information is lost).
MAX_CELLS = 240


def fixed_figure(figsize, *, left: float = 0.8, right: float = 0.15, top: float = 0.55, bottom: float = 0.55):
    """A :class:`~matplotlib.figure.Figure` with fixed margins in inches: no layout engine and
    no ``bbox_inches='tight'`` pass, so each save draws the figure once (cheap sweep figures)."""
    fig = Figure(figsize=figsize)
    w, h = figsize
    fig.subplots_adjust(left=left / w, right=1 - right / w, top=1 - top / h, bottom=bottom / h)
    return fig


def save_fixed(fig, path: str) -> str:
    """:func:`save_figure` for a :func:`fixed_figure` (the same PNG and vector copy, one draw each)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    for target, fmt, dpi in ((path, "png", DPI), (vector_path(path), VECTOR_FORMAT, None)):
        tmp = target + ".tmp." + fmt
        # zlib level 1: the same pixels, about 25% larger, the encoding 2-3x faster (~50 ms less)
        kw = {"pil_kwargs": {"compress_level": PNG_COMPRESS_LEVEL}} if fmt == "png" else {}
        fig.savefig(tmp, dpi=dpi, format=fmt, **kw)
        os.replace(tmp, target)
    return path


#: zlib level of the sweep figures' PNG copies (:func:`save_fixed`).
PNG_COMPRESS_LEVEL = 1


def cell_edges(values, lo: float | None = None, hi: float | None = None, cells: int = 120) -> np.ndarray:
    """Edges of the image cells along one axis of finite ``values``: midpoints between the
    distinct values when there are at most :data:`MAX_CELLS` of them (a grid: one cell per
    value), else ``cells`` equal cells over [lo, hi] (default: the values' range)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return np.array([0.0, 1.0])
    u = np.unique(v)
    if u.size <= MAX_CELLS and (u.size < v.size or u.size <= 60):
        if u.size == 1:
            return np.array([u[0] - 0.5, u[0] + 0.5])
        mid = (u[:-1] + u[1:]) / 2
        return np.concatenate([[u[0] - (mid[0] - u[0])], mid, [u[-1] + (u[-1] - mid[-1])]])
    lo = float(u[0]) if lo is None else lo
    hi = float(u[-1]) if hi is None else hi
    if not hi > lo:
        return np.array([lo - 0.5, lo + 0.5])
    return np.linspace(lo, hi, int(cells) + 1)


def category_image(x, y, codes, colours: Sequence, xedges, yedges) -> np.ndarray:
    """An RGBA image ``(ny, nx, 4)`` of categorised samples: each cell's colour is the mix of its
    samples' category colours weighted by their counts, its opacity grows with the number of
    samples (log scale, 0.35 for one sample, 1 for the fullest cell; 1 everywhere when no cell
    holds more than one sample); empty cells are transparent.  Samples with a non-finite x or y
    are left out (the caller says how many)."""
    from matplotlib.colors import to_rgb

    x, y, codes = np.asarray(x, float), np.asarray(y, float), np.asarray(codes, np.int64)
    keep = np.isfinite(x) & np.isfinite(y)
    x, y, codes = x[keep], y[keep], codes[keep]
    nx, ny, K = len(xedges) - 1, len(yedges) - 1, len(colours)
    ix = np.clip(np.searchsorted(xedges, x, side="right") - 1, 0, nx - 1)
    iy = np.clip(np.searchsorted(yedges, y, side="right") - 1, 0, ny - 1)
    counts = np.bincount((iy * nx + ix) * K + codes, minlength=nx * ny * K).reshape(ny * nx, K)
    total = counts.sum(axis=1)
    rgb = counts @ np.array([to_rgb(c) for c in colours]) / np.maximum(total, 1)[:, None]
    if total.size and total.max() > 1:
        fill = np.log1p(np.maximum(total - 1, 0)) / np.log1p(total.max() - 1)
        alpha = np.where(total > 0, 0.35 + 0.65 * fill, 0.0)
    else:  # one sample per cell at most (a grid): full colour
        alpha = (total > 0).astype(float)
    return np.concatenate([rgb, alpha[:, None]], axis=1).reshape(ny, nx, 4)


def draw_categories(ax, x, y, codes, names: Sequence[str], colours: Sequence, *, xedges=None, yedges=None,
                    marker_size: float = 10) -> list:
    """Samples ``(x, y)`` coloured by category ``codes`` (indices into ``names``/``colours``) on
    ``ax``: one marker per sample up to :data:`DENSITY_MIN` samples, else a
    :func:`category_image` (size-independent); both rasterized in the vector copy.  Returns
    legend handles ``name (count)`` for the categories present."""
    from matplotlib.patches import Patch

    x, y, codes = np.asarray(x, float), np.asarray(y, float), np.asarray(codes, np.int64)
    handles = []
    dense = x.size > DENSITY_MIN
    if dense:
        xedges = cell_edges(x) if xedges is None else xedges
        yedges = cell_edges(y) if yedges is None else yedges
        img = category_image(x, y, codes, colours, xedges, yedges)
        # a mesh, not imshow: its cells stay exact on a log axis
        ax.pcolormesh(xedges, yedges, img, shading="flat", rasterized=True, linewidth=0)
    for i, (name, colour) in enumerate(zip(names, colours)):
        sel = codes == i
        if not np.any(sel):
            continue
        if not dense:
            ax.scatter(x[sel], y[sel], s=marker_size, color=colour, rasterized=True)
        handles.append(Patch(color=colour, label=f"{name} ({int(sel.sum())})"))
    return handles




_SUB = str.maketrans("0123456789", "₀₁₂₃₄₅₆₇₈₉")
_SUP = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


def plain_label(name: str) -> str:
    """``q1`` -> ``q₁``: :func:`math_label` in Unicode, without mathtext (whose parser costs
    about 0.3 s to build on first use: the sweep figures avoid it)."""
    import re as _re

    m = _re.fullmatch(r"([A-Za-z]+)_?(\d+)", name)
    if m:
        return m.group(1) + m.group(2).translate(_SUB)
    m = _re.fullmatch(r"([A-Za-z]+?)(\d*)_hat", name)
    if m:
        return m.group(1) + "̂" + m.group(2).translate(_SUB)
    return name


def power_of_ten(v: float, _pos=None) -> str:
    """A log-axis tick label in Unicode (``4×10⁻²``), without mathtext."""
    if not (np.isfinite(v) and v > 0):
        return ""
    k = int(np.floor(np.log10(v) + 1e-9))
    m = v / 10.0 ** k
    e = f"10{str(k).translate(_SUP)}"
    return e if abs(m - 1) < 1e-6 else f"{m:.2g}×{e}"


def log_axis(ax, lo: float, hi: float) -> None:
    """A log y axis over [lo, hi] with Unicode tick labels: decades, 1-2-5 ticks under two
    decades, 1...9 under one."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    ax.set_yscale("log")
    ax.set_ylim(lo, hi)
    subs = tuple(float(k) for k in range(1, 10)) if hi / lo < 10 else (1.0, 2.0, 5.0) if hi / lo < 100 else (1.0,)
    ax.yaxis.set_major_locator(LogLocator(base=10, subs=subs))
    ax.yaxis.set_major_formatter(FuncFormatter(power_of_ten))
    ax.yaxis.set_minor_formatter(NullFormatter())
