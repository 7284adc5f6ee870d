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
* solver: the library defaults (:mod:`idapbc.core.defaults`: Tsit5, rtol 1e-8, atol 1e-10); the
  report prints the settings that ran.
"""

from __future__ import annotations

import os
import time

import numpy as np
import sympy as sp

from idapbc.analysis.plotting import plot_series, reference_line, save_figure, style, subplots
from idapbc.control.controllers import IDAPBC, AdaptiveFriction
from idapbc.design.acrobot import acrobot_design
from idapbc.experiments.common import (
    CONVERGED_TOL,
    ENGINE,
    SETTLING_DEFINITION,
    Case,
    Claim,
    case_metrics,
    claims_table,
    md_table,
    oscillation_count,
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

R_TRUE = 2.0
X0 = (np.pi, 0.0, 0.0, 0.0)
READINGS = ("plant-half", "fixed-estimate")


def cases(design, *, reading: str = "plant-half", t1: float = 20.0, r: float = R_TRUE) -> list[Case]:
    """The three cases of §6.2 under the chosen reading of the friction sentence."""
    if reading not in READINGS:
        raise ValueError(f"reading must be one of {READINGS}, got {reading!r}")
    s = design.system
    classical = IDAPBC(design)
    out = [Case("no_friction", "IDA-PBC, no friction", Plant.of(s), classical, X0, t1, role="nominal")]
    if reading == "plant-half":
        out.append(Case("friction", f"IDA-PBC, friction r/2 = {r / 2:g}", Plant.of(s, friction=r / 2), classical,
                        X0, t1, note="plant friction r/2 (default reading)", role="classical"))
    else:
        frozen = AdaptiveFriction(design).with_laws(xi_dot=sp.zeros(1, 1))
        out.append(Case("friction", f"IDA-PBC + fixed r_hat = r/2, friction r = {r:g}", Plant.of(s, friction=r),
                        frozen, X0, t1, xi0=[r / 2], theta_true=[r], role="fixed",
                        note="plant friction r, controller compensates the fixed estimate r/2"))
    out.append(Case("adaptive", f"adaptive (Prop. 1), friction r = {r:g}", Plant.of(s, friction=r),
                    AdaptiveFriction(design, gamma=1.0, psi1_gain=0.0), X0, t1, xi0=[0.0], theta_true=[r]))
    return out


def _fig4(results, path):
    fig, (ax1, ax2) = subplots(2, 1, figsize=(7, 5.4), sharex=True)
    for case, sol in results:
        ax1.plot(sol.t, sol.u[:, 0], label=case.label, **style(case.role))
    ax1.set_ylabel("$u$ [N m]")
    ax1.set_title("Acrobot: control torque (top) and friction estimate (bottom), cf. Fig. 4")
    ax1.grid(True, alpha=0.3)
    ax1.legend(fontsize=8)
    for case, sol in results:
        if sol.xi.shape[1] and case.theta_true is not None:
            ax2.plot(sol.t, sol.xi[:, 0], label=f"$\\hat r$ ({case.label})", **style(case.role))
    reference_line(ax2, R_TRUE, f"true $r$ = {R_TRUE:g}")
    ax2.set_ylabel("$\\hat r$ [N m s/rad]")
    ax2.set_xlabel("$t$ [s]")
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
            m = case_metrics(sol, design.q_e, s.angles, controller=ctrl, plant=plant)
            out.append({"controller": label, "friction_q1": d1, "friction_q2_matched": R_TRUE, "t1": t1,
                        "status": sol.status.label, "final_error": m["final_error"], "verdict": m["verdict"],
                        "storage_nonincreasing": m["storage_nonincreasing"],
                        "final_estimate": m.get("final_estimate", [None])[0]})
    return out


#: The Prop. 1 case with a large adaptation gain (docs/outcomes.md): it settles at another minimum of Vd.
GAMMA_LARGE = 20.0
GAMMA_LARGE_T1 = 60.0
#: Friction range of the robustness margin of classical IDA-PBC (the Acrobot's matched friction).
FRICTION_RANGE = (0.0, 10.0)


def friction_margin(design, *, quick: bool) -> dict:
    """Critical matched friction of classical IDA-PBC (:func:`idapbc.analysis.robustness.robustness`)."""
    from idapbc.analysis.robustness import robustness

    res = robustness(IDAPBC(design), Plant.of(design.system), "friction", *FRICTION_RANGE,
                     points=6 if quick else 41, confirm=not quick)
    return {"range": list(FRICTION_RANGE), "points": len(res["scan"]["values"]), "critical": res["critical"],
            "max_real_part_max": float(np.max(res["scan"]["max_real_part"])), "note": res.get("note", ""),
            "crossing": res.get("crossing"), "confirm": res.get("confirm")}


def gamma_large_case(design, *, samples: int) -> dict:
    """Prop. 1 with Gamma = 20, friction r = 2, from the hanging position (docs/outcomes.md)."""
    from idapbc.analysis.monitor import monitor_solution

    c = AdaptiveFriction(design, gamma=GAMMA_LARGE, psi1_gain=0.0)
    plant = Plant.of(design.system, friction=R_TRUE)
    sol = run_case(Case("gamma20", "", plant, c, X0, GAMMA_LARGE_T1, xi0=[0.0]), samples=samples)
    m = case_metrics(sol, design.q_e, design.system.angles, theta_true=[R_TRUE], controller=c, plant=plant)
    mon = monitor_solution(sol, c, plant, series=False)
    o = m["outcome"]
    return {"gamma": GAMMA_LARGE, "t1": GAMMA_LARGE_T1, "friction": R_TRUE, "verdict": m["verdict"],
            "outcome_text": m["outcome_text"], "point": o.get("point"), "Vd_minus_Vd_qe": o.get("Vd_minus_Vd_qe"),
            "critical_kind": o.get("critical_kind"), "final_estimate": m["final_estimate"][0],
            "storage_initial": m["storage_initial"], "storage_final": m["storage_final"],
            "certificate_holds": mon["certificate_holds"], "certificate": mon["message"]}


#: A stated torque bound [N m] for the bounded swing-up (not in the paper, which needs ~240 N m):
#: above the smallest bound the gain search reached (77.0 N m, docs/machines.md).
TORQUE_BOUND = 80.0
TORQUE_T1 = 40.0


def torque_limit_study(design, *, quick: bool) -> dict:
    """Torque limits (docs/machines.md): the swing-up's peak torque with the paper's gains, a gain search for a smaller
    peak (``idapbc.analysis.torque.search_gains`` over ``acrobot_candidates(seed=0, count=8)``; ``quick``
    runs only the paper's gains and the set the full search picks, index 5), and both gain sets
    under ``|u| <= TORQUE_BOUND`` (saturation in the plant)."""
    from idapbc.analysis.outcome import outcome_for
    from idapbc.analysis.torque import acrobot_candidates, search_gains
    from idapbc.sim.runner import simulate

    s = design.system
    cands = acrobot_candidates(0, 8)
    if quick:
        cands = [cands[0], cands[5]]
    search = search_gains(design, Plant.of(s), X0, TORQUE_T1, cands, samples=4001, engine=ENGINE)
    best = search.best.setting if search.best is not None else None
    bounded = Plant.of(s, u_max=TORQUE_BOUND)
    runs = {}
    for name, gains in (("paper", cands[0]), ("searched", best)):
        if gains is None:
            continue
        ctrl = IDAPBC(design, model_values=dict(gains))
        sol = simulate(bounded, ctrl, X0, TORQUE_T1, samples=4001, engine=ENGINE)
        out = outcome_for(sol, ctrl, plant=bounded, linearise=False)
        m = sol.input_metrics()
        runs[name] = {"gains": dict(gains), "verdict": out.verdict, "final_error": float(out.final_error),
                      "peak_abs_u": m["peak_abs_u"], "saturated_fraction": m["saturated_fraction"]}
    return {"bound": TORQUE_BOUND, "t1": TORQUE_T1, "quick": quick, "search": search.to_dict(), "bounded": runs}


def run(out_dir: str, *, reading: str = "plant-half", t1: float = 20.0, long_t1: float = 100.0,
        samples: int = 2001, quick: bool = False, progress=None) -> dict:
    """Run the experiment; write figures, ``metrics.json`` and ``report.md`` into ``out_dir``.

    ``progress``: a tqdm bar advanced by one per stage (:data:`STAGES` stages).
    """
    from idapbc.analysis.monitor import monitor_solution

    started = time.time()
    os.makedirs(out_dir, exist_ok=True)
    design = acrobot_design()
    s = design.system
    results = []
    for case in cases(design, reading=reading, t1=t1):
        results.append((case, run_case(case, samples=samples)))
    progress_step(progress, f"acrobot: figure runs ({t1:g} s)")
    long_results = {}
    for case in cases(design, reading=reading, t1=long_t1):
        long_results[case.key] = (case, run_case(case, samples=samples))
    # The other reading of the friction sentence, so the verdict can be checked against both.
    other = [r for r in READINGS if r != reading][0]
    alt_case = [c for c in cases(design, reading=other, t1=long_t1) if c.key == "friction"][0]
    alt_sol = run_case(alt_case, samples=samples)
    alt = case_metrics(alt_sol, design.q_e, s.angles, theta_true=alt_case.theta_true, controller=alt_case.controller,
                       plant=alt_case.plant)
    alt_t1 = int(np.searchsorted(alt_sol.t, t1))
    progress_step(progress, f"acrobot: long runs ({long_t1:g} s)")
    metrics = {}
    for case, sol in results:
        m = case_metrics(sol, design.q_e, s.angles, theta_true=case.theta_true, controller=case.controller,
                         plant=case.plant)
        m["label"] = case.label
        m["note"] = case.note
        sc = case.scenario(samples)
        m["scenario"] = None if sc is None else sc.to_dict()
        m["oscillations_q2_after_5s"] = oscillation_count(sol.t, sol.q[:, 1], 5.0)
        lcase, lsol = long_results[case.key]
        lm = case_metrics(lsol, design.q_e, s.angles, theta_true=case.theta_true, controller=lcase.controller,
                          plant=lcase.plant)
        m["long_horizon"] = {"t1": long_t1, "final_error": lm["final_error"], "final_momentum": lm["final_momentum"],
                             "final_estimate": lm.get("final_estimate"), "settling_time": lm["settling_time"],
                             "verdict": lm["verdict"], "outcome": lm["outcome"], "outcome_text": lm["outcome_text"],
                             "storage_nonincreasing": lm["storage_nonincreasing"],
                             "storage_max_increase": lm["storage_max_increase"]}
        metrics[case.key] = m
    acase, asol = long_results["adaptive"]
    metrics["adaptive"]["certificate"] = monitor_solution(asol, acase.controller, acase.plant, series=False)
    labelled = [(c.label, sol) for c, sol in results]
    roles = [c.role for c, _ in results]
    figs = {
        "fig2": plot_series(labelled, "q", os.path.join(out_dir, "fig2_angles.png"), roles=roles,
                            title="Acrobot angles (cf. Fig. 2)", ylabels=["$q_1$ [rad]", "$q_2$ [rad]"],
                            references=list(design.q_e), reference_label="$q_e$", inset=(0.0, 4.0)),
        "fig3": plot_series(labelled, "p", os.path.join(out_dir, "fig3_momenta.png"), roles=roles,
                            title="Acrobot momenta (cf. Fig. 3)",
                            ylabels=["$p_1$ [kg m$^2$/s]", "$p_2$ [kg m$^2$/s]"], references=[0.0, 0.0],
                            reference_label="$p = 0$", inset=(0.0, 4.0)),
        "fig4": _fig4(results, os.path.join(out_dir, "fig4_control_estimate.png")),
    }
    progress_step(progress, "acrobot: figures")
    study = estimate_study(design, t1=t1, long_t1=max(60.0, t1), samples=samples // 2 + 1, quick=quick)
    gamma20 = gamma_large_case(design, samples=samples // 2 + 1)
    progress_step(progress, "acrobot: estimate study, Gamma = 20")
    stress = stress_unmatched(design, t1=t1, samples=samples // 2 + 1)
    margin = friction_margin(design, quick=quick)
    progress_step(progress, "acrobot: unmatched friction, friction margin")
    torque = torque_limit_study(design, quick=quick)
    progress_step(progress, "acrobot: torque limits")
    metrics["friction"]["other_reading"] = {
        "reading": other, "label": alt_case.label, "final_error_long": alt["final_error"],
        "error_at_t1": float(np.linalg.norm(alt_sol.q[min(alt_t1, len(alt_sol.t) - 1)])),
        "verdict_long": alt["verdict"]}
    claims = make_claims(metrics, study, gamma20, margin, t1=t1, long_t1=long_t1, reading=reading)
    meta = run_metadata(started, solver=solver_settings(results[0][1], samples=samples),
                        seeds={"note": "deterministic: no random sampling in this experiment"})
    payload = sanitize({"experiment": "acrobot", "reading": reading, "x0": list(X0), "r": R_TRUE, "t1": t1,
                        "long_t1": long_t1, "convergence_tol": CONVERGED_TOL, "settling_definition": SETTLING_DEFINITION,
                        "cases": metrics, "estimate_study": study, "unmatched_friction": stress,
                        "gamma_large": gamma20, "friction_margin": margin, "torque_limits": torque,
                        "claims": [c.__dict__ for c in claims], "figures": {k: os.path.basename(v) for k, v in figs.items()},
                        "constants": design.constant_values(), "metadata": meta})
    return write_outputs(out_dir, payload, report_markdown)


#: Progress stages of :func:`run`.
STAGES = 6


def make_claims(metrics: dict, study: dict, gamma20: dict, margin: dict, *, t1: float, long_t1: float,
                reading: str) -> list[Claim]:
    """The claims of §6.2 and Prop. 1 with verdicts; asymptotic claims are judged on the
    ``long_t1`` runs by their outcome verdict (tolerance :data:`CONVERGED_TOL`)."""
    nf, fr, ad = metrics["no_friction"], metrics["friction"], metrics["adaptive"]
    nfl, frl, adl = nf["long_horizon"], fr["long_horizon"], ad["long_horizon"]
    claims = []
    crit = margin["critical"]
    claims.append(Claim(
        "Friction can destabilise classical IDA-PBC (the paper's motivation)", "§1",
        (f"critical friction r = {crit:.5g}" if crit is not None else
         f"no loss of stability for r in [{margin['range'][0]:g}, {margin['range'][1]:g}] "
         f"(largest real part of the linearisation {margin['max_real_part_max']:.3g}, {margin['points']} scan "
         "points + bisection)"),
        "reproduced" if crit is not None else "not reproduced",
        "linearisation of classical IDA-PBC at (q_e, 0) with matched friction on the elbow (idapbc.analysis.robustness); "
        "for this design the friction only adds damping", id="acrobot.friction-destabilises",
        short="friction can destabilise IDA-PBC"))
    claims.append(Claim(
        "Without friction, classical IDA-PBC asymptotically stabilises the Acrobot at its equilibrium",
        "§6.2, Figs. 2-3",
        f"{long_t1:g} s run: {nfl['verdict']}, |q - q_e| = {nfl['final_error']:.2g} rad (at {t1:g} s: "
        f"{nf['final_error']:.3g}); Hd non-increasing: {nfl['storage_nonincreasing']}",
        "reproduced" if nfl["verdict"] == "converged" and nfl["storage_nonincreasing"] else "not reproduced",
        "swing-up from the hanging position to q_e = 0, as in [22, 31]", id="acrobot.nofriction.stabilises",
        short="no friction: IDA-PBC stabilises", horizon=long_t1, outcome=nfl["verdict"]))
    alt = fr["other_reading"]
    shifted = frl["verdict"] == "settled_elsewhere" or alt["verdict_long"] == "settled_elsewhere"
    claims.append(Claim(
        "With friction, a significant steady-state error appears, shifting the equilibrium from the desired one",
        "§6.2, Figs. 2-3",
        f"{long_t1:g} s run: {frl['verdict']}, |q - q_e| = {frl['final_error']:.2g} rad (at {t1:g} s: "
        f"{fr['final_error']:.3g}, no friction {nf['final_error']:.3g}); other reading ({alt['reading']}): "
        f"{alt['verdict_long']}, {alt['final_error_long']:.2g} rad at {long_t1:g} s",
        "reproduced" if shifted else "not reproduced",
        "viscous friction R_f M^-1 p vanishes at rest, so the closed-loop equilibria with friction are those "
        "without it: no shifted equilibrium exists, and none is seen under either reading",
        id="acrobot.friction.steady-state-error", short="friction: steady-state error", horizon=long_t1,
        outcome=frl["verdict"]))
    more_osc = fr["oscillations_q2_after_5s"] > nf["oscillations_q2_after_5s"] + 2
    claims.append(Claim(
        "Oscillation about the shifted equilibrium due to friction",
        "§6.2",
        f"sign changes of q2 after 5 s: {fr['oscillations_q2_after_5s']} with friction vs "
        f"{nf['oscillations_q2_after_5s']} without",
        "reproduced" if more_osc else "not reproduced",
        "friction adds damping on the actuated joint; it does not create sustained oscillation here",
        id="acrobot.friction.oscillation", short="friction: oscillation", horizon=t1, outcome=fr["verdict"]))
    claims.append(Claim(
        "With the adaptive controller the states converge to the desired equilibrium despite friction",
        "§6.2, Figs. 2-3",
        f"{long_t1:g} s run: {adl['verdict']}, |q - q_e| = {adl['final_error']:.2g} rad (at {t1:g} s: "
        f"{ad['final_error']:.3g}); H_z non-increasing: {adl['storage_nonincreasing']} "
        f"(max increase {adl['storage_max_increase']:.2g})",
        "reproduced" if adl["verdict"] == "converged" and adl["storage_nonincreasing"] else "not reproduced",
        "H_z (22) is a Lyapunov function of the certified closed loop (23); note that classical IDA-PBC "
        "converges with this friction too", id="acrobot.prop1.states-converge",
        short="adaptive (Prop. 1): states converge", horizon=long_t1, outcome=adl["verdict"]))
    est = ad["final_estimate"][0]
    close = abs(est - R_TRUE) <= 0.1 * R_TRUE
    claims.append(Claim(
        "The estimate of R_f converges to its true value",
        "§6.2, Fig. 4 (bottom)",
        f"r_hat({t1:g} s) = {est:.3g} for r = {R_TRUE:g}; over {study['runs']} runs (Gamma, Psi1, x0) the settled "
        f"estimate ranges {study['spread'][0]:.3g} .. {study['spread'][1]:.3g}, {study['within_10_percent']} within 10%",
        "reproduced" if close and study["within_10_percent"] == study["runs"] else "not reproduced",
        "(q_e, 0, r_hat) is an equilibrium for every r_hat (Psi2 = 0 at p = 0): the estimate stops wherever the "
        "transient leaves it; convergence would need persistent excitation, which a regulation task lacks",
        id="acrobot.prop1.estimate-converges", short="r_hat converges to r", horizon=t1))
    est_long = (adl.get("final_estimate") or [np.nan])[0]
    qp = adl["verdict"] == "converged"
    claims.append(Claim(
        "(q_e, 0, theta) is an asymptotically stable equilibrium of the adaptive closed loop (Prop. 1)",
        "Prop. 1",
        f"{long_t1:g} s run: (q, p) {adl['verdict']}; r_hat = {est_long:.3g} (true {R_TRUE:g}); estimate study: "
        f"settles between {study['spread'][0]:.3g} and {study['spread'][1]:.3g}",
        ("reproduced" if qp and abs(est_long - R_TRUE) <= 0.1 * R_TRUE else "partly" if qp else "not reproduced"),
        "stability holds (H_z decreases); attractivity holds for (q, p) but not for r_hat: the equilibria form a line",
        id="acrobot.prop1.asymptotic-stability", short="Prop. 1: (q_e, 0, theta) asymptotically stable",
        horizon=long_t1, outcome=adl["verdict"]))
    g = gamma20
    where = "" if g["point"] is None else " at q = (" + ", ".join(f"{v:.4f}" for v in g["point"]) + ")"
    claims.append(Claim(
        f"Prop. 1 with a larger adaptation gain Gamma = {g['gamma']:g}: the states converge to the desired "
        "equilibrium", "Prop. 1, §6.2 (Gamma not restricted)",
        f"{g['t1']:g} s run, friction {g['friction']:g}: {g['verdict']}{where}"
        + (f", Vd - Vd(q_e) = {g['Vd_minus_Vd_qe']:.5g} (a {g['critical_kind']} of Vd)"
           if g["Vd_minus_Vd_qe"] is not None else "")
        + f"; H_z {g['storage_initial']:.4g} -> {g['storage_final']:.4g}; r_hat = {g['final_estimate']:.3g}",
        "reproduced" if g["verdict"] == "converged" else "not reproduced",
        "Prop. 1 is local: H_z(0) of the hanging start lies far above the certified sublevel set, so the "
        "(certified) decrease of H_z may end at another minimum of Vd", id="acrobot.prop1.gamma20",
        short=f"Prop. 1, Gamma = {g['gamma']:g}: states converge", horizon=g["t1"], outcome=g["verdict"]))
    cert = ad["certificate"]
    claims.append(Claim(
        "dH_z/dt = -grad H_z^T R grad H_z <= 0 along the adaptive closed loop (certificate of Prop. 1)",
        "Prop. 1, eq. 23",
        f"monitor on the {long_t1:g} s run: {cert['message']}; measured vs claimed dH/dt mismatch "
        f"{cert['claim_mismatch']:.2g}; storage max rise {cert['storage_max_rise']:.2g}",
        "reproduced" if cert["certificate_holds"] else "not reproduced",
        "measured dH_z/dt from the actual closed-loop field with the true friction (idapbc.analysis.monitor)",
        id="acrobot.prop1.certificate", short="Prop. 1 certificate dH_z/dt <= 0", horizon=long_t1))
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
             f"Converged: final |q - q_e| (angles modulo 2 pi) and |p| both at most {payload['convergence_tol']:g} "
             "(the library's `CONVERGENCE_TOL`) and the storage settled; every run's verdict is the outcome of "
             "`idapbc.analysis.outcome` (converged / settled_elsewhere / diverging / oscillating / not_settled). Asymptotic "
             f"claims are judged on the {payload['long_t1']:g} s runs; the figures show the first {payload['t1']:g} s. "
             f"The {payload['settling_definition']}. Overshoot is not reported: the swing-up starts at q1 = pi, where "
             "the side of the initial offset (and so \"past the target\") is undefined.", ""]
    rows = []
    T, TL = payload["t1"], payload["long_t1"]
    for _key, m in cases.items():
        lh = m["long_horizon"]
        rows.append([m["label"], m["status"], m["verdict"], m["final_error"], settling_text(m["settling_time"], T),
                     lh["verdict"], lh["final_error"], settling_text(lh["settling_time"], TL),
                     m["control_energy"], m["max_abs_u"], (m.get("final_estimate") or ["-"])[0], m["storage_name"],
                     "yes" if m["storage_nonincreasing"] else f"no (+{m['storage_max_increase']:.2g})"])
    lines.append(md_table(["case", "solver status", f"verdict ({T:g} s)", f"|q - q_e| at {T:g} s [rad]",
                           f"settling time ({T:g} s run) [s]", f"verdict ({TL:g} s)", f"|q - q_e| at {TL:g} s [rad]",
                           f"settling time ({TL:g} s run) [s]", "int u^2 dt [N^2 m^2 s]", "max |u| [N m]",
                           f"r_hat({T:g} s) [N m s/rad]", "storage", "storage non-increasing"], rows))
    mg, g = payload["friction_margin"], payload["gamma_large"]
    cert = cases["adaptive"]["certificate"]
    lines += ["", "The storage function is Hd (4) for classical IDA-PBC and H_z (22) for the adaptive controller. "
              "With friction, Hd of classical IDA-PBC may increase: the friction term -p^T Md^-1 G r G^T M^-1 p is "
              "not sign-definite because Md != M.", "", "## Claims", "", claims_table(payload["claims"]), "",
              "## Does friction destabilise classical IDA-PBC?", "",
              f"Linearisation of classical IDA-PBC at (q_e, 0) with matched elbow friction r in "
              f"[{mg['range'][0]:g}, {mg['range'][1]:g}] ({mg['points']} scan points, bisection on the largest real "
              "part of the eigenvalues, `idapbc.analysis.robustness`): "
              + (f"stability is lost at r = {mg['critical']:.6g}." if mg["critical"] is not None else
                 f"never destabilised; the largest real part stays at or below {mg['max_real_part_max']:.3g}."), "",
              f"## Prop. 1 with Gamma = {g['gamma']:g}", "",
              f"Friction r = {g['friction']:g}, x0 = (pi, 0, 0, 0), r_hat(0) = 0, {g['t1']:g} s: **{g['verdict']}**. "
              f"{g['outcome_text']}. Certificate monitor: {g['certificate']}.", "",
              "## Certificate monitor (Prop. 1)", "",
              f"Adaptive controller, {TL:g} s run: {cert['message']}. Largest measured dH_z/dt "
              f"{cert['dHdt_measured_max']:.3g}, largest claimed {cert['dHdt_claimed_max']:.3g}, relative mismatch "
              f"{cert['claim_mismatch']:.3g}; smallest eigenvalue of sym(R) along the run {cert['R_sym_min_eigenvalue']:.3g}.",
              "",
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
    lines.append(md_table(["controller", "friction on q1", "matched r", "status", "final error",
                           f"verdict ({payload['t1']:g} s run)",
                           "storage non-increasing", "final estimate"],
                          [[r["controller"], r["friction_q1"], r["friction_q2_matched"], r["status"], r["final_error"],
                            r["verdict"], r["storage_nonincreasing"], r["final_estimate"]]
                           for r in payload["unmatched_friction"]]))
    tq = payload.get("torque_limits")
    if tq:
        trials = tq["search"]["trials"]
        paper_peak = trials[0]["peak_abs_u"] if trials else float("nan")
        lines += ["", "## Torque limits (not in the paper)", "",
                  f"The paper prints no torques. Its §6.2 swing-up (k0 = -350, ku = 10, kv = 12), re-run here "
                  f"unsaturated for {tq['t1']:g} s with 4001 output samples, peaks at |u| = {paper_peak:.4g} N m. "
                  "`idapbc.analysis.torque.search_gains` looks for gains with a smaller peak among "
                  + ("the paper's and candidate 5 of `acrobot_candidates(seed=0, count=8)` (--quick; the full report "
                     "searches all 8)" if tq["quick"] else "`acrobot_candidates(seed=0, count=8)`")
                  + ", keeping only runs whose outcome verdict is converged; then both gain sets run with the "
                  f"plant's input saturated at |u| <= {tq['bound']:g} N m (`Plant.of(..., u_max=...)`). "
                  "While saturated the energy certificate does not hold.", ""]
        lines.append(md_table(["gains (k0, ku, kv)", "verdict (unsaturated)", "peak |u| [N m]", "RMS u [N m]"],
                              [[", ".join(f"{t['setting'][k]:.4g}" for k in ("k0", "ku", "kv")), t["verdict"],
                                t["peak_abs_u"], t["rms_u"]] for t in trials]))
        lines.append("")
        lines.append(md_table([f"gains, |u| <= {tq['bound']:g} N m", "k0, ku, kv", "verdict", "final error [rad]",
                               "peak |u| [N m]", "time saturated"],
                              [[name, ", ".join(f"{r['gains'][k]:.4g}" for k in ("k0", "ku", "kv")), r["verdict"],
                                r["final_error"], r["peak_abs_u"], f"{100 * r['saturated_fraction']:.1f}%"]
                               for name, r in tq["bounded"].items()]))
    meta = payload["metadata"]
    lines += ["", "## Run", "", f"wall time {meta['wall_time_s']} s; JAX backend {meta['jax_backend']}; "
              + ", ".join(f"{k} {v}" for k, v in meta["versions"].items()), ""]
    return "\n".join(lines)
