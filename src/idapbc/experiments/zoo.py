"""The zoo systems beyond the paper (cart-pole, inertia wheel, ball-and-beam, VTOL, Pendubot)
with classical IDA-PBC and Prop. 1, one figure per system.

Scenario (every choice is ours, not the publications'; see the "Comparison with the publication" section of each docs/systems/<sys>.md):

* the system's registered design, initial state x0 and horizon t1 (``ZOO_INFO`` of its design
  module, registered in :mod:`idapbc.runs.zoo`), the library's default solver settings;
* ``ida-pbc`` without friction (the design as derived);
* ``adaptive-friction-ce`` (Prop. 1 with Psi1 = 0, docs/adaptive-general.md) where the system
  registers it, with matched viscous friction :data:`FRICTION` on every input (eq. 13), the
  system's default gains and r_hat(0) = 0;
* full report only: ``ida-pbc`` with the same friction (what Prop. 1 is meant to repair).

Each run is judged by its outcome verdict (:func:`idapbc.analysis.outcome.outcome_for`); a claim
"stabilises from the stated x0" is *reproduced* only when that verdict is ``converged``.
"""

from __future__ import annotations

import os
import time

import numpy as np

from idapbc.analysis.plotting import math_label, save_figure, subplots
from idapbc.experiments.common import (
    CONVERGED_TOL,
    Claim,
    case_metrics,
    claims_table,
    md_table,
    progress_step,
    run_metadata,
    sanitize,
    solver_prose,
    solver_settings,
    write_outputs,
)
from idapbc.runs import zoo

#: The zoo systems beyond the paper (the paper's own acrobot and disk-on-disk have their experiments).
SYSTEMS = ("cart-pole", "inertia-wheel", "ball-and-beam", "vtol", "pendubot")
#: Matched viscous friction on each input (eq. 13) for the Prop. 1 runs (and the classical contrast).
FRICTION = 0.5
#: Progress stages of :func:`run`: one per system.
STAGES = len(SYSTEMS)

X0_NOTE = ("initial state x0 is our choice (the ZOO_INFO of the system's design module): the publications' initial "
           "conditions were not available to this reproduction (docs/systems/<sys>.md, \"Comparison with the publication\")")

#: (key, controller, with friction, line role, full report only)
RUNS = (("ida-pbc", "ida-pbc", False, "nominal", False),
        ("ida-pbc-friction", "ida-pbc", True, "classical", True),
        ("prop1-friction", "adaptive-friction-ce", True, "adaptive", False))


def _label(controller: str, friction: bool) -> str:
    return f"{controller}, friction {FRICTION:g}" if friction else f"{controller}, no friction"


def system_runs(name: str, *, quick: bool, samples: int) -> list[dict]:
    """The runs of one zoo system: scenario, solution, metrics (with the outcome verdict)."""
    from idapbc.runs.scenario import Scenario

    entry = zoo.get(name)
    out = []
    for key, ctrl, with_friction, role, full_only in RUNS:
        if ctrl not in entry.controllers or (quick and full_only):
            continue
        sc = Scenario(name, controller=ctrl, friction=(FRICTION,) if with_friction else None, samples=samples)
        r = sc.realise()
        sol = r.simulate()
        s = r.design.system
        m = case_metrics(sol, r.design.q_e, s.angles, controller=r.controller, plant=r.plant)
        m.update(key=key, controller=ctrl, friction=FRICTION if with_friction else 0.0, label=_label(ctrl, with_friction),
                 role=role, scenario=r.scenario.to_dict(), x0=list(map(float, r.x0)), t1=float(r.t1))
        if ctrl == "adaptive-friction-ce":
            # What Prop. 1 certifies: H_z non-increasing, so Hd(t) <= H_z(0) = Hd(x0) + (r - r_hat(0))^2 / (2 Gamma)
            # along the run; the state is confined to that sublevel set of Hd and no further.
            hz0 = np.asarray(sol.Hd, dtype=float)[0]
            m["certified_hd_bound"] = float(hz0) if np.isfinite(hz0) else None
        out.append({"metrics": m, "solution": sol, "system": s, "q_e": r.design.q_e})
    return out


def _finite(sol, attr):
    y = np.asarray(getattr(sol, attr), dtype=float)
    ok = np.all(np.isfinite(y.reshape(len(sol.t), -1)), axis=1) & np.isfinite(sol.t)
    return np.asarray(sol.t)[ok], y[ok]


#: Figure labels of the controllers of :data:`RUNS`.
_CONTROLLER_TEXT = {"ida-pbc": "IDA-PBC", "adaptive-friction-ce": "Prop. 1 (CE, $\\Psi_1 = 0$)"}


def _run_label(m: dict, system) -> str:
    """A run's legend entry: controller, friction with its unit, verdict."""
    from idapbc.analysis.plotting import friction_text

    ctrl = _CONTROLLER_TEXT.get(m["controller"], m["controller"])
    fr = f"friction {friction_text(m['friction'], system)}" if m["friction"] else "no friction"
    return f"{ctrl}, {fr}: {m['verdict']} (final $|q - q_e|$ = {m['final_error']:.2g})"


def draw(name: str, runs: list[dict]):
    """The figure of one zoo system (a :class:`~matplotlib.figure.Figure`; :func:`figure` saves it):
    one panel per quantity with its unit (each q_i beside its p_i, then each input u_j and each
    storage, H_d and H_z apart), the runs overlaid in the line styles of
    :data:`idapbc.analysis.plotting.ROLE_STYLES`, q_e dotted, one legend below the panels."""
    import math

    from idapbc.analysis.plotting import legend_below, quantity_units, reference_line, storage_label, style

    s = runs[0]["system"]
    units = quantity_units(s)
    n, m = s.n, runs[0]["solution"].u.shape[1]
    storages = list(dict.fromkeys(storage_label(r["solution"].storage_name) for r in runs))
    bottom = [("u", j) for j in range(m)] + [("storage", lab) for lab in storages]
    nrows = n + math.ceil(len(bottom) / 2)
    fig, axes = subplots(nrows, 2, figsize=(8.4, 1.75 * nrows + 1.4), sharex=True, squeeze=False)
    panels: list[tuple] = [("q", i, axes[i, 0]) for i in range(n)] + [("p", i, axes[i, 1]) for i in range(n)]
    cells = [axes[n + k // 2, k % 2] for k in range(2 * (nrows - n))]
    panels += [(kind, key, ax) for (kind, key), ax in zip(bottom, cells)]
    for ax in cells[len(bottom):]:
        ax.set_visible(False)
    for kind, key, ax in panels:
        for run in runs:
            sol, st = run["solution"], style(run["metrics"]["role"])
            label = _run_label(run["metrics"], s)
            if kind == "storage":
                if storage_label(sol.storage_name) != key:
                    continue
                t, y = _finite(sol, "Hd")
            else:
                t, y = _finite(sol, kind)
                y = y.reshape(len(t), -1)[:, key]
            ax.plot(t, y, label=label, **st)
        if kind == "q":
            reference_line(ax, float(runs[0]["q_e"][key]), "$q_e$ (target)")
            ax.set_ylabel(f"{math_label(s.q[key].name)} [{units['q'][key]}]")
        elif kind == "p":
            ax.set_ylabel(f"{math_label(s.p[key].name)} [{units['p'][key]}]")
        elif kind == "u":
            ax.set_ylabel(f"$u_{{{key + 1}}}$ [{units['u'][key]}]")
        else:
            ax.set_ylabel(f"{key} [{units['storage']}]")
        ax.grid(True, alpha=0.3)
    for col in range(2):
        shown = [axes[r, col] for r in range(nrows) if axes[r, col].get_visible()]
        shown[-1].set_xlabel("$t$ [s]")
        shown[-1].xaxis.set_tick_params(labelbottom=True)
    x0 = ", ".join(f"{v:g}" for v in runs[0]["metrics"]["x0"])
    fig.suptitle(f"{name}: $x_0$ = ({x0}) (our choice, not the publication's), "
                 f"$t_1$ = {runs[0]['metrics']['t1']:g} s", fontsize=10)
    legend_below(fig, [ax for _, _, ax in panels], ncols=1)
    return fig


def figure(name: str, runs: list[dict], path: str) -> str:
    """Draw (:func:`draw`) and save the figure of one zoo system; returns ``path``."""
    return save_figure(draw(name, runs), path)


def make_claims(name: str, rows: list[dict]) -> list[Claim]:
    """One claim per registered controller run of the design: "stabilises from the stated x0"."""
    claims = []
    for m in rows:
        if m["key"] == "ida-pbc-friction":
            continue  # a contrast, not a claim of the design
        ok = m["verdict"] == "converged"
        what = "classical IDA-PBC" if m["controller"] == "ida-pbc" else f"Prop. 1 ({m['controller']})"
        fr = f" with matched friction {m['friction']:g} on every input" if m["friction"] else ""
        x0 = ", ".join(f"{v:g}" for v in m["x0"])
        claims.append(Claim(
            f"{what} stabilises the {name} at q_e from the stated x0 = ({x0}){fr}",
            f"docs/systems/{name}.md",
            f"{m['outcome_text']} ({m['t1']:g} s run, status {m['status']})",
            "reproduced" if ok else "not reproduced",
            ("outcome verdict converged: final |q - q_e| and |p| within the tolerance" if ok else
             f"outcome verdict {m['verdict']}: the run does not end at (q_e, 0)") + "; x0 is our choice"
            + (f"; Prop. 1 certifies only Hd <= H_z(0) = {m['certified_hd_bound']:.4g} from it"
               if not ok and m.get("certified_hd_bound") is not None else ""),
            id=f"zoo.{name}.{m['key']}",
            short=f"{name}: " + ("IDA-PBC stabilises" if m["controller"] == "ida-pbc" else
                                 f"Prop. 1 (r = {m['friction']:g}) stabilises"),
            horizon=m["t1"], outcome=m["verdict"]))
    return claims


def run(out_dir: str, *, quick: bool = False, samples: int | None = None, systems=SYSTEMS, progress=None) -> dict:
    """Simulate every system of ``systems``; write one figure each, ``metrics.json`` and ``report.md``.

    ``quick``: no classical-with-friction contrast runs and fewer output samples.
    """
    started = time.time()
    os.makedirs(out_dir, exist_ok=True)
    samples = samples or (401 if quick else 1201)
    unknown = [s for s in systems if s not in SYSTEMS]
    if unknown:
        from idapbc.errors import OptionError

        raise OptionError(f"zoo experiment: unknown system(s) {', '.join(unknown)}; choose from {', '.join(SYSTEMS)}")
    per_system, claims, figs, solver = {}, [], {}, None
    for name in systems:
        runs = system_runs(name, quick=quick, samples=samples)
        fname = f"{name}.png"
        figs[name] = os.path.basename(figure(name, runs, os.path.join(out_dir, fname)))
        rows = [r["metrics"] for r in runs]
        solver = solver or solver_settings(runs[0]["solution"], samples=samples)
        entry = zoo.get(name)
        per_system[name] = {"title": entry.title, "controllers": list(entry.controllers), "runs": rows,
                            "figure": fname}
        claims += make_claims(name, rows)
        progress_step(progress, f"zoo: {name}")
    meta = run_metadata(started, solver=solver or {}, seeds={"note": "deterministic scenarios"})
    payload = sanitize({"experiment": "zoo", "quick": quick, "friction": FRICTION, "x0_note": X0_NOTE,
                        "convergence_tol": CONVERGED_TOL, "systems": per_system,
                        "claims": [c.__dict__ for c in claims], "figures": figs, "metadata": meta})
    return write_outputs(out_dir, payload, report_markdown)


def _storage_cell(m: dict) -> str:
    """'yes', 'no (+rise)', or 'n/a' when the run failed before the storage could be judged."""
    if m["storage_nonincreasing"]:
        return "yes"
    rise = m.get("storage_max_increase")
    return f"no (+{rise:.2g})" if rise is not None else "n/a (the run failed)"


def report_markdown(payload: dict) -> str:
    lines = ["# Zoo systems: classical IDA-PBC and Prop. 1", "",
             f"Produced by `idapbc reproduce zoo{' --quick' if payload['quick'] else ''}`. Each system runs its "
             f"registered design from its registered x0 over its registered t1: `ida-pbc` without friction and, "
             f"where the system registers it, `adaptive-friction-ce` (Prop. 1 with Psi1 = 0) with matched "
             f"friction {payload['friction']:g} on every input (eq. 13) and r_hat(0) = 0"
             + ("" if payload["quick"] else "; `ida-pbc` with the same friction for contrast") + ". "
             f"**The {payload['x0_note']}.** "
             f"Verdicts are the outcome of `idapbc.analysis.outcome` (tolerance {payload['convergence_tol']:g}). "
             f"Solver: {solver_prose(payload['metadata']['solver'])}.", ""]
    rows = []
    for name, d in payload["systems"].items():
        for m in d["runs"]:
            rows.append([name, m["label"], f"**{m['verdict']}**", m["final_error"], m["final_momentum"], m["t1"],
                         m["status"], m["max_abs_u"], m["storage_name"],
                         _storage_cell(m),
                         ", ".join(f"{v:.3g}" for v in m.get("final_estimate") or []) or "-"])
    lines.append(md_table(["system", "run", "verdict", "final |q - q_e|", "final |p|", "t1 [s]", "solver status",
                           "max |u|", "storage", "storage non-increasing", "final r_hat"], rows))
    bounds = [(name, m["certified_hd_bound"]) for name, d in payload["systems"].items() for m in d["runs"]
              if m.get("certified_hd_bound") is not None]
    if bounds:
        lines += ["", "**What Prop. 1 certifies.** H_z = Hd + (r - r_hat)^2 / (2 Gamma) is non-increasing, so along "
                  "the run Hd(t) <= H_z(0) = Hd(x0) + (r - r_hat(0))^2 / (2 Gamma), and nothing more: the state stays "
                  "in that sublevel set of Hd. With r_hat(0) = 0 the estimate's error alone contributes r^2 / (2 Gamma). "
                  "H_z(0) per system: " + "; ".join(f"{n} {b:.4g}" for n, b in bounds) + ". Where that set is not "
                  "inside the design's box, or not compact (Vd bounded along a direction), the claim has no "
                  "certificate from this x0 (docs/adaptive-general.md, \"Where Prop. 1 certifies nothing\")."]
    lines += ["", "## Claims", "", claims_table(payload["claims"]), "", "## Figures", "",
              "One figure per system: each coordinate q_i beside its momentum p_i, then each input u_j and "
              "each storage (Hd for ida-pbc, H_z for Prop. 1, in separate panels) against t, with units; the runs "
              "overlaid, their verdicts in the legend below. The initial state is ours, not the "
              "publication's.", ""]
    for name, fname in payload["figures"].items():
        lines += [f"![{name}]({fname})", ""]
    meta = payload["metadata"]
    lines += ["## Run", "", f"wall time {meta['wall_time_s']} s; JAX backend {meta['jax_backend']}", ""]
    return "\n".join(lines)
