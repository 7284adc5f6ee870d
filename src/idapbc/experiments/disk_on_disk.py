"""Experiment of §7.2: the disk-on-disk with an uncertain potential term (Figs. 6-8).

Scenario (the paper gives the model, the gains and theta; the rest is ours and documented):

* plant: the disk-on-disk of §7.1 with m22 = 2 m2 (r1 + r2)^2 (the printed entry lacks the
  square, see docs/paper-notes.md), uncertain term theta = m2 g (r1 + r2) = 0.0477 (g = 9.81);
* the paper's "theta = vartheta + zeta, zeta a fixed estimate, zeta = theta / 2" is read as:
  the non-adaptive controller is IDA-PBC (61) that believes theta = zeta, and the adaptive
  controllers start from the same knowledge, theta_hat(0) = zeta;
* controllers: non-adaptive (61) with zeta; Prop. 3 (state transformation) with Gamma = 1,
  Psi1 = G K1 G^T M^-1 with the damping-matched K1 (controllers.gains.damping_matched_psi1_gain)
  and Psi2 = 0 (any Psi2 != 0 makes Psi4 < 0 at the equilibrium itself); Prop. 2 for contrast;
  IDA-PBC with the exact theta as a reference the paper does not show;
* initial condition (not given in the paper): q(0) = (0, 0.1 rad), p(0) = 0, the upper disk
  tilted 5.7 degrees; a grid of other initial conditions is run too;
* horizon t1 = 60 s for the figures, 300 s to tell a steady state from a slow transient;
  the library's default solver settings (:mod:`idapbc.core.defaults`), printed in the report.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from idapbc.analysis.plotting import plot_series, reference_line, save_figure, style, subplots
from idapbc.control.controllers import IDAPBC, AdaptivePotential, AdaptivePotentialST
from idapbc.control.controllers.gains import damping_matched_psi1_gain
from idapbc.design.disk_on_disk import disk_on_disk_design, uncertain_disk_on_disk
from idapbc.experiments.common import (
    CONVERGED_TOL,
    SETTLING_DEFINITION,
    Case,
    Claim,
    case_metrics,
    claims_table,
    md_table,
    progress_step,
    run_case,
    run_metadata,
    sanitize,
    settling_text,
    solver_prose,
    solver_settings,
    write_outputs,
)
from idapbc.model.systems.plant import Plant

X0 = (0.0, 0.1, 0.0, 0.0)
#: A second initial condition for the certificate monitor of Prop. 3 (q0 = (pi/4, -pi/4), p0 = 0).
CERT_X0 = (np.pi / 4, -np.pi / 4, 0.0, 0.0)
THETA_PRINTED = 0.0477


def controllers(design, *, psi1_gain: float | None = None, psi2_gain: float = 0.0):
    theta = design.values()["theta"]
    zeta = theta / 2
    k1 = damping_matched_psi1_gain(design) if psi1_gain is None else psi1_gain
    return {
        "exact": (IDAPBC(design), None, "IDA-PBC, exact theta (reference)"),
        "fixed": (IDAPBC(design, model_values={"theta": zeta}), None, "IDA-PBC, fixed estimate zeta = theta/2"),
        "prop3": (AdaptivePotentialST(design, gamma=1.0, psi1_gain=k1, psi2_gain=psi2_gain), [zeta],
                  "adaptive, Prop. 3 (state transformation)"),
        "prop2": (AdaptivePotential(design, gamma=1.0), [zeta], "adaptive, Prop. 2 (no transformation)"),
    }


#: Line roles (idapbc.analysis.plotting.ROLE_STYLES) of the cases, the same in every figure.
ROLES = {"exact": "exact", "fixed": "fixed", "prop3": "adaptive", "prop2": "other"}


def _cases(design, plant, x0, t1, ctrls) -> list[Case]:
    theta = [design.values()["theta"]]
    return [Case(key, label, plant, c, x0, t1, xi0=xi0, theta_true=theta if xi0 is not None else None,
                 role=ROLES.get(key, "adaptive"))
            for key, (c, xi0, label) in ctrls.items()]


def psi4_monitor(controller, sol) -> dict:
    """Where Prop. 3's condition Psi4 > 0 fails along a trajectory."""
    f = controller.psi4_function()
    vals = f(sol.q, sol.p)[:, 0, 0]
    neg = vals < 0
    q_e = np.asarray(controller.design.q_e, float)
    at_rest = float(np.asarray(f(q_e[None], np.zeros((1, q_e.size))))[0, 0, 0])
    return {"fraction_negative": float(neg.mean()), "fraction_positive": float((vals > 0).mean()), "min": float(vals.min()), "max": float(vals.max()),
            "first_negative_t": float(sol.t[np.argmax(neg)]) if neg.any() else None,
            "at_end": float(vals[-1]), "at_rest": at_rest}


def _fig8(results, theta, path):
    fig, (ax1, ax2) = subplots(2, 1, figsize=(7, 5.4), sharex=True)
    for case, sol in results:
        ax1.plot(sol.t, sol.u[:, 0], label=case.label, **style(case.role))
        if sol.xi.shape[1]:
            ax2.plot(sol.t, sol.xi[:, 0], label=f"$\\hat\\theta$ ({case.label})", **style(case.role))
    reference_line(ax2, theta, f"true $\\theta$ = {theta:.4g} J")
    ax2.axhline(theta / 2, label="fixed estimate $\\zeta = \\theta/2$", **style("fixed"))
    ax1.set_ylabel("$u$ [N m]")
    ax1.set_title("disk-on-disk: control torque (top) and estimate (bottom), cf. Fig. 8")
    ax2.set_ylabel("$\\hat\\theta$ [J]")
    ax2.set_xlabel("$t$ [s]")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    return save_figure(fig, path)


#: Friction study of Prop. 1 on the disk-on-disk (docs/outcomes.md): matched friction on the actuated disk.
FRICTION_RANGE = (0.0, 0.02)
FRICTION_HIGH = 0.01
FRICTION_T1 = 100.0


def friction_study(design, *, quick: bool, samples: int) -> dict:
    """Does friction destabilise classical IDA-PBC, and does Prop. 1 recover it above the margin?

    The critical friction by :func:`idapbc.analysis.robustness.robustness`; then classical IDA-PBC and the
    adaptive friction controller (Prop. 1, Gamma = 1, Psi1 = 0, r_hat(0) = 0) at friction
    :data:`FRICTION_HIGH`: the classical run over :data:`FRICTION_T1`, the adaptive one over
    FRICTION_T1 (quick) or 3 FRICTION_T1 (full report), each with its outcome verdict.
    """
    from idapbc.analysis.monitor import monitor_solution
    from idapbc.analysis.robustness import plot_eigenvalues, robustness
    from idapbc.control.controllers import AdaptiveFriction

    s = design.system
    ida = IDAPBC(design)
    res = robustness(ida, Plant.of(s), "friction", *FRICTION_RANGE, points=6 if quick else 41, confirm=not quick)
    out = {"range": list(FRICTION_RANGE), "points": len(res["scan"]["values"]), "critical": res["critical"],
           "crossing": res.get("crossing"), "confirm": res.get("confirm"), "note": res.get("note", ""),
           "max_real_part_max": float(np.max(res["scan"]["max_real_part"])), "friction": FRICTION_HIGH, "runs": {}}
    fig = plot_eigenvalues(res)
    fig.axes[0].set_xlabel("friction $r$ [N m s/rad]")
    fig.axes[0].set_ylabel(r"Re $\lambda$ [1/s]")
    out["figure"] = fig
    plant = Plant.of(s, friction=FRICTION_HIGH)
    adaptive_t1 = FRICTION_T1 if quick else 3 * FRICTION_T1
    for key, ctrl, xi0, t_end in (("classical", ida, None, FRICTION_T1),
                                  ("adaptive", AdaptiveFriction(design, gamma=1.0, psi1_gain=0.0), [0.0], adaptive_t1)):
        sol = run_case(Case(key, "", plant, ctrl, X0, t_end, xi0=xi0), samples=samples)
        m = case_metrics(sol, design.q_e, s.angles, controller=ctrl, plant=plant)
        mon = monitor_solution(sol, ctrl, plant, series=False)
        o = m["outcome"]
        out["runs"][key] = {"controller": ctrl.key, "t1": t_end, "verdict": m["verdict"], "outcome_text": m["outcome_text"],
                            "final_error": m["final_error"], "time_to_converge": o.get("time_to_converge"),
                            "horizon_needed": o.get("horizon_needed"),
                            "slowest_time_constant": o.get("slowest_time_constant"),
                            "final_estimate": (m.get("final_estimate") or [None])[0], "status": m["status"],
                            "certificate_holds": mon["certificate_holds"], "certificate": mon["message"],
                            "solution": sol}
    return out


def gains_table(design, ctrls) -> list[dict]:
    """Name, symbol, value and unit of every gain of the experiment's controllers (eq. 61, Props. 2-3).

    Units follow from the storages being energies [J]: kp (Vd's quadratic term in the shaped
    coordinate) and the adaptation gain Gamma of theta [J] (theta_tilde^2 / (2 Gamma) is an
    energy); the others are stated where they were derived and left as "-" otherwise.
    """
    v = design.values()
    rows = [{"controller": "IDA-PBC (61)", "name": "kp", "symbol": "k_p", "value": v["kp"], "unit": "-"},
            {"controller": "IDA-PBC (61)", "name": "kv", "symbol": "k_v", "value": v["kv"], "unit": "-"}]
    for k in ("k1", "k2", "k3"):
        rows.append({"controller": "IDA-PBC (61), Md", "name": k, "symbol": k, "value": v[k], "unit": "-"})
    for key, what in (("prop3", "Prop. 3"), ("prop2", "Prop. 2")):
        c = ctrls[key][0]
        rows.append({"controller": what, "name": "gamma", "symbol": "Gamma", "value": float(np.ravel(c.gamma)[0]),
                     "unit": "J"})
        if key == "prop3":
            rows.append({"controller": what, "name": "psi1_gain", "symbol": "K1 (Psi1 = G K1 G^T M^-1)",
                         "value": float(c.psi1_gain or 0.0), "unit": "-"})
            rows.append({"controller": what, "name": "psi2_gain", "symbol": "Xi2 (Psi2 = G Xi2)",
                         "value": float(np.ravel(c.psi2_gain if c.psi2_gain is not None else [0.0])[0]), "unit": "-"})
    return rows


def run(out_dir: str, *, t1: float = 60.0, long_t1: float = 300.0, samples: int = 1201,
        quick: bool = False, progress=None) -> dict:
    """Run the experiment; write figures, ``metrics.json`` and ``report.md`` into ``out_dir``.

    ``progress``: a tqdm bar advanced by one per stage (:data:`STAGES` stages).
    """
    from idapbc.analysis.monitor import monitor_solution

    started = time.time()
    os.makedirs(out_dir, exist_ok=True)
    design = disk_on_disk_design()
    s = design.system
    theta = design.values()["theta"]
    plant = Plant.of(s)
    ctrls = controllers(design)
    main = [(c, run_case(c, samples=samples)) for c in _cases(design, plant, X0, t1, ctrls)]
    progress_step(progress, f"disk-on-disk: figure runs ({t1:g} s)")
    long = {c.key: run_case(c, samples=samples) for c in _cases(design, plant, X0, long_t1, ctrls)}
    progress_step(progress, f"disk-on-disk: long runs ({long_t1:g} s)")
    metrics = {}
    for case, sol in main:
        m = case_metrics(sol, design.q_e, s.angles, theta_true=case.theta_true, controller=case.controller,
                         plant=plant)
        lm = case_metrics(long[case.key], design.q_e, s.angles, theta_true=case.theta_true,
                          controller=case.controller, plant=plant)
        i20 = int(np.searchsorted(sol.t, 20.0))
        sc = case.scenario(samples)
        m["scenario"] = None if sc is None else sc.to_dict()
        m.update(label=case.label, q1_deg_at_20s=float(np.degrees(sol.q[i20, 0])),
                 q1_deg_at_t1=float(np.degrees(sol.q[-1, 0])),
                 max_abs_q1_deg=float(np.degrees(np.abs(sol.q[:, 0]).max())),
                 long_horizon={"t1": long_t1, "final_error": lm["final_error"], "settling_time": lm["settling_time"],
                               "q1_deg": float(np.degrees(long[case.key].q[-1, 0])),
                               "max_abs_q1_deg_last_quarter": float(np.degrees(np.abs(
                                   long[case.key].q[3 * samples // 4:, 0]).max())),
                               "final_estimate": lm.get("final_estimate"), "converged": lm["converged"],
                               "verdict": lm["verdict"], "outcome": lm["outcome"], "outcome_text": lm["outcome_text"],
                               "storage_nonincreasing": lm["storage_nonincreasing"],
                               "storage_max_increase": lm["storage_max_increase"]})
        metrics[case.key] = m
    metrics["prop3"]["psi4"] = psi4_monitor(ctrls["prop3"][0], long["prop3"])
    for key in ("prop2", "prop3"):
        metrics[key]["certificate"] = monitor_solution(long[key], ctrls[key][0], plant, series=False)
    # A second start for Prop. 3's certificate: Psi4 < 0 lets H_z rise away from rest (docs/outcomes.md).
    c3, xi3, _ = ctrls["prop3"]
    far = run_case(Case("prop3_far", "", plant, c3, CERT_X0, t1, xi0=xi3), samples=samples // 2 + 1)
    metrics["prop3"]["certificate_far"] = dict(monitor_solution(far, c3, plant, series=False), x0=list(CERT_X0),
                                               t1=t1)
    shown = [(c, sol) for c, sol in main if c.key in ("fixed", "prop3")]
    by_key = {c.key: (c, sol) for c, sol in main}
    deg = 180 / np.pi
    q_e = list(design.q_e)
    figs = {
        "fig6": plot_series([(c.label, sol) for c, sol in shown], "q", os.path.join(out_dir, "fig6_angles.png"),
                            scale=deg, roles=[c.role for c, _ in shown], title="disk-on-disk angles (cf. Fig. 6)",
                            ylabels=["$q_1$ [deg]", "$q_2$ [deg]"], references=q_e, reference_label="$q_e$"),
        "fig7": plot_series([(c.label, sol) for c, sol in shown], "p", os.path.join(out_dir, "fig7_momenta.png"),
                            roles=[c.role for c, _ in shown], title="disk-on-disk momenta (cf. Fig. 7)",
                            ylabels=["$p_1$ [kg m$^2$/s]", "$p_2$ [kg m$^2$/s]"], references=[0.0, 0.0],
                            reference_label="$p = 0$"),
        "fig8": _fig8(shown, theta, os.path.join(out_dir, "fig8_control_estimate.png")),
        "prop2": plot_series([(by_key[k][0].label, by_key[k][1]) for k in ("prop3", "prop2")], "q",
                             os.path.join(out_dir, "prop2_vs_prop3.png"), scale=deg,
                             title="Prop. 2 (no transformation) against Prop. 3", ylabels=["$q_1$ [deg]", "$q_2$ [deg]"],
                             roles=[by_key[k][0].role for k in ("prop3", "prop2")], references=q_e,
                             reference_label="$q_e$", storage="storage [J]: $H_z$ (Prop. 3), $H_d$ (Prop. 2)"),
        "reference": plot_series([(c.label, sol) for c, sol in main if c.key in ("exact", "fixed")], "q",
                                 os.path.join(out_dir, "exact_vs_fixed.png"), scale=deg,
                                 roles=[c.role for c, _ in main if c.key in ("exact", "fixed")],
                                 title=r"IDA-PBC with the exact $\theta$ against the fixed estimate $\theta/2$",
                                 ylabels=["$q_1$ [deg]", "$q_2$ [deg]"], references=q_e, reference_label="$q_e$"),
    }
    progress_step(progress, "disk-on-disk: figures")
    ic_rows = initial_condition_set(design, plant, ctrls, long_t1=long_t1, samples=samples // 2 + 1, quick=quick)
    gain_rows = gain_sensitivity(design, plant, long_t1=long_t1, samples=samples // 2 + 1, quick=quick)
    printed = printed_inertia_variant(t1=t1, long_t1=long_t1, samples=samples // 2 + 1)
    progress_step(progress, "disk-on-disk: initial conditions, gains, printed inertia")
    friction = friction_study(design, quick=quick, samples=samples // 2 + 1)
    figs["friction_margin"] = save_figure(friction.pop("figure"), os.path.join(out_dir, "friction_margin.png"))
    fsol = {k: r.pop("solution") for k, r in friction["runs"].items()}
    figs["friction"] = plot_series([(f"{friction['runs'][k]['controller']}, friction {FRICTION_HIGH:g}", fsol[k])
                                    for k in ("classical", "adaptive")], "q",
                                   os.path.join(out_dir, "prop1_friction.png"), roles=["classical", "adaptive"],
                                   title=f"disk-on-disk with friction {FRICTION_HIGH:g} N m s/rad: classical IDA-PBC "
                                         "and Prop. 1", ylabels=["$q_1$ [rad]", "$q_2$ [rad]"], references=q_e,
                                   reference_label="$q_e$")
    progress_step(progress, "disk-on-disk: friction margin and Prop. 1")
    claims = make_claims(metrics, ic_rows, gain_rows, friction, theta=theta, t1=t1, long_t1=long_t1)
    meta = run_metadata(started, solver=solver_settings(main[0][1], samples=samples),
                        seeds={"note": "deterministic: fixed grid of initial conditions"})
    parameter_checks = [{"name": "theta", "formula": "m2 g (r1 + r2)", "printed": THETA_PRINTED, "value": theta,
                         "matches": bool(round(theta, 4) == THETA_PRINTED),
                         "note": f"g = 9.81 (g = 9.8 gives {0.0216 * 9.8 * 0.225:.5f}); g is not printed in §7"}]
    payload = sanitize({"experiment": "disk-on-disk", "x0": list(X0), "theta": theta, "zeta": theta / 2, "t1": t1,
                        "long_t1": long_t1, "convergence_tol": CONVERGED_TOL, "settling_definition": SETTLING_DEFINITION,
                        "gains": gains_table(design, ctrls), "cases": metrics,
                        "initial_conditions": ic_rows, "gain_sensitivity": gain_rows, "printed_inertia": printed,
                        "friction_study": friction, "parameter_checks": parameter_checks,
                        "claims": [c.__dict__ for c in claims], "constants": design.constant_values(),
                        "figures": {k: os.path.basename(v) for k, v in figs.items()}, "metadata": meta})
    return write_outputs(out_dir, payload, report_markdown)


#: Progress stages of :func:`run`.
STAGES = 5


def initial_condition_set(design, plant, ctrls, *, long_t1: float, samples: int, quick: bool) -> list[dict]:
    q2s = (-0.15, 0.05, 0.15) if quick else (-0.15, -0.05, 0.05, 0.15)
    q1s = (0.0, 0.5)
    rows = []
    for q10 in q1s:
        for q20 in q2s:
            x0 = (q10, q20, 0.0, 0.0)
            for key in ("fixed", "prop3", "prop2"):
                c, xi0, label = ctrls[key]
                sol = run_case(Case(key, label, plant, c, x0, long_t1, xi0=xi0), samples=samples)
                m = case_metrics(sol, design.q_e, design.system.angles,
                                 theta_true=[design.values()["theta"]] if xi0 else None, controller=c, plant=plant)
                i20 = int(np.searchsorted(sol.t, 20.0))
                rows.append({"q1_0": q10, "q2_0": q20, "controller": key, "status": sol.status.label,
                             "q1_deg_at_20s": float(np.degrees(sol.q[i20, 0])),
                             "final_error": m["final_error"], "converged": m["verdict"] == "converged",
                             "verdict": m["verdict"], "settling_time": m["settling_time"],
                             "final_estimate": (m.get("final_estimate") or [None])[0]})
    return rows


def gain_sensitivity(design, plant, *, long_t1: float, samples: int, quick: bool) -> list[dict]:
    rule = damping_matched_psi1_gain(design)
    zeta = design.values()["theta"] / 2
    k1s = (0.0, rule, 10 * rule) if quick else (0.0, 0.1 * rule, rule, 10 * rule)
    rows = []
    for k1 in k1s:
        for psi2 in (0.0, 0.05):
            c = AdaptivePotentialST(design, psi1_gain=k1, psi2_gain=psi2)
            sol = run_case(Case("g", "", plant, c, X0, long_t1, xi0=[zeta]), samples=samples)
            m = case_metrics(sol, design.q_e, design.system.angles, theta_true=[design.values()["theta"]],
                             controller=c, plant=plant)
            mon = psi4_monitor(c, sol)
            rows.append({"psi1_gain": k1, "psi1_gain_over_rule": k1 / rule, "psi2_gain": psi2,
                         "status": sol.status.label, "final_error": m["final_error"],
                         "converged": m["verdict"] == "converged", "verdict": m["verdict"],
                         "settling_time": m["settling_time"], "final_estimate": m["final_estimate"][0],
                         "Hz_nonincreasing": m["storage_nonincreasing"], "Hz_max_increase": m["storage_max_increase"],
                         "psi4_fraction_negative": mon["fraction_negative"],
                         "psi4_fraction_positive": mon["fraction_positive"], "psi4_min": mon["min"],
                         "psi4_max": mon["max"]})
    return rows


def printed_inertia_variant(*, t1: float, long_t1: float, samples: int) -> dict:
    """Key numbers with the literal printed m22 = 2 m2 (r1 + r2) (dimensionally inconsistent)."""
    design = disk_on_disk_design(uncertain_disk_on_disk(inertia="printed"))
    plant = Plant.of(design.system)
    ctrls = controllers(design)
    out: dict[str, Any] = {"verification_passed": design.verify(samples=50).passed}
    for key in ("fixed", "prop3"):
        c, xi0, label = ctrls[key]
        sol = run_case(Case(key, label, plant, c, X0, long_t1, xi0=xi0), samples=samples)
        i20, it1 = int(np.searchsorted(sol.t, 20.0)), int(np.searchsorted(sol.t, t1))
        out[key] = {"q1_deg_at_20s": float(np.degrees(sol.q[i20, 0])), "q1_deg_at_t1": float(np.degrees(sol.q[it1, 0])),
                    "final_error": float(case_metrics(sol, design.q_e, design.system.angles)["final_error"]),
                    "final_estimate": float(sol.xi[-1, 0]) if sol.xi.shape[1] else None, "status": sol.status.label}
    return out


def _fmt(x) -> str:
    return "n/a" if x is None else f"{x:.3g}"


def make_claims(metrics, ic_rows, gain_rows, friction, *, theta, t1, long_t1) -> list[Claim]:
    """The claims of §7.2 and Props. 1-3 on the disk-on-disk; asymptotic claims are judged on
    the ``long_t1`` runs by their outcome verdict (tolerance :data:`CONVERGED_TOL`)."""
    fx, p3, p2, ex = metrics["fixed"], metrics["prop3"], metrics["prop2"], metrics["exact"]
    fxl, p3l, p2l = fx["long_horizon"], p3["long_horizon"], p2["long_horizon"]
    claims = []
    crit = friction["critical"]
    claims.append(Claim(
        "Friction can destabilise classical IDA-PBC (the paper's motivation)", "§1",
        (f"critical friction r = {crit:.5g} N m s/rad"
         + (f" ({friction['crossing']['kind']} at {friction['crossing']['eigenvalue'][1]:+.4g}i)"
            if friction.get("crossing") else "") if crit is not None else
         f"no loss of stability for r in [{friction['range'][0]:g}, {friction['range'][1]:g}]"),
        "reproduced" if crit is not None else "not reproduced",
        "linearisation of classical IDA-PBC at (q_e, 0) with matched friction on the actuated disk "
        "(idapbc.analysis.robustness): the friction term of dHd/dt is not sign-definite because Md != M",
        id="disk.friction-destabilises", short="friction can destabilise IDA-PBC"))
    cl, ad = friction["runs"]["classical"], friction["runs"]["adaptive"]
    recovered = cl["verdict"] == "diverging" and ad["verdict"] in ("converged", "not_settled")
    need = ad.get("horizon_needed")
    claims.append(Claim(
        f"Prop. 1 (adaptive friction compensation) keeps the loop stable above the critical friction "
        f"(friction {friction['friction']:g})", "Prop. 1 (not shown in the paper for this system)",
        f"classical IDA-PBC, {cl['t1']:g} s: {cl['verdict']}; adaptive, {ad['t1']:g} s: {ad['verdict']}"
        + (f" (within tol from t = {ad['time_to_converge']:.4g} s)" if ad["verdict"] == "converged" else "")
        + (f" (slowest time constant {ad['slowest_time_constant']:.3g} s, horizon needed about {need:.3g} s)"
           if ad["verdict"] == "not_settled" and need is not None else "")
        + f"; r_hat = {ad['final_estimate']:.4g}",
        "reproduced" if recovered and ad["verdict"] == "converged" else "partly" if recovered else "not reproduced",
        "at rest the loop is classical IDA-PBC with friction r - r_hat, so it is stable once r_hat has covered the "
        "excess over the margin; the decay near the end is slow (lightly damped mode)", id="disk.prop1.friction",
        short="Prop. 1 above the critical friction", horizon=ad["t1"], outcome=ad["verdict"]))
    steady = fxl["verdict"] == "settled_elsewhere"
    claims.append(Claim(
        "Without adaptation the uncertainty in V(q) gives a relatively large steady-state error in q1 (~10 deg)",
        "§7.2, Fig. 6",
        f"q1 = {fx['q1_deg_at_20s']:.1f} deg at 20 s, {fx['q1_deg_at_t1']:.2f} deg at {t1:g} s; {long_t1:g} s run: "
        f"{fxl['verdict']}, q1 = {fxl['q1_deg']:.1e} deg; with the exact theta: {ex['q1_deg_at_20s']:.1f} deg at 20 s",
        "reproduced" if steady else "not reproduced",
        "the offset is a slow transient, not a steady state: with p = 0 the only equilibrium of the closed loop "
        "is q = 0 whatever the believed theta (F(0) = 0), and the same slow q1 mode (kp = 1e-5) appears with the "
        "exact theta, so it is not caused by the uncertainty", id="disk.fixed.steady-state-error",
        short="no adaptation: ~10 deg steady-state error", horizon=long_t1, outcome=fxl["verdict"]))
    ts_fx, ts_p3 = fxl["settling_time"], p3l["settling_time"]
    faster = (ts_p3 or np.inf) < 0.7 * (ts_fx or np.inf)
    claims.append(Claim(
        "Without adaptation the transients are poor; with adaptation the performance is excellent",
        "§7.2, Figs. 6-7",
        f"settling time ({long_t1:g} s runs, band 2% of the initial error): {settling_text(ts_fx, long_t1)} s fixed "
        f"estimate, {settling_text(ts_p3, long_t1)} s Prop. 3; max |q1| {fx['max_abs_q1_deg']:.0f} vs "
        f"{p3['max_abs_q1_deg']:.0f} deg",
        "reproduced" if faster else "not reproduced",
        "Prop. 3 with these gains behaves like IDA-PBC: the q1 mode set by kp dominates both",
        id="disk.prop3.transients", short="adaptation improves transients", horizon=long_t1))
    conv = sum(r["verdict"] == "converged" for r in ic_rows if r["controller"] == "prop3")
    n3 = sum(1 for r in ic_rows if r["controller"] == "prop3")
    claims.append(Claim(
        "With the adaptation law (Prop. 3) the trajectories converge to the desired states",
        "§7.2, Figs. 6-7",
        f"{long_t1:g} s run: {p3l['verdict']}, |q - q_e| = {p3l['final_error']:.2g}; converged from {conv}/{n3} "
        "initial conditions of the grid",
        "reproduced" if p3l["verdict"] == "converged" and conv == n3 else
        "partly" if p3l["verdict"] == "converged" else "not reproduced",
        "(q, p) converge; so do they without adaptation", id="disk.prop3.states-converge",
        short="Prop. 3: states converge", horizon=long_t1, outcome=p3l["verdict"]))
    est = p3l["final_estimate"][0]
    ests = [r["final_estimate"] for r in gain_rows] + [r["final_estimate"] for r in ic_rows
                                                       if r["controller"] == "prop3"]
    close = abs(est - theta) <= 0.1 * theta
    claims.append(Claim(
        f"The estimate theta_hat converges to the true theta = {THETA_PRINTED}",
        "§7.2, Fig. 8",
        f"theta_hat({long_t1:g} s) = {est:.4g} (true {theta:.4g}); over the gain and initial-condition sets it "
        f"settles between {min(ests):.3g} and {max(ests):.3g}",
        "reproduced" if close else "not reproduced",
        "(q_e, 0, theta_hat) is an equilibrium for every theta_hat (F(q_e) = 0, so theta is not identifiable at rest): "
        "the estimate stops where the transient leaves it", id="disk.prop3.estimate-converges",
        short="theta_hat converges to theta", horizon=long_t1))
    qp = p3l["verdict"] == "converged"
    claims.append(Claim(
        "Prop. 3: (q_e, 0, theta) is an asymptotically stable equilibrium of the adaptive closed loop",
        "Prop. 3",
        f"{long_t1:g} s run: (q, p) {p3l['verdict']}; theta_hat = {est:.4g} (true {theta:.4g}); "
        f"certificate: {p3['certificate']['message']}",
        "reproduced" if qp and close else "partly" if qp else "not reproduced",
        "attractivity holds for (q, p) but not for theta_hat (a line of equilibria); the stability argument needs "
        "Psi4 > 0, which fails near the equilibrium", id="disk.prop3.asymptotic-stability",
        short="Prop. 3: (q_e, 0, theta) asymptotically stable", horizon=long_t1, outcome=p3l["verdict"]))
    claims.append(Claim(
        "Prop. 2 (no state transformation) guarantees stability only, not asymptotic stability",
        "§5.1",
        f"{long_t1:g} s run: {p2l['verdict']}; Hd non-increasing {p2l['storage_nonincreasing']}; |q1| still up to "
        f"{p2l['max_abs_q1_deg_last_quarter']:.0f} deg in the last quarter",
        "reproduced" if p2l["verdict"] != "converged" and p2l["storage_nonincreasing"] else "partly",
        "a sustained oscillation on which the damping output G^T Md^-1 p vanishes: detectability fails",
        id="disk.prop2.stable-not-asymptotic", short="Prop. 2: stable, not asymptotically stable",
        horizon=long_t1, outcome=p2l["verdict"]))
    for key, prop in (("prop2", "Prop. 2"), ("prop3", "Prop. 3")):
        cert = metrics[key]["certificate"]
        far = metrics[key].get("certificate_far")
        holds = bool(cert["certificate_holds"]) and (far is None or bool(far["certificate_holds"]))
        claims.append(Claim(
            f"{prop}: the storage does not increase along the adaptive closed loop (its certificate)",
            f"{prop}, {cert.get('equation') or ''}",
            f"monitor on the {long_t1:g} s run from x0: {cert['message']}; measured vs claimed dH/dt mismatch "
            f"{cert['claim_mismatch']:.2g}; smallest eigenvalue of sym(R) {cert['R_sym_min_eigenvalue']:.3g}"
            + ("" if far is None else
               f"; from q0 = (pi/4, -pi/4), {far['t1']:g} s: {far['message']}"),
            "reproduced" if holds else "not reproduced",
            "measured dH/dt from the actual closed-loop field (idapbc.analysis.monitor)"
            + ("; Prop. 3's z3 block Gamma Psi4 Gamma is indefinite" if key == "prop3" else ""),
            id=f"disk.{key}.certificate", short=f"{prop} certificate dH/dt <= 0", horizon=long_t1))
    mon = p3["psi4"]
    best = max(r["psi4_fraction_positive"] for r in gain_rows)
    achieved = mon["fraction_negative"] == 0.0 or best == 1.0  # Psi4 > 0 along a whole run, by some gain of the set
    rest = mon.get("at_rest")
    claims.append(Claim(
        "Psi1, Psi2 can be chosen such that Psi4 > 0 (condition of Prop. 3)",
        "Prop. 3, eq. 48",
        f"Psi4 < 0 on {100 * mon['fraction_negative']:.1f}% of the trajectory (min {mon['min']:.3g}, max "
        f"{mon['max']:.3g}); at rest Psi4(q_e, 0) = {'n/a' if rest is None else f'{rest:.3g}'} "
        f"(= -Xi2^2 kv (G^T Md^-1 G)^2, <= 0 for every gain); largest fraction of a run with Psi4 > 0 over the "
        f"gain set {best:.2f}",
        "reproduced" if achieved else "not reproduced",
        ("a gain of the set keeps Psi4 > 0 along its whole run" if achieved else
         "Psi4 depends on the state and cannot be positive near the equilibrium; dH_z/dt <= 0 is not guaranteed "
         "(measured H_z increases are listed in the gain table)"), id="disk.prop3.psi4-positive",
        short="Psi4 > 0 achievable", horizon=long_t1))
    return claims


def report_markdown(payload: dict) -> str:
    cases = payload["cases"]
    lines = ["# Disk-on-disk with an uncertain potential (§7.2, Figs. 6-8)", "",
             f"Scenario: x0 = {tuple(payload['x0'])}, true theta = {payload['theta']:.5f}, fixed estimate zeta = "
             f"theta/2 = {payload['zeta']:.5f} for the non-adaptive controller and theta_hat(0) = zeta for the adaptive "
             f"ones; t1 = {payload['t1']:g} s (figures) and {cases['fixed']['long_horizon']['t1']:g} s (steady state). "
             f"Model: m22 = 2 m2 (r1 + r2)^2 (see paper notes). Solver: {solver_prose(payload['metadata']['solver'])}.",
             "",
             "Design constants derived by the library: "
             + ", ".join(f"{k} = {v:.6g}" for k, v in payload["constants"].items()), "",
             "![angles](fig6_angles.png)", "", "![momenta](fig7_momenta.png)", "",
             "![control and estimate](fig8_control_estimate.png)", "",
             "![reference](exact_vs_fixed.png)", "", "![Prop. 2](prop2_vs_prop3.png)", "", "## Gains", "",
             "Values as the controllers ran; \"-\" marks a gain whose unit we have not derived.", ""]
    lines.append(md_table(["controller", "gain", "symbol", "value", "unit"],
                          [[g["controller"], f"`{g['name']}`", g["symbol"], g["value"], g["unit"]]
                           for g in payload["gains"]]))
    pc = payload["parameter_checks"]
    lines += ["", "Parameter values (not claims, left out of the tally): " + "; ".join(
        f"{c['name']} = {c['formula']} = {c['value']:.5f} (printed {c['printed']}: "
        f"{'matches' if c['matches'] else 'differs'}; {c['note']})" for c in pc), "", "## Metrics", "",
        f"Converged: final |q - q_e| (angles modulo 2 pi) and |p| both at most {payload['convergence_tol']:g} (the "
        "library's `CONVERGENCE_TOL`) and the storage settled; every run's verdict is the outcome of `idapbc.analysis.outcome`. "
        f"Asymptotic claims are judged on the {payload['long_t1']:g} s runs; the figures show the first "
        f"{payload['t1']:g} s. The {payload['settling_definition']}.", ""]
    T, TL = payload["t1"], payload["long_t1"]
    rows = []
    for _key, m in cases.items():
        lh = m["long_horizon"]
        rows.append([m["label"], m["status"], m["verdict"], m["q1_deg_at_20s"], m["q1_deg_at_t1"], m["final_error"],
                     settling_text(m["settling_time"], T), lh["verdict"], lh["final_error"],
                     settling_text(lh["settling_time"], TL), m["control_energy"], m["max_abs_u"],
                     (m.get("final_estimate") or ["-"])[0], (lh.get("final_estimate") or ["-"])[0], m["storage_name"],
                     "yes" if lh["storage_nonincreasing"] else f"no (+{lh['storage_max_increase']:.2g})"])
    lines.append(md_table(["case", "solver status", f"verdict ({T:g} s)", "q1 at 20 s [deg]", f"q1 at {T:g} s [deg]",
                           f"|q - q_e| at {T:g} s [rad]", f"settling time ({T:g} s run) [s]", f"verdict ({TL:g} s)",
                           f"|q - q_e| at {TL:g} s [rad]", f"settling time ({TL:g} s run) [s]",
                           "int u^2 dt [N^2 m^2 s]", "max |u| [N m]", f"theta_hat({T:g} s) [J]",
                           f"theta_hat({TL:g} s) [J]", "storage", f"storage non-increasing ({TL:g} s)"], rows))
    fs = payload["friction_study"]
    cl, ad = fs["runs"]["classical"], fs["runs"]["adaptive"]
    lines += ["", "## Friction: the margin of classical IDA-PBC and Prop. 1 above it", "",
              f"Matched friction r on the actuated disk, r in [{fs['range'][0]:g}, {fs['range'][1]:g}] N m s/rad "
              f"({fs['points']} scan points and bisection, `idapbc.analysis.robustness`): "
              + (f"classical IDA-PBC loses stability at r = **{fs['critical']:.6g}**." if fs["critical"] is not None
                 else "no loss of stability."), "",
              "![friction margin](friction_margin.png)", "",
              f"At r = {fs['friction']:g} (above the margin), from x0, with the outcome verdict of each run:", ""]
    lines.append(md_table(["controller", "horizon [s]", "verdict", "outcome", "final r_hat", "certificate monitor"],
                          [[r["controller"], r["t1"], f"**{r['verdict']}**", r["outcome_text"],
                            r["final_estimate"] if r["final_estimate"] is not None else "-", r["certificate"]]
                           for r in (cl, ad)]))
    lines += ["", "The adaptive run's horizon is "
              + ("the quick report's (100 s)" if ad["t1"] <= 100 else f"{ad['t1']:g} s (full report)")
              + "; its verdict says whether that horizon suffices (not_settled comes with the horizon the slowest "
              "mode needs).", "", "![Prop. 1 with friction](prop1_friction.png)", "",
              "## Certificate monitor (Props. 2 and 3)", ""]
    lines.append(md_table(["controller", "certificate holds", "message", "max measured dH/dt", "max claimed dH/dt",
                           "relative mismatch", "min eig sym(R)"],
                          [[cases[k]["label"], cases[k]["certificate"]["certificate_holds"],
                            cases[k]["certificate"]["message"], cases[k]["certificate"]["dHdt_measured_max"],
                            cases[k]["certificate"]["dHdt_claimed_max"], cases[k]["certificate"]["claim_mismatch"],
                            cases[k]["certificate"]["R_sym_min_eigenvalue"]] for k in ("prop2", "prop3")]
                          + [[cases["prop3"]["label"] + " from q0 = (pi/4, -pi/4)", far["certificate_holds"],
                              far["message"], far["dHdt_measured_max"], far["dHdt_claimed_max"], far["claim_mismatch"],
                              far["R_sym_min_eigenvalue"]] for far in [cases["prop3"]["certificate_far"]]]))
    mon = cases["prop3"]["psi4"]
    lines += ["", f"Prop. 3 condition Psi4 > 0 along the long run: negative on {100 * mon['fraction_negative']:.1f}% "
              f"of the samples, first at t = {mon['first_negative_t']}, min {mon['min']:.4g}, at the end "
              f"{mon['at_end']:.3g}.", "", "## Claims", "", claims_table(payload["claims"]), "",
              "## Initial conditions", "", "The verdicts do not hinge on the chosen initial condition:", ""]
    lines.append(md_table(["q1(0) [rad]", "q2(0) [rad]", "controller", "status", "q1 at 20 s [deg]",
                           f"final error ({TL:g} s) [rad]", "verdict", "settling time [s]", "final theta_hat [J]"],
                          [[r["q1_0"], r["q2_0"], r["controller"], r["status"], r["q1_deg_at_20s"], r["final_error"],
                            r["verdict"], settling_text(r["settling_time"], TL), r["final_estimate"]]
                           for r in payload["initial_conditions"]]))
    lines += ["", "## Prop. 3 gains", "",
              "K1 of Psi1 = G K1 G^T M^-1 relative to the damping-matched value, and Xi2 of Psi2 = G Xi2:", ""]
    lines.append(md_table(["K1 / rule", "Xi2", "status", "final error [rad]", "verdict", "settling time [s]",
                           "final theta_hat", "H_z non-increasing", "max H_z increase", "Psi4 < 0 (fraction)",
                           "Psi4 > 0 (fraction)", "min Psi4", "max Psi4"],
                          [[r["psi1_gain_over_rule"], r["psi2_gain"], r["status"], r["final_error"], r["verdict"],
                            settling_text(r["settling_time"], TL), r["final_estimate"], r["Hz_nonincreasing"], r["Hz_max_increase"],
                            r["psi4_fraction_negative"], r["psi4_fraction_positive"], r["psi4_min"], r["psi4_max"]]
                           for r in payload["gain_sensitivity"]]))
    pr = payload["printed_inertia"]
    lines += ["", "## With the literal printed m22 = 2 m2 (r1 + r2)", "",
              f"design verification passed: {pr['verification_passed']}; fixed estimate: q1 = "
              f"{pr['fixed']['q1_deg_at_20s']:.1f} deg at 20 s, final error {pr['fixed']['final_error']:.2g}; Prop. 3: "
              f"q1 = {pr['prop3']['q1_deg_at_20s']:.1f} deg at 20 s, final theta_hat {pr['prop3']['final_estimate']:.4g}.",
              ""]
    meta = payload["metadata"]
    lines += ["## Run", "", f"wall time {meta['wall_time_s']} s; JAX backend {meta['jax_backend']}; "
              + ", ".join(f"{k} {v}" for k, v in meta["versions"].items()), ""]
    return "\n".join(lines)
