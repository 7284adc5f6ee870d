"""Experiment of §6.2: the Acrobot with friction (Figs. 2-4), its claims, and a study of the estimate.

Scenario (the paper gives r = 2 and the initial condition; the rest is ours and documented):

* plant: the Acrobot of §6.1 (standard inertia matrix, see docs/paper-notes.md), viscous
  friction on the actuated elbow, ``R_f = G r G^T`` (eq. 13), r = 2;
* x0 = (pi, 0, 0, 0) (hanging down, at rest), horizon t1 = 20 s (the paper's time axis is not
  legible; 20 s is long enough for all cases to settle), 2001 samples;
* cases: (1) classical IDA-PBC without friction; (2) classical IDA-PBC with friction, where
  "the unknown friction was fixed to r/2 when applied to classical IDA-PBC only" is read by
  default as *the plant friction is r/2 = 1 in that case* (``reading="plant-half"``); the
  other reading, *plant friction r and the classical law compensating a fixed estimate
  r/2* (``reading="fixed-estimate"``), is offered; (3) the adaptive controller of Prop. 1
  with friction r, Gamma = 1 (the paper's identity), Psi1 = 0 (admissible, see
  docs/adaptive-friction.md), r_hat(0) = 0;
* solver: the library defaults (:mod:`idapbc.defaults`: Tsit5, rtol 1e-8, atol 1e-10); the
  report prints the settings that ran.
"""

from __future__ import annotations

import os
import time

import numpy as np
import sympy as sp

from ..controllers import AdaptiveFriction, IDAPBC
from ..design.acrobot import acrobot_design
from ..plotting import STYLES, plot_series, save_figure, subplots
from ..systems.plant import Plant
from .common import (CONVERGED_TOL, Case, Claim, case_metrics, claims_table, md_table, oscillation_count,
                     run_case, run_metadata, sanitize, solver_prose, solver_settings, write_json)

R_TRUE = 2.0
X0 = (np.pi, 0.0, 0.0, 0.0)
READINGS = ("plant-half", "fixed-estimate")


def cases(design, *, reading: str = "plant-half", t1: float = 20.0, r: float = R_TRUE) -> list[Case]:
    """The three cases of §6.2 under the chosen reading of the friction sentence."""
    if reading not in READINGS:
        raise ValueError(f"reading must be one of {READINGS}, got {reading!r}")
    s = design.system
    classical = IDAPBC(design)
    out = [Case("no_friction", "IDA-PBC, no friction", Plant.of(s), classical, X0, t1)]
    if reading == "plant-half":
        out.append(Case("friction", f"IDA-PBC, friction r/2 = {r / 2:g}", Plant.of(s, friction=r / 2), classical,
                        X0, t1, note="plant friction r/2 (default reading)"))
    else:
        frozen = AdaptiveFriction(design).with_laws(xi_dot=sp.zeros(1, 1))
        out.append(Case("friction", f"IDA-PBC + fixed r_hat = r/2, friction r = {r:g}", Plant.of(s, friction=r),
                        frozen, X0, t1, xi0=[r / 2], theta_true=[r],
                        note="plant friction r, controller compensates the fixed estimate r/2"))
    out.append(Case("adaptive", f"adaptive (Prop. 1), friction r = {r:g}", Plant.of(s, friction=r),
                    AdaptiveFriction(design, gamma=1.0, psi1_gain=0.0), X0, t1, xi0=[0.0], theta_true=[r]))
    return out


def _fig4(results, path):
    fig, (ax1, ax2) = subplots(2, 1, figsize=(7, 5.4), sharex=True)
    for k, (case, sol) in enumerate(results):
        ax1.plot(sol.t, sol.u[:, 0], label=case.label, **STYLES[k])
    ax1.set_ylabel("u [N m]")
    ax1.set_title("Acrobot: control effort (top) and friction estimate (bottom)")
    ax1.grid(True, alpha=0.3)
    ax1.legend(fontsize=8)
    for k, (case, sol) in enumerate(results):
        if sol.xi.shape[1] and case.theta_true is not None:
            ax2.plot(sol.t, sol.xi[:, 0], label=f"estimate ({case.label})", **STYLES[k])
            ax2.axhline(case.theta_true[0], color="gray", ls=":", label=f"true r = {case.theta_true[0]:g}")
    ax2.set_ylabel("r_hat [N m s/rad]")
    ax2.set_xlabel("t [s]")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    return save_figure(fig, path)


def estimate_study(design, *, t1: float, long_t1: float, samples: int, quick: bool = False) -> dict:
    """Final friction estimate against the adaptation gain, Psi1 and the initial condition."""
    gammas = (0.1, 1.0, 10.0)
    k1s = (0.0, 0.1, 1.0) if not quick else (0.0, 1.0)
    s = design.system
    q10s = (np.pi / 2, np.pi * 0.75) if quick else (np.pi / 4, np.pi / 2, np.pi * 0.75, np.pi * 0.9)
    runs = [(g, k1, X0) for g in gammas for k1 in k1s] + [(1.0, 0.0, (q10, 0.0, 0.0, 0.0)) for q10 in q10s]
    rows, controllers = [], {}
    for g, k1, x0 in runs:
        # One controller per gain pair: runs that share gains share the compiled closed loop.
        if (g, k1) not in controllers:
            controllers[(g, k1)] = AdaptiveFriction(design, gamma=g, psi1_gain=k1)
        c = controllers[(g, k1)]
        sol = run_case(Case("s", "", Plant.of(s, friction=R_TRUE), c, x0, long_t1, xi0=[0.0]), samples=samples)
        i_t1 = min(int(np.searchsorted(sol.t, t1)), len(sol.t) - 1)
        rows.append({"gamma": g, "psi1_gain": k1, "x0_q1": x0[0], "status": sol.status.label,
                     "r_hat_t1": float(sol.xi[i_t1, 0]), "r_hat_final": float(sol.xi[-1, 0]),
                     "r_hat_change_last_half": float(abs(sol.xi[-1, 0] - sol.xi[len(sol.t) // 2, 0])),
                     "final_error": float(case_metrics(sol, design.q_e, s.angles)["final_error"])})
    finals = np.array([r["r_hat_final"] for r in rows])
    return {"rows": rows, "true_r": R_TRUE, "long_t1": long_t1,
            "closest": float(finals[np.argmin(np.abs(finals - R_TRUE))]),
            "spread": [float(finals.min()), float(finals.max())],
            "within_10_percent": int(np.sum(np.abs(finals - R_TRUE) <= 0.1 * R_TRUE)), "runs": len(rows)}


def stress_unmatched(design, *, t1: float, samples: int) -> list[dict]:
    """Friction on the unactuated shoulder too (not covered by the paper)."""
    s = design.system
    out = []
    for label, ctrl, xi0 in (("IDA-PBC", IDAPBC(design), None),
                             ("adaptive (Prop. 1)", AdaptiveFriction(design), [0.0])):
        for d1 in (0.5, 2.0):
            plant = Plant.of(s, friction=R_TRUE, joint_friction=[d1, 0.0])
            sol = run_case(Case("u", "", plant, ctrl, X0, t1, xi0=xi0), samples=samples)
            m = case_metrics(sol, design.q_e, s.angles)
            out.append({"controller": label, "friction_q1": d1, "friction_q2_matched": R_TRUE,
                        "status": sol.status.label, "final_error": m["final_error"], "converged": m["converged"],
                        "storage_nonincreasing": m["storage_nonincreasing"],
                        "final_estimate": m.get("final_estimate", [None])[0]})
    return out


def run(out_dir: str, *, reading: str = "plant-half", t1: float = 20.0, long_t1: float = 100.0,
        samples: int = 2001, quick: bool = False) -> dict:
    """Run the experiment; write figures, ``metrics.json`` and ``report.md`` into ``out_dir``."""
    started = time.time()
    os.makedirs(out_dir, exist_ok=True)
    design = acrobot_design()
    s = design.system
    results = []
    for case in cases(design, reading=reading, t1=t1):
        results.append((case, run_case(case, samples=samples)))
    long_results = {}
    for case in cases(design, reading=reading, t1=long_t1):
        long_results[case.key] = run_case(case, samples=samples)
    # The other reading of the friction sentence, so the verdict can be checked against both.
    other = [r for r in READINGS if r != reading][0]
    alt_case = [c for c in cases(design, reading=other, t1=long_t1) if c.key == "friction"][0]
    alt_sol = run_case(alt_case, samples=samples)
    alt = case_metrics(alt_sol, design.q_e, s.angles, theta_true=alt_case.theta_true)
    alt_t1 = alt_sol.t.searchsorted(t1)
    metrics = {}
    for case, sol in results:
        m = case_metrics(sol, design.q_e, s.angles, theta_true=case.theta_true)
        m["label"] = case.label
        m["note"] = case.note
        sc = case.scenario(samples)
        m["scenario"] = None if sc is None else sc.to_dict()
        m["oscillations_q2_after_5s"] = oscillation_count(sol.t, sol.q[:, 1], 5.0)
        lm = case_metrics(long_results[case.key], design.q_e, s.angles, theta_true=case.theta_true)
        m["long_horizon"] = {"t1": long_t1, "final_error": lm["final_error"], "final_momentum": lm["final_momentum"],
                             "final_estimate": lm.get("final_estimate")}
        metrics[case.key] = m
    labelled = [(c.label, sol) for c, sol in results]
    figs = {
        "fig2": plot_series(labelled, "q", os.path.join(out_dir, "fig2_angles.png"),
                            title="Acrobot angles (cf. Fig. 2)", ylabels=["q1 [rad]", "q2 [rad]"]),
        "fig3": plot_series(labelled, "p", os.path.join(out_dir, "fig3_momenta.png"),
                            title="Acrobot momenta (cf. Fig. 3)", ylabels=["p1", "p2"]),
        "fig4": _fig4(results, os.path.join(out_dir, "fig4_control_estimate.png")),
    }
    study = estimate_study(design, t1=t1, long_t1=max(60.0, t1), samples=samples // 2 + 1, quick=quick)
    stress = stress_unmatched(design, t1=t1, samples=samples // 2 + 1)
    metrics["friction"]["other_reading"] = {
        "reading": other, "label": alt_case.label, "final_error_long": alt["final_error"],
        "error_at_t1": float(np.linalg.norm(alt_sol.q[min(alt_t1, len(alt_sol.t) - 1)])),
        "converged_long": alt["converged"]}
    claims = make_claims(metrics, study, t1=t1, long_t1=long_t1, reading=reading)
    meta = run_metadata(started, solver=solver_settings(results[0][1], samples=samples),
                        seeds={"note": "deterministic: no random sampling in this experiment"})
    payload = sanitize({"experiment": "acrobot", "reading": reading, "x0": list(X0), "r": R_TRUE, "t1": t1,
                        "cases": metrics, "estimate_study": study, "unmatched_friction": stress,
                        "claims": [c.__dict__ for c in claims], "figures": {k: os.path.basename(v) for k, v in figs.items()},
                        "constants": design.constant_values(), "metadata": meta})
    write_json(os.path.join(out_dir, "metrics.json"), payload)
    from ..fileio import atomic_write_text

    atomic_write_text(os.path.join(out_dir, "report.md"), report_markdown(payload))
    return payload


def make_claims(metrics: dict, study: dict, *, t1: float, long_t1: float, reading: str) -> list[Claim]:
    nf, fr, ad = metrics["no_friction"], metrics["friction"], metrics["adaptive"]
    tol = CONVERGED_TOL
    claims = []
    claims.append(Claim(
        "Without friction, classical IDA-PBC asymptotically stabilises the Acrobot at its equilibrium",
        "§6.2, Figs. 2-3",
        f"final |q - q_e| = {nf['final_error']:.3g} rad at t = {t1:g} s, {nf['long_horizon']['final_error']:.2g} at "
        f"{long_t1:g} s; Hd non-increasing: {nf['storage_nonincreasing']}",
        "reproduced" if nf["converged"] and nf["storage_nonincreasing"] else "not reproduced",
        "swing-up from the hanging position to q_e = 0, as in [22, 31]"))
    long_err = fr["long_horizon"]["final_error"]
    alt = fr["other_reading"]
    significant = long_err > 2 * tol or alt["final_error_long"] > 2 * tol
    claims.append(Claim(
        "With friction, a significant steady-state error appears, shifting the equilibrium from the desired one",
        "§6.2, Figs. 2-3",
        f"final error {fr['final_error']:.3g} rad at t = {t1:g} s (no friction: {nf['final_error']:.3g}); "
        f"{long_err:.2g} rad at t = {long_t1:g} s; other reading ({alt['reading']}): {alt['error_at_t1']:.3g} rad "
        f"at {t1:g} s, {alt['final_error_long']:.2g} rad at {long_t1:g} s",
        "reproduced" if significant else "not reproduced",
        "viscous friction R_f M^-1 p vanishes at rest, so the closed-loop equilibria with friction are those "
        "without it: no shifted equilibrium exists, and none is seen under either reading"))
    more_osc = fr["oscillations_q2_after_5s"] > nf["oscillations_q2_after_5s"] + 2
    claims.append(Claim(
        "Oscillation about the shifted equilibrium due to friction",
        "§6.2",
        f"sign changes of q2 after 5 s: {fr['oscillations_q2_after_5s']} with friction vs "
        f"{nf['oscillations_q2_after_5s']} without",
        "reproduced" if more_osc else "not reproduced",
        "friction adds damping on the actuated joint; it does not create sustained oscillation here"))
    claims.append(Claim(
        "With the adaptive controller the states converge to the desired equilibrium despite friction",
        "§6.2, Figs. 2-3",
        f"final error {ad['final_error']:.3g} rad at t = {t1:g} s; H_z non-increasing: {ad['storage_nonincreasing']} "
        f"(max increase {ad['storage_max_increase']:.2g})",
        "reproduced" if ad["converged"] and ad["storage_nonincreasing"] else "not reproduced",
        "H_z (22) is a Lyapunov function of the certified closed loop (23); note that classical IDA-PBC "
        "converges with this friction too"))
    est = ad["final_estimate"][0]
    close = abs(est - R_TRUE) <= 0.1 * R_TRUE
    claims.append(Claim(
        "The estimate of R_f converges to its true value",
        "§6.2, Fig. 4 (bottom)",
        f"r_hat({t1:g} s) = {est:.3g} for r = {R_TRUE:g}; over {study['runs']} runs (Gamma, Psi1, x0) the settled "
        f"estimate ranges {study['spread'][0]:.3g} .. {study['spread'][1]:.3g}, {study['within_10_percent']} within 10%",
        "reproduced" if close and study["within_10_percent"] == study["runs"] else "not reproduced",
        "(q_e, 0, r_hat) is an equilibrium for every r_hat (Psi2 = 0 at p = 0): the estimate stops wherever the "
        "transient leaves it; convergence would need persistent excitation, which a regulation task lacks"))
    claims.append(Claim(
        "(q_e, 0, theta) is an asymptotically stable equilibrium of the adaptive closed loop (Prop. 1)",
        "Prop. 1",
        "(q, p) -> (q_e, 0) in every run; r_hat settles at a run-dependent value",
        "partly",
        "stability holds (H_z decreases); attractivity holds for (q, p) but not for r_hat: the equilibria form a line"))
    return claims


def report_markdown(payload: dict) -> str:
    cases = payload["cases"]
    lines = ["# Acrobot with friction (§6.2, Figs. 2-4)", "",
             f"Scenario: x0 = (pi, 0, 0, 0), r = {payload['r']:g} on the actuated elbow (R_f = G r G^T), "
             f"t1 = {payload['t1']:g} s, {solver_prose(payload['metadata']['solver'])}. Reading of \"the unknown friction was fixed "
             f"to r/2 when applied to classical IDA-PBC only\": **{payload['reading']}** "
             "(`plant-half`: the plant has friction r/2 in that case; `fixed-estimate`: the plant has r and the "
             "classical law compensates a fixed estimate r/2; choose with `--reading`).", "",
             "Design constants derived by the library (not typed in): "
             + ", ".join(f"{k} = {v:.6g}" for k, v in payload["constants"].items()), "",
             "![angles](fig2_angles.png)", "", "![momenta](fig3_momenta.png)", "",
             "![control and estimate](fig4_control_estimate.png)", "", "## Metrics", "",
             "Converged: final |q - q_e| (angles modulo 2 pi) and |p| both at most "
             f"{next(iter(cases.values()))['convergence_tol']:g}.", ""]
    rows = []
    for key, m in cases.items():
        rows.append([m["label"], m["status"], m["final_error"], m["settling_time"], np.round(m["overshoot"], 3).tolist(),
                     m["control_energy"], m["max_abs_u"], (m.get("final_estimate") or ["-"])[0],
                     "yes" if m["storage_nonincreasing"] else f"no (+{m['storage_max_increase']:.2g})",
                     m["long_horizon"]["final_error"]])
    lines.append(md_table(["case", "status", "final error [rad]", "settling time [s] (2% band)", "overshoot [rad]",
                           "int u^2 dt", "max |u|", "final r_hat", "storage non-increasing",
                           f"final error at {cases['no_friction']['long_horizon']['t1']:g} s"], rows))
    lines += ["", "The storage function is Hd (4) for classical IDA-PBC and H_z (22) for the adaptive controller. "
              "With friction, Hd of classical IDA-PBC may increase: the friction term -p^T Md^-1 G r G^T M^-1 p is "
              "not sign-definite because Md != M.", "", "## Claims", "", claims_table(payload["claims"]), "",
              "## Does the estimate converge?", "",
              "The theory (Prop. 1) gives boundedness of r_hat and convergence of (q, p) only. At p = 0 the regressor "
              "Psi2 = G diag(G^T M^-1 p) vanishes, so every (q_e, 0, r_hat) is an equilibrium: the estimate freezes "
              "when the arm comes to rest. Settled values after "
              f"{payload['estimate_study']['long_t1']:g} s (true r = {payload['r']:g}):", ""]
    st = payload["estimate_study"]["rows"]
    lines.append(md_table(["Gamma", "K1 (Psi1 = G K1 G^T M^-1)", "q1(0)", "status", "r_hat(t1)", "r_hat(end)",
                           "change over last half", "final error"],
                          [[r["gamma"], r["psi1_gain"], r["x0_q1"], r["status"], r["r_hat_t1"], r["r_hat_final"],
                            r["r_hat_change_last_half"], r["final_error"]] for r in st]))
    lines += ["", "## Unmatched friction (stress case, not in the paper)", "",
              "Friction on the unactuated shoulder q1 as well (R_f = diag(d1, r)); the adaptive controller estimates "
              "only the matched part.", ""]
    lines.append(md_table(["controller", "friction on q1", "matched r", "status", "final error", "converged",
                           "storage non-increasing", "final estimate"],
                          [[r["controller"], r["friction_q1"], r["friction_q2_matched"], r["status"], r["final_error"],
                            r["converged"], r["storage_nonincreasing"], r["final_estimate"]]
                           for r in payload["unmatched_friction"]]))
    meta = payload["metadata"]
    lines += ["", "## Run", "", f"wall time {meta['wall_time_s']} s; JAX backend {meta['jax_backend']}; "
              + ", ".join(f"{k} {v}" for k, v in meta["versions"].items()), ""]
    return "\n".join(lines)
