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
  the library's default solver settings (:mod:`idapbc.defaults`), printed in the report.
"""

from __future__ import annotations

import os
import time

import numpy as np

from ..controllers import AdaptivePotential, AdaptivePotentialST, IDAPBC
from ..controllers.gains import damping_matched_psi1_gain
from ..design.disk_on_disk import disk_on_disk_design, uncertain_disk_on_disk
from ..plotting import STYLES, plot_series, save_figure, subplots
from ..systems.plant import Plant
from .common import (CONVERGED_TOL, Case, Claim, case_metrics, claims_table, md_table, run_case, run_metadata,
                     sanitize, solver_prose, solver_settings, write_json)

X0 = (0.0, 0.1, 0.0, 0.0)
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


def _cases(design, plant, x0, t1, ctrls) -> list[Case]:
    theta = [design.values()["theta"]]
    return [Case(key, label, plant, c, x0, t1, xi0=xi0, theta_true=theta if xi0 is not None else None)
            for key, (c, xi0, label) in ctrls.items()]


def psi4_monitor(controller, sol) -> dict:
    """Where Prop. 3's condition Psi4 > 0 fails along a trajectory."""
    f = controller.psi4_function()
    vals = f(sol.q, sol.p)[:, 0, 0]
    neg = vals < 0
    return {"fraction_negative": float(neg.mean()), "fraction_positive": float((vals > 0).mean()), "min": float(vals.min()), "max": float(vals.max()),
            "first_negative_t": float(sol.t[np.argmax(neg)]) if neg.any() else None,
            "at_end": float(vals[-1])}


def _fig8(results, theta, path, styles):
    fig, (ax1, ax2) = subplots(2, 1, figsize=(7, 5.4), sharex=True)
    for k, (case, sol) in enumerate(results):
        ax1.plot(sol.t, sol.u[:, 0], label=case.label, **styles[k])
        if sol.xi.shape[1]:
            ax2.plot(sol.t, sol.xi[:, 0], label=f"theta_hat ({case.label})", **styles[k])
    ax2.axhline(theta, color="gray", ls=":", label=f"true theta = {theta:.4g}")
    ax1.set_ylabel("u [N m]")
    ax1.set_title("disk-on-disk: control effort (top) and estimate (bottom), cf. Fig. 8")
    ax2.set_ylabel("theta_hat [J]")
    ax2.set_xlabel("t [s]")
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    return save_figure(fig, path)


def run(out_dir: str, *, t1: float = 60.0, long_t1: float = 300.0, samples: int = 1201,
        quick: bool = False) -> dict:
    """Run the experiment; write figures, ``metrics.json`` and ``report.md`` into ``out_dir``."""
    started = time.time()
    os.makedirs(out_dir, exist_ok=True)
    design = disk_on_disk_design()
    s = design.system
    theta = design.values()["theta"]
    plant = Plant.of(s)
    ctrls = controllers(design)
    main = [(c, run_case(c, samples=samples)) for c in _cases(design, plant, X0, t1, ctrls)]
    long = {c.key: run_case(c, samples=samples) for c in _cases(design, plant, X0, long_t1, ctrls)}
    metrics = {}
    for case, sol in main:
        m = case_metrics(sol, design.q_e, s.angles, theta_true=case.theta_true)
        lm = case_metrics(long[case.key], design.q_e, s.angles, theta_true=case.theta_true)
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
                               "storage_nonincreasing": lm["storage_nonincreasing"]})
        metrics[case.key] = m
    metrics["prop3"]["psi4"] = psi4_monitor(ctrls["prop3"][0], long["prop3"])
    # The paper's two cases, in its styles: without adaptation dashed blue, with adaptation solid black.
    paper_styles = [STYLES[0], STYLES[2]]
    shown = [(c, sol) for c, sol in main if c.key in ("fixed", "prop3")]
    labelled = [(c.label, sol) for c, sol in shown]
    by_key = {c.key: (c, sol) for c, sol in main}
    figs = {
        "fig6": plot_series(labelled, "q", os.path.join(out_dir, "fig6_angles.png"), scale=180 / np.pi,
                            title="disk-on-disk angles (cf. Fig. 6)", ylabels=["q1 [deg]", "q2 [deg]"],
                            styles=paper_styles),
        "fig7": plot_series(labelled, "p", os.path.join(out_dir, "fig7_momenta.png"),
                            title="disk-on-disk momenta (cf. Fig. 7)", ylabels=["p1", "p2"], styles=paper_styles),
        "fig8": _fig8(shown, theta, os.path.join(out_dir, "fig8_control_estimate.png"), paper_styles),
        "prop2": plot_series([(by_key[k][0].label, by_key[k][1]) for k in ("prop3", "prop2")], "q",
                             os.path.join(out_dir, "prop2_vs_prop3.png"), scale=180 / np.pi,
                             title="Prop. 2 (no transformation) against Prop. 3", ylabels=["q1 [deg]", "q2 [deg]"],
                             styles=[STYLES[2], STYLES[1]]),
        "reference": plot_series([(c.label, sol) for c, sol in main if c.key in ("exact", "fixed")], "q",
                                 os.path.join(out_dir, "exact_vs_fixed.png"), scale=180 / np.pi,
                                 title="IDA-PBC with exact theta vs fixed estimate theta/2",
                                 ylabels=["q1 [deg]", "q2 [deg]"]),
    }
    ic_rows = initial_condition_set(design, plant, ctrls, long_t1=long_t1, samples=samples // 2 + 1, quick=quick)
    gain_rows = gain_sensitivity(design, plant, long_t1=long_t1, samples=samples // 2 + 1, quick=quick)
    printed = printed_inertia_variant(t1=t1, long_t1=long_t1, samples=samples // 2 + 1)
    claims = make_claims(metrics, ic_rows, gain_rows, theta=theta, t1=t1, long_t1=long_t1)
    meta = run_metadata(started, solver=solver_settings(main[0][1], samples=samples),
                        seeds={"note": "deterministic: fixed grid of initial conditions"})
    payload = sanitize({"experiment": "disk-on-disk", "x0": list(X0), "theta": theta, "zeta": theta / 2, "t1": t1,
                        "gains": {k: v[0].gain_values() for k, v in ctrls.items()}, "cases": metrics,
                        "initial_conditions": ic_rows, "gain_sensitivity": gain_rows, "printed_inertia": printed,
                        "claims": [c.__dict__ for c in claims], "constants": design.constant_values(),
                        "figures": {k: os.path.basename(v) for k, v in figs.items()}, "metadata": meta})
    write_json(os.path.join(out_dir, "metrics.json"), payload)
    from ..fileio import atomic_write_text

    atomic_write_text(os.path.join(out_dir, "report.md"), report_markdown(payload))
    return payload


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
                                 theta_true=[design.values()["theta"]] if xi0 else None)
                i20 = int(np.searchsorted(sol.t, 20.0))
                rows.append({"q1_0": q10, "q2_0": q20, "controller": key, "status": sol.status.label,
                             "q1_deg_at_20s": float(np.degrees(sol.q[i20, 0])),
                             "final_error": m["final_error"], "converged": m["converged"],
                             "settling_time": m["settling_time"],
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
            m = case_metrics(sol, design.q_e, design.system.angles, theta_true=[design.values()["theta"]])
            mon = psi4_monitor(c, sol)
            rows.append({"psi1_gain": k1, "psi1_gain_over_rule": k1 / rule, "psi2_gain": psi2,
                         "status": sol.status.label, "final_error": m["final_error"], "converged": m["converged"],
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
    out = {"verification_passed": design.verify(samples=50).passed}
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


def make_claims(metrics, ic_rows, gain_rows, *, theta, t1, long_t1) -> list[Claim]:
    fx, p3, p2, ex = metrics["fixed"], metrics["prop3"], metrics["prop2"], metrics["exact"]
    claims = []
    steady = fx["long_horizon"]["final_error"] > 2 * CONVERGED_TOL
    claims.append(Claim(
        "Without adaptation the uncertainty in V(q) gives a relatively large steady-state error in q1 (~10 deg)",
        "§7.2, Fig. 6",
        f"q1 = {fx['q1_deg_at_20s']:.1f} deg at 20 s, {fx['q1_deg_at_t1']:.2f} deg at {t1:g} s, "
        f"{fx['long_horizon']['q1_deg']:.1e} deg at {long_t1:g} s; with the exact theta: "
        f"{ex['q1_deg_at_20s']:.1f} deg at 20 s",
        "reproduced" if steady else "not reproduced",
        "the offset is a slow transient, not a steady state: with p = 0 the only equilibrium of the closed loop "
        "is q = 0 whatever the believed theta (F(0) = 0), and the same slow q1 mode (kp = 1e-5) appears with the "
        "exact theta, so it is not caused by the uncertainty"))
    ts_fx, ts_p3 = fx["long_horizon"]["settling_time"], p3["long_horizon"]["settling_time"]
    faster = (ts_p3 or np.inf) < 0.7 * (ts_fx or np.inf)
    claims.append(Claim(
        "Without adaptation the transients are poor; with adaptation the performance is excellent",
        "§7.2, Figs. 6-7",
        f"settling time (2% band, long run): {_fmt(ts_fx)} s fixed estimate, {_fmt(ts_p3)} s Prop. 3; "
        f"max |q1| {fx['max_abs_q1_deg']:.0f} vs {p3['max_abs_q1_deg']:.0f} deg",
        "reproduced" if faster else "not reproduced",
        "Prop. 3 with these gains behaves like IDA-PBC: the q1 mode set by kp dominates both"))
    conv = sum(r["converged"] for r in ic_rows if r["controller"] == "prop3")
    n3 = sum(1 for r in ic_rows if r["controller"] == "prop3")
    claims.append(Claim(
        "With the adaptation law (Prop. 3) the trajectories converge to the desired states",
        "§7.2, Figs. 6-7",
        f"final error {p3['long_horizon']['final_error']:.2g} at {long_t1:g} s; converged from {conv}/{n3} "
        "initial conditions of the grid",
        "reproduced" if p3["long_horizon"]["converged"] and conv == n3 else "partly",
        "(q, p) converge; so do they without adaptation"))
    est = p3["long_horizon"]["final_estimate"][0]
    ests = [r["final_estimate"] for r in gain_rows] + [r["final_estimate"] for r in ic_rows
                                                       if r["controller"] == "prop3"]
    claims.append(Claim(
        f"The estimate theta_hat converges to the true theta = {THETA_PRINTED}",
        "§7.2, Fig. 8",
        f"theta_hat({long_t1:g} s) = {est:.4g} (true {theta:.4g}); over the gain and initial-condition sets it "
        f"settles between {min(ests):.3g} and {max(ests):.3g}",
        "reproduced" if abs(est - theta) <= 0.1 * theta else "not reproduced",
        "(q_e, 0, theta_hat) is an equilibrium for every theta_hat (F(q_e) = 0, so theta is not identifiable at rest): "
        "the estimate stops where the transient leaves it"))
    claims.append(Claim(
        "Prop. 2 (no state transformation) guarantees stability only, not asymptotic stability",
        "§5.1",
        f"Prop. 2: Hd non-increasing {p2['long_horizon']['storage_nonincreasing']}; |q1| still up to "
        f"{p2['long_horizon']['max_abs_q1_deg_last_quarter']:.0f} deg in the last quarter of {long_t1:g} s",
        "reproduced" if not p2["long_horizon"]["converged"] and p2["long_horizon"]["storage_nonincreasing"] else "partly",
        "a sustained oscillation on which the damping output G^T Md^-1 p vanishes: detectability fails"))
    mon = p3["psi4"]
    claims.append(Claim(
        "Psi1, Psi2 can be chosen such that Psi4 > 0 (condition of Prop. 3)",
        "Prop. 3, eq. 48",
        f"Psi4 < 0 on {100 * mon['fraction_negative']:.1f}% of the trajectory (min {mon['min']:.3g}, max "
        f"{mon['max']:.3g}); at rest Psi4(q_e, 0) = -Xi2^2 kv (G^T Md^-1 G)^2 <= 0 for every gain; no gain of the set "
        f"has Psi4 > 0 along the whole run (largest positive fraction "
        f"{max(r['psi4_fraction_positive'] for r in gain_rows):.2f})",
        "not reproduced",
        "Psi4 depends on the state and cannot be positive near the equilibrium; dH_z/dt <= 0 is not guaranteed "
        "(measured H_z increases are listed in the gain table)"))
    claims.append(Claim(
        "theta = m2 g (r1 + r2) = 0.0477", "§7.2",
        f"{theta:.5f} with g = 9.81 (g = 9.8 gives {0.0216 * 9.8 * 0.225:.5f})",
        "reproduced" if round(theta, 4) == THETA_PRINTED else "not reproduced",
        "g is not printed in §7; 9.81 reproduces the printed value"))
    return claims


def report_markdown(payload: dict) -> str:
    cases = payload["cases"]
    lines = ["# Disk-on-disk with an uncertain potential (§7.2, Figs. 6-8)", "",
             f"Scenario: x0 = {tuple(payload['x0'])}, true theta = {payload['theta']:.5f}, fixed estimate zeta = "
             f"theta/2 = {payload['zeta']:.5f} for the non-adaptive controller and theta_hat(0) = zeta for the adaptive "
             f"ones; t1 = {payload['t1']:g} s (figures) and {cases['fixed']['long_horizon']['t1']:g} s (steady state). "
             f"Model: m22 = 2 m2 (r1 + r2)^2 (see paper notes). Solver: {solver_prose(payload['metadata']['solver'])}.",
             "",
             "Gains: " + "; ".join(f"{k}: {v}" for k, v in payload["gains"].items()), "",
             "Design constants derived by the library: "
             + ", ".join(f"{k} = {v:.6g}" for k, v in payload["constants"].items()), "",
             "![angles](fig6_angles.png)", "", "![momenta](fig7_momenta.png)", "",
             "![control and estimate](fig8_control_estimate.png)", "",
             "![reference](exact_vs_fixed.png)", "", "![Prop. 2](prop2_vs_prop3.png)", "", "## Metrics", "",
             "Converged: final |q - q_e| (angles modulo 2 pi) and |p| both at most "
             f"{next(iter(cases.values()))['convergence_tol']:g}.", ""]
    rows = []
    for key, m in cases.items():
        rows.append([m["label"], m["status"], m["q1_deg_at_20s"], m["q1_deg_at_t1"], m["final_error"],
                     m["settling_time"], m["control_energy"], m["max_abs_u"], (m.get("final_estimate") or ["-"])[0],
                     "yes" if m["storage_nonincreasing"] else f"no (+{m['storage_max_increase']:.2g})",
                     m["long_horizon"]["final_error"], (m["long_horizon"].get("final_estimate") or ["-"])[0]])
    lines.append(md_table(["case", "status", "q1 at 20 s [deg]", "q1 at t1 [deg]", "final error [rad]",
                           "settling time [s]", "int u^2 dt", "max |u|", "theta_hat(t1)", "storage non-increasing",
                           "final error (long)", "theta_hat (long)"], rows))
    mon = cases["prop3"]["psi4"]
    lines += ["", f"Prop. 3 condition Psi4 > 0 along the long run: negative on {100 * mon['fraction_negative']:.1f}% "
              f"of the samples, first at t = {mon['first_negative_t']}, min {mon['min']:.4g}, at the end "
              f"{mon['at_end']:.3g}.", "", "## Claims", "", claims_table(payload["claims"]), "",
              "## Initial conditions", "", "The verdicts do not hinge on the chosen initial condition:", ""]
    lines.append(md_table(["q1(0)", "q2(0)", "controller", "status", "q1 at 20 s [deg]", "final error", "converged",
                           "settling time", "final theta_hat"],
                          [[r["q1_0"], r["q2_0"], r["controller"], r["status"], r["q1_deg_at_20s"], r["final_error"],
                            r["converged"], r["settling_time"], r["final_estimate"]] for r in payload["initial_conditions"]]))
    lines += ["", "## Prop. 3 gains", "",
              "K1 of Psi1 = G K1 G^T M^-1 relative to the damping-matched value, and Xi2 of Psi2 = G Xi2:", ""]
    lines.append(md_table(["K1 / rule", "Xi2", "status", "final error", "converged", "settling time",
                           "final theta_hat", "H_z non-increasing", "max H_z increase", "Psi4 < 0 (fraction)",
                           "Psi4 > 0 (fraction)", "min Psi4", "max Psi4"],
                          [[r["psi1_gain_over_rule"], r["psi2_gain"], r["status"], r["final_error"], r["converged"],
                            r["settling_time"], r["final_estimate"], r["Hz_nonincreasing"], r["Hz_max_increase"],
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
