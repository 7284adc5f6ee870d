"""The estimation experiment's scenarios and closed-loop runs (docs/estimation.md §7-8).

The scenario constants (the Acrobot's true friction and start, the disk-on-disk start, the noise
RMS, the estimator variants), one estimated closed loop (:func:`_run`) and its table row
(:func:`_row`: final estimate, time within 1%, outcome verdict), each scenario's runs of every
estimator with its figure (:func:`_scenario`), the paper's own adaptive laws from the same starts,
the known-friction references, the Acrobot's longer horizon and the no-excitation run.
"""

from __future__ import annotations

import os

import numpy as np

from idapbc.control.controllers.estimated import EstimatedController
from idapbc.experiments.common import CONVERGED_TOL
from idapbc.experiments.estimation_figures import _estimate_axis, _figure
from idapbc.model.systems.plant import Plant
from idapbc.sim import metrics as M
from idapbc.sim.runner import simulate
from idapbc.sim.stack import simulate_with_stack

R_TRUE = 2.0
ACROBOT_X0 = (np.pi, 0.0, 0.0, 0.0)
DISK_X0 = (0.0, 0.1, 0.0, 0.0)
#: Noise (RMS) on the estimator's measured q [rad] and p [momentum units], band 5-50 rad/s.
NOISE = {"sigma_q": 1e-3, "sigma_p": 1e-3}
VARIANTS = [("gradient", "ce", False), ("drem", "ce", False), ("drem", "ce", True), ("concurrent", "ce", False),
            ("drem", "composite", False)]


def _label(est, mode, ft):
    return f"{est}{' finite-time' if ft else ''} ({'CE' if mode == 'ce' else 'composite'})"


def _run(plant, ctrl, x0, t1, samples):
    xi0 = ctrl.default_xi0(x0=x0)  # filters consistent with x0 (the momentum-from-q chain starts at M q(0))
    if ctrl.estimator == "concurrent":
        sol, hist = simulate_with_stack(plant, ctrl, x0, t1, xi0=xi0)
    else:
        sol, hist = simulate(plant, ctrl, x0, t1, samples=samples, xi0=xi0), None
    out = ctrl.outputs(sol)
    est = out["finite_time_estimate"] if ctrl.finite_time else out["estimate"]
    return sol, est[:, 0], out[ctrl.estimator_object.excitation_name][:, 0], hist


def _within(t, est, true, rel=0.01):
    """First time after which |est - true| <= rel |true| for good (None if never)."""
    ok = np.abs(est - true) <= rel * abs(true)
    if not ok[-1]:
        return None
    bad = np.nonzero(~ok)[0]
    return float(t[bad[-1] + 1]) if bad.size else float(t[0])


def _settle(sol, q_e, angles, tol=CONVERGED_TOL):
    """First time after which max(|q - q_e|, |p|) stays <= tol (None if not at t1)."""
    err = np.maximum(M.error_norm(sol.q, q_e, angles), np.linalg.norm(sol.p, axis=1))
    if err[-1] > tol:
        return None
    bad = np.nonzero(err > tol)[0]
    return float(sol.t[bad[-1] + 1]) if bad.size else float(sol.t[0])


def _row(label, sol, est, exc, true, q_e, angles):
    from idapbc.analysis.outcome import classify

    err = float(M.error_norm(sol.q[-1:], q_e, angles)[0]) if sol.success else float("nan")
    verdict = classify(sol.t, sol.x, sol.Hd, q_e, angles, status=sol.status).verdict
    return {"estimator": label, "status": "success" if sol.success else sol.status.label, "outcome": verdict,
            "settled_from": _settle(sol, q_e, angles) if sol.success else None,
            "final_estimate": float(est[-1]),
            "relative_error": float(abs(est[-1] - true) / abs(true)), "within_1pct_from": _within(sol.t, est, true),
            "final_state_error": err, "final_momentum": float(np.linalg.norm(sol.p[-1])),
            "converged": bool(sol.success and M.converged(sol.q[-1], sol.p[-1], q_e, angles, CONVERGED_TOL)),
            "peak_excitation": float(np.nanmax(np.abs(exc)))}


def _scenario(name, design, base, plant, x0, t1, true, q_e, angles, samples, out_dir, theta_hat0=None,
              variants=VARIANTS):
    rows, curves, ctrls = [], [], {}
    for est, mode, ft in variants:
        ctrl = EstimatedController(design, base=base, mode=mode, estimator=est, finite_time=ft, theta_hat0=theta_hat0)
        ctrls[(est, mode, ft)] = ctrl
        sol, e, exc, _ = _run(plant, ctrl, x0, t1, samples)
        rows.append(_row(_label(est, mode, ft), sol, e, exc, true, q_e, angles))
        curves.append((_label(est, mode, ft), sol.t, e, exc, ctrl.estimator_object.excitation_name))
    symbol, unit = _estimate_axis(design, base, ctrl.uncertain_symbols[0].name)
    figs = _figure(f"{name.replace('_', '-')}: estimate {symbol} of each estimator (top), their excitation (below)",
                   curves, true, os.path.join(out_dir, f"estimation_{name}"), symbol=symbol, unit=unit)
    return rows, figs, ctrls


def _paper_law(design, base, plant, x0, t1, true, q_e, angles, samples, theta_hat0=None):
    """The paper's own adaptive law (Prop. 1 / Prop. 2) from the same start: its final estimate."""
    if base == "adaptive-friction":
        from idapbc.control.controllers.adaptive_friction import AdaptiveFriction

        ctrl = AdaptiveFriction(design)
    else:
        from idapbc.control.controllers.adaptive_potential import AdaptivePotential

        ctrl = AdaptivePotential(design, theta_hat0=theta_hat0)
    sol = simulate(plant, ctrl, x0, t1, samples=samples)
    est = sol.xi[:, 0]
    return _row(f"paper's law ({'Prop. 1' if base == 'adaptive-friction' else 'Prop. 2'})", sol, est,
                np.zeros_like(est), true, q_e, angles)


def _references(design, plant, x0, t1, true, q_e, angles, samples):
    """The same start with the friction known (docs/estimation.md §8.1): the CE law of
    Prop. 1 with its estimate clamped at the true value from t = 0 (the DREM-FT controller started
    at r_hat = r, whose estimate then never moves), and plain IDA-PBC, which ignores the friction."""
    from idapbc.control.controllers.classical import IDAPBC

    out = []
    ctrl = EstimatedController(design, base="adaptive-friction", estimator="drem", theta_hat0=[true])
    sol, e, exc, _ = _run(plant, ctrl, x0, t1, samples)
    out.append(_row("known friction: Prop. 1 law with r_hat = r from t = 0", sol, e, exc, true, q_e, angles))
    sol = simulate(plant, IDAPBC(design), x0, t1, samples=samples)
    out.append(_row("plain IDA-PBC (friction uncompensated)", sol, np.full(sol.t.shape, np.nan), np.zeros(sol.t.shape),
                    true, q_e, angles))
    return out


def _long_horizon(design, plant, x0, t1, true, q_e, angles, samples, ctrl=None, tol=CONVERGED_TOL):
    """The Acrobot swing-up start run for longer (``t1`` > 20 s): the finite-time DREM loop (``ctrl``,
    the scenario's own if given) and the loop with the friction known (Prop. 1's CE law with r_hat = r from
    t = 0), the state error at 20 s / t1 and the time from which it stays <= tol; plus the slowest
    eigenvalue of the known-friction loop (= frictionless IDA-PBC with the paper's gains, linearised at
    q_e: ``robustness.linearise``) and the time ``20 + ln(err(20) / tol) / |lambda|`` that mode predicts."""
    from idapbc.analysis.robustness import linearise
    from idapbc.control.controllers.classical import IDAPBC

    if ctrl is None:
        ctrl = EstimatedController(design, base="adaptive-friction", estimator="drem", finite_time=True)
    known = EstimatedController(design, base="adaptive-friction", estimator="drem", theta_hat0=[true])
    eig = np.asarray(linearise(IDAPBC(design), Plant.of(design.system))["eigenvalues"], dtype=complex)
    slow = float(eig.real[np.argmax(eig.real)])
    rows = []
    for label, c in (("drem finite-time (CE), r_hat(0) = 0", ctrl), ("known friction: Prop. 1 law with r_hat = r", known)):
        sol, e, _, _ = _run(plant, c, x0, t1, samples)
        err = np.maximum(M.error_norm(sol.q, q_e, angles), np.linalg.norm(sol.p, axis=1))
        e20 = float(np.interp(20.0, sol.t, err))
        rows.append({"loop": label, "t1": t1, "status": "success" if sol.success else sol.status.label,
                     "err_20": e20, "err_t1": float(err[-1]), "settled_from": _settle(sol, q_e, angles, tol),
                     "final_estimate": float(e[-1]),
                     "predicted_settle": 20.0 + float(np.log(max(e20, tol) / tol)) / abs(slow) if slow < 0 else None})
    return {"t1": t1, "tol": tol, "slowest_eigenvalue": slow, "time_constant": 1.0 / abs(slow) if slow < 0 else None,
            "eigenvalues": [[float(v.real), float(v.imag)] for v in eig], "rows": rows}


def _no_excitation(design, base, plant, q_e, t1, true, samples, theta_hat0=None, ctrl=None):
    if ctrl is None:  # the finite-time DREM controller (pass the scenario's own to reuse its compiled loop)
        ctrl = EstimatedController(design, base=base, estimator="drem", finite_time=True, theta_hat0=theta_hat0)
    x0 = list(q_e) + [0.0] * len(q_e)
    sol, e, exc, _ = _run(plant, ctrl, x0, t1, samples)
    return {"x0": x0, "final_estimate": float(e[-1]), "initial_estimate": float(e[0]), "true": true,
            "max_abs_Delta": float(np.max(np.abs(exc))), "status": sol.status.value}
