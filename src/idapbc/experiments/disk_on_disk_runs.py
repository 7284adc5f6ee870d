"""The disk-on-disk experiment's scenario and runs (§7.2): the initial conditions, the controllers
(IDA-PBC with the exact and the fixed estimate, Props. 2 and 3) and their cases, the monitor of
Prop. 3's condition Psi4 > 0, the gains table, and the side studies: the friction margin of classical
IDA-PBC with Prop. 1 above it, the grid of initial conditions, Prop. 3's gain sensitivity and the
literal printed inertia.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from idapbc.control.controllers import IDAPBC, AdaptivePotential, AdaptivePotentialST
from idapbc.control.controllers.gains import damping_matched_psi1_gain
from idapbc.design.disk_on_disk import disk_on_disk_design, uncertain_disk_on_disk
from idapbc.experiments.common import Case, case_metrics, run_case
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
