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

The scenario, the controllers and the side studies (friction margin, initial conditions, Prop. 3
gains, the printed inertia) are in :mod:`idapbc.experiments.disk_on_disk_runs`, the claims in
:mod:`idapbc.experiments.disk_on_disk_claims`; this module runs the experiment (:func:`run`), draws
its figures and writes the report (:func:`report_markdown`).
"""

from __future__ import annotations

import os
import time

import numpy as np

from idapbc.analysis.plotting import plot_series, reference_line, save_figure, style, subplots
from idapbc.design.disk_on_disk import disk_on_disk_design
from idapbc.experiments.common import (
    CONVERGED_TOL,
    SETTLING_DEFINITION,
    Case,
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
from idapbc.experiments.disk_on_disk_claims import make_claims
from idapbc.experiments.disk_on_disk_runs import (
    CERT_X0,
    FRICTION_HIGH,
    THETA_PRINTED,
    X0,
    _cases,
    controllers,
    friction_study,
    gain_sensitivity,
    gains_table,
    initial_condition_set,
    printed_inertia_variant,
    psi4_monitor,
)
from idapbc.model.systems.plant import Plant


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
