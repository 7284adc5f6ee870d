"""The disk-on-disk experiment's claims (§7.2, Props. 1-3): friction destabilising classical
IDA-PBC and Prop. 1 above the margin, the steady-state error and the transients without and with
adaptation, the states and the estimate converging, asymptotic stability, the storage certificates
and Psi4 > 0, each judged on the measured metrics (asymptotic ones on the long runs' outcome verdicts).
"""

from __future__ import annotations

import numpy as np

from idapbc.experiments.common import Claim, settling_text
from idapbc.experiments.disk_on_disk_runs import THETA_PRINTED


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
