"""Experiment: estimates that converge (docs/estimation.md): DREM, gradient and concurrent learning.

Scenarios (docs/estimation.md §7):
* Acrobot swing-up, plant friction r = 2, x0 = (pi, 0, 0, 0), r_hat(0) = 0, t1 = 20 s;
* disk-on-disk, true theta = 0.0476766, x0 = (0, 0.1, 0, 0) (experiments/disk_on_disk.X0),
  theta_hat(0) = theta / 2, t1 = 60 s;
* the same with band-limited measurement noise on the estimator's q, p (estimation.noise), a few seeds;
* no excitation: start at rest at q_e.
Every estimator runs with the library defaults (eps = 1e-6, lambda = 5, gamma = 1, a = 1, mu = 0.05):
no gain is chosen per scenario.
"""

from __future__ import annotations

import os
import time

import numpy as np

from idapbc.control.controllers.estimated import EstimatedController
from idapbc.control.estimation.noise import NoiseModel, regressor_noise_floor
from idapbc.core.fileio import atomic_write_text
from idapbc.design.acrobot import acrobot_design
from idapbc.design.disk_on_disk import disk_on_disk_design
from idapbc.errors import GainError
from idapbc.experiments.common import CONVERGED_TOL, md_table, progress_step, sanitize, write_json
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


#: Axis label (mathtext, with its unit) of each estimator's excitation signal.  The estimators use the
#: normalised regressor Phi_f / m, m^2 = eps + |Phi_f|^2 (idapbc.control.estimation.estimators), which is
#: dimensionless: det(Phi_f^T Phi_f) and lambda_min(S) are pure numbers, Delta = Phi_e, the filtered
#: integral of phi phi^T, is in seconds.
EXCITATION_LABELS = {"Delta": r"DREM $|\Delta|$ [s]",
                     "det(Phi_f^T Phi_f)": r"gradient $\det(\bar\Phi_f^\top \bar\Phi_f)$ [1]",
                     "lambda_min(S)": r"concurrent $\lambda_{\min}(S)$ [1]", "det(S)": r"concurrent $\det S$ [1]"}
_LINES = ("-", "--", "-.", (0, (1, 1)), (0, (5, 1, 1, 1)))


def _estimate_axis(design, base, name: str) -> tuple[str, str]:
    """(mathtext symbol, unit) of the estimated parameter: the friction r (eq. 13) or a potential parameter."""
    from idapbc.analysis.plotting import math_label, quantity_units

    if base == "adaptive-friction":
        return r"$\hat r$", quantity_units(design.system)["friction"][0]
    unit = next((p.unit for p in design.system.parameters if p.name == name), "1")
    return math_label(f"{name}_hat"), unit


def _figure(title, curves, true, path, exc_label="excitation", *, symbol="estimate", unit="1"):
    """The estimate of every estimator against the true value (top, in the parameter's unit), and
    beneath one log-scale panel per kind of excitation signal (:data:`EXCITATION_LABELS`); one
    legend below the panels.  ``curves``: (label, t, estimate, excitation[, excitation name]).
    Writes ``path + ".png"`` and the vector copy ``path + ".pdf"``; returns both names."""
    from idapbc.analysis.plotting import legend_below, reference_line, save_figure, subplots

    kinds = list(dict.fromkeys(c[4] if len(c) > 4 else exc_label for c in curves))
    fig, axes = subplots(1 + len(kinds), 1, figsize=(7.5, 3.0 + 1.7 * len(kinds)), sharex=True, squeeze=False,
                         gridspec_kw={"height_ratios": [1.6] + [1.0] * len(kinds)})
    axes = axes[:, 0]
    for k, c in enumerate(curves):
        label, t, est, exc = c[:4]
        line = dict(color=f"C{k % 10}", ls=_LINES[k % len(_LINES)], lw=1.3)
        axes[0].plot(t, est, label=label, **line)
        ax = axes[1 + kinds.index(c[4] if len(c) > 4 else exc_label)]
        ax.semilogy(t, np.maximum(np.abs(exc), 1e-12), label=label, **line)
    reference_line(axes[0], true, f"true value {true:.4g} {unit}")
    axes[0].set_ylabel(f"{symbol} [{unit}]")
    axes[0].set_title(title, fontsize=10)
    for ax, kind in zip(axes[1:], kinds):
        ax.set_ylim(1e-10, None)
        ax.set_ylabel(EXCITATION_LABELS.get(kind, kind), fontsize=9)
    axes[-1].set_xlabel("$t$ [s]")
    for a in axes:
        a.grid(True, alpha=0.3)
    legend_below(fig, axes, ncols=2)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    save_figure(fig, path + ".png")
    return [path + ".png", path + ".pdf"]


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


def _filter_label(order: int, q_momentum: bool) -> str:
    return ("first-order filter" if order == 1 else f"filter order {order}") + (", momentum from q" if q_momentum else "")


def _q_momentum_ok(design):
    """Whether this design's regression admits ``q_momentum`` (constant M, p-free regression)."""
    from idapbc.errors import ParametrisationError

    try:
        EstimatedController(design, base="adaptive-potential", filter_order=2, q_momentum=True)
    except (ParametrisationError, GainError):
        return False
    return True


def _noise_study(design, base, plant, x0, t1, true, seeds, samples, theta_hat0=None, quick=False, full=True):
    """Default eps (1e-6) and eps at the regressor's noise floor (``regressor_noise_floor``), first-order
    filters; then, at the floor, the second-order filter (``filter_order=2``) and, where the regression
    allows it (constant M, no p in a or Phi), the momentum taken from q (``q_momentum``; §2.1)."""
    out = {}
    ref = EstimatedController(design, base=base, theta_hat0=theta_hat0)
    floor = regressor_noise_floor(ref.estimator_object.regression, NoiseModel(**NOISE), design.q_e, ref.subs())
    cases = [("drem", True, 1e-6, 1, False), ("drem", False, 1e-6, 1, False), ("gradient", False, 1e-6, 1, False),
             ("drem", True, floor, 1, False), ("gradient", False, floor, 1, False), ("drem", True, floor, 2, False)]
    if base != "adaptive-friction" and _q_momentum_ok(design):
        cases.append(("drem", True, floor, 2, True))
    # quick: finite-time DREM at the floor, first-order and (where it applies) momentum from q
    quick_cases = [c for c in cases if c[2] == floor and c[0] == "drem" and (c[3] == 1 or c[4])]
    for est, ft, eps, order, qm in (cases if full and not quick else quick_cases):
        finals = []
        for seed in seeds:
            ctrl = EstimatedController(design, base=base, estimator=est, finite_time=ft, theta_hat0=theta_hat0,
                                       noise=NoiseModel(seed=seed, **NOISE), eps=eps, filter_order=order, q_momentum=qm)
            sol, e, _, _ = _run(plant, ctrl, x0, t1, samples)
            finals.append(float(e[-1]) if sol.success else float("nan"))
        f = np.asarray(finals)
        key = _label(est, "ce", ft) + f", eps = {eps:.3g}" + ("" if order == 1 and not qm else
                                                              f", {_filter_label(order, qm)}")
        out[key] = {"eps": eps, "filter_order": order, "q_momentum": qm, "finals": finals,
                    "bias": float(np.nanmean(f) - true), "relative_bias": float((np.nanmean(f) - true) / true),
                    "spread_std": float(np.nanstd(f)), "seeds": list(seeds),
                    "sigma_q": NOISE["sigma_q"], "sigma_p": NOISE["sigma_p"]}
    return out


def noise_levels(sigmas=(3e-4, 1e-3, 3e-3), seeds=tuple(range(8)), lams=(5.0, 1.0), t1=60.0, samples=601,
                 extra=((1e-3, 0.0, 5.0), (0.0, 1e-3, 5.0)), mu=0.05, filters=((1, False),)):
    """Disk-on-disk, finite-time DREM (CE), theta_hat(0) = theta/2: the final relative estimate error
    over ``seeds`` for each noise RMS sigma (on q and p alike) and filter bandwidth lambda, with eps
    at the regressor's noise floor (``regressor_noise_floor``, at least the default 1e-6); ``extra``:
    (sigma_q, sigma_p, lambda) cases that attribute the error to the q or the p channel; ``mu``: the
    finite-time threshold (0.5 bounds the noise amplification 1/(1 - w) by 2; docs/estimation.md §8.2).
    ``filters``: (filter_order, q_momentum) pairs, each run on every case (docs/estimation.md §2.1).
    Each entry: mean (the bias), std over seeds (ddof 1), its standard error, RMS, and the values."""
    dd = disk_on_disk_design()
    dp = Plant.of(dd.system)
    theta = float(dp.value("theta"))
    ref = EstimatedController(dd, base="adaptive-potential", theta_hat0=[theta / 2])
    out = []
    cases = [(s_, s_, lam) for s_ in sigmas for lam in lams] + list(extra)
    for (sq, sp_, lam), (order, qm) in [(c, f) for f in filters for c in cases]:
        rel, rel_drem, w_end = [], [], []
        for seed in seeds:
            nm = NoiseModel(sigma_q=sq, sigma_p=sp_, seed=seed)
            eps = max(regressor_noise_floor(ref.estimator_object.regression, nm, dd.q_e, ref.subs()), 1e-6)
            c = EstimatedController(dd, base="adaptive-potential", theta_hat0=[theta / 2], noise=nm, eps=eps, lam=lam,
                                    mu=mu, filter_order=order, q_momentum=qm)
            sol = simulate(dp, c, DISK_X0, t1, samples=samples, xi0=c.default_xi0(x0=DISK_X0))
            o = c.outputs(sol)
            ok = sol.success
            rel.append(float(o["finite_time_estimate"][-1, 0] / theta - 1) if ok else float("nan"))
            rel_drem.append(float(o["estimate"][-1, 0] / theta - 1) if ok else float("nan"))
            # w = exp(-gamma int Delta^2): theta_FT's noise amplification is 1 / (1 - w)
            w_end.append(float(sol.xi[-1, c.state_symbols.index(c.estimator_object.w[0])]) if ok else float("nan"))
        f = np.asarray(rel)
        sd = float(np.nanstd(f, ddof=1)) if f.size > 1 else float("nan")
        out.append({"sigma_q": sq, "sigma_p": sp_, "lam": lam, "mu": mu, "eps": eps, "filter_order": order,
                    "q_momentum": qm, "seeds": list(seeds), "rel_final": rel,
                    "rel_drem_final": rel_drem, "w_final": w_end, "mean": float(np.nanmean(f)), "std": sd,
                    "se": sd / np.sqrt(np.sum(np.isfinite(f))), "rms": float(np.sqrt(np.nanmean(f ** 2)))})
    return out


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


#: Progress stages of :func:`run` (one more with ``noise_levels``).
STAGES = 5


def run(out_dir: str, quick: bool = False, link_prefix: str = "", *, noise_levels_study: bool = False,
        progress=None) -> dict:
    """Run the study, write figures, ``metrics.json`` and ``estimation.md`` into ``out_dir``.

    The noise study runs finite-time DREM with eps at the regressor's noise floor (and, where the
    regression allows it, the momentum taken from q) over 4 seeds.  ``noise_levels_study``: every
    noise-study setting (default eps, gradient, the second-order filter) and the estimate error
    against the noise level, lambda and the filters over 8 seeds (:func:`noise_levels`, about 230
    closed loops, each compiled anew: about 20 minutes on a 2-core machine); ``idapbc reproduce
    estimation --noise-levels`` runs it.
    ``progress``: advanced by one per stage (:data:`STAGES`, plus one with ``noise_levels_study``).

    Returns the numbers plus ``claims`` (rows: id, statement, where, measured, verdict, why),
    ``figures`` (names in ``out_dir``) and ``markdown``, the report section, whose figure links are
    ``link_prefix + name`` (e.g. ``"estimation/"`` when the report sits one directory above)."""
    started = time.time()
    os.makedirs(out_dir, exist_ok=True)
    seeds = (0, 1, 2, 3) if noise_levels_study else (0, 1)
    ad = acrobot_design()
    ap = Plant.of(ad.system, friction=R_TRUE)
    dd = disk_on_disk_design()
    dp = Plant.of(dd.system)
    theta = float(dp.value("theta"))
    t_a, t_d = 20.0, (30.0 if quick else 60.0)
    # quick: the default (finite-time DREM) and the paper's kind (gradient); the full run has all five
    variants = [VARIANTS[2], VARIANTS[0]] if quick else VARIANTS
    res: dict = {"settings": {"acrobot": {"x0": list(ACROBOT_X0), "r": R_TRUE, "r_hat0": 0.0, "t1": t_a},
                              "disk_on_disk": {"x0": list(DISK_X0), "theta": theta, "theta_hat0": theta / 2, "t1": t_d},
                              "noise": NOISE | {"band_rad_s": [5.0, 50.0], "modes": 8}, "quick": quick,
                              "gains": "library defaults: eps=1e-6, lam=5, gamma=1, a=1, mu=0.05"}}
    figs = []
    res["acrobot"], f, ca = _scenario("acrobot", ad, "adaptive-friction", ap, ACROBOT_X0, t_a, R_TRUE, ad.q_e,
                                  ad.system.angles, 401, out_dir, variants=variants)
    figs += f
    progress_step(progress, "estimation: Acrobot estimators")
    res["disk_on_disk"], f, cd = _scenario("disk_on_disk", dd, "adaptive-potential", dp, DISK_X0, t_d, theta, dd.q_e,
                                       dd.system.angles, 601, out_dir, theta_hat0=[theta / 2], variants=variants)
    figs += f
    progress_step(progress, "estimation: disk-on-disk estimators")
    res["noise"] = {
        "acrobot": _noise_study(ad, "adaptive-friction", ap, ACROBOT_X0, t_a, R_TRUE, seeds, 201, quick=quick,
                                full=noise_levels_study),
        "disk_on_disk": _noise_study(dd, "adaptive-potential", dp, DISK_X0, t_d, theta, seeds, 201,
                                     theta_hat0=[theta / 2], quick=quick, full=noise_levels_study),
    }
    progress_step(progress, f"estimation: noise study ({len(seeds)} seeds)")
    res["paper_law"] = {
        "acrobot": _paper_law(ad, "adaptive-friction", ap, ACROBOT_X0, t_a, R_TRUE, ad.q_e, ad.system.angles, 401),
        "disk_on_disk": _paper_law(dd, "adaptive-potential", dp, DISK_X0, t_d, theta, dd.q_e, dd.system.angles, 601,
                                   theta_hat0=[theta / 2]),
    }
    res["references"] = {"acrobot": _references(ad, ap, ACROBOT_X0, t_a, R_TRUE, ad.q_e, ad.system.angles, 401)}
    res["long_horizon"] = {"acrobot": _long_horizon(ad, ap, ACROBOT_X0, 40.0, R_TRUE, ad.q_e, ad.system.angles,
                                                    801 if quick else 4001,
                                                    ctrl=ca.get(("drem", "ce", True)))}
    progress_step(progress, "estimation: the paper's laws, references, longer horizon")
    res["no_excitation"] = {
        "acrobot": _no_excitation(ad, "adaptive-friction", ap, ad.q_e, 10.0, R_TRUE, 401,
                                  ctrl=ca.get(("drem", "ce", True))),
        "disk_on_disk": _no_excitation(dd, "adaptive-potential", dp, dd.q_e, 10.0, theta, 601, theta_hat0=[theta / 2],
                                       ctrl=cd.get(("drem", "ce", True))),
    }
    progress_step(progress, "estimation: no excitation")
    if noise_levels_study:  # bias and spread against the noise level and lambda (docs/estimation.md §8), then the filters of §2.1
        res["noise_levels"] = noise_levels() + noise_levels(lams=(5.0,), extra=((0.0, 1e-3, 5.0),),
                                                            filters=((2, False), (2, True)))
        progress_step(progress, "estimation: noise levels (8 seeds)")
    res["figures"] = [os.path.basename(p) for p in figs]
    res["claims"] = claims(res)
    res["elapsed_s"] = time.time() - started
    write_json(os.path.join(out_dir, "metrics.json"), sanitize(res))  # NaN (no estimate, failed run) -> null
    atomic_write_text(os.path.join(out_dir, "estimation.md"), report_markdown(res))
    res["markdown"] = report_markdown(res, link_prefix)
    return res


def _slug(text: str) -> str:
    return "-".join("".join(c if c.isalnum() else " " for c in text.lower()).split())


def claims(res: dict) -> list[dict]:
    """Claims rows ``{id, statement, where, measured, verdict, why, estimator}`` (the report's format).

    "The estimate converges to the true value": the paper's laws (Props. 1, 2) and each idapbc
    estimator; then the noise study (bias within 1%) and the no-excitation run (no learning)."""
    out = []
    for sysname, true in (("acrobot", R_TRUE), ("disk_on_disk", res["settings"]["disk_on_disk"]["theta"])):
        tl = res["settings"][sysname]["t1"]
        sym = "r_hat -> r" if sysname == "acrobot" else "theta_hat -> theta"
        statement = (f"{sysname}: the estimate converges to the true value ({sym} = {true:.6g}, within 1% by "
                     f"t1 = {tl:g} s)")
        rows = ([res["paper_law"][sysname]] if "paper_law" in res else []) + list(res[sysname])
        for row in rows:
            paper = row["estimator"].startswith("paper")
            ok = row["within_1pct_from"] is not None and row["within_1pct_from"] <= tl and row["status"] == "success"
            conv = row["converged"]
            good = ok  # the states' convergence is its own claim row (below)
            if paper:
                why = ("regulation gives no persistent excitation: (q_e, 0, any estimate) is an equilibrium, so the "
                       "estimate stops wherever the transient leaves it")
            elif good:
                why = ("the transient excites the regressor over an interval; finite-time DREM needs only gamma int "
                       "Delta^2 >= -ln(1 - mu), concurrent learning keeps the informative points"
                       if ("finite-time" in row["estimator"] or "concurrent" in row["estimator"]) else
                       "the excitation lasts long enough for the exponential error decay")
            elif not ok:
                why = ("interval excitation only: e(t) = e(0) exp(-gamma int Delta^2) keeps a fraction of the initial "
                       "error once the regressor dies" if "drem" in row["estimator"] else
                       "the regressor dies with the motion before the error has decayed")
            else:  # pragma: no cover - good == ok
                why = ""
            out.append({
                "id": f"estimation-{_slug(sysname)}-{_slug(row['estimator'])}",
                "statement": statement,
                "where": ("paper Prop. 1, eq. 21 (r_hat -> r)" if sysname == "acrobot" else
                          "paper Prop. 2, eq. 36 (theta_hat -> theta)") if paper else
                         "idapbc.control.estimation (docs/estimation.md §3)",
                "estimator": row["estimator"],
                "measured": f"{row['estimator']}: final {row['final_estimate']:.6g} (true {true:.6g}, rel. error "
                            f"{row['relative_error']:.2e}), within 1% from t = {_fmt_t(row['within_1pct_from'])}, "
                            f"final state error {row['final_state_error']:.3g} (converged: {conv})",
                "verdict": "reproduced" if good else "not reproduced",
                "why": why})
        refs = res.get("references", {}).get(sysname)
        if refs:
            out.append(_states_claim(sysname, res, refs))
        noise = res.get("noise", {}).get(sysname, {})
        if noise:
            first = {k: v for k, v in noise.items() if v.get("filter_order", 1) == 1 and not v.get("q_momentum")}
            best = min(first.items(), key=lambda kv: abs(kv[1]["relative_bias"]))  # first-order filters of p
            within = abs(best[1]["relative_bias"]) <= 0.01
            out.append({"id": f"estimation-{_slug(sysname)}-noise", "statement":
                        f"{sysname}: under band-limited (5-50 rad/s) measurement noise of RMS {NOISE['sigma_q']:g} rad on q "
                        f"and {NOISE['sigma_p']:g} on p, with first-order filters, the estimate is unbiased to 1%", "where": "docs/estimation.md §8 (noise study)", "estimator": best[0],
                        "measured": f"best of {len(first)} first-order settings, {best[0]}: bias {100 * best[1]['relative_bias']:+.2f}%, "
                                    f"spread {100 * best[1]['spread_std'] / true:.2f}% over seeds {best[1]['seeds']} "
                                    f"(std. error of the bias ~{100 * best[1]['spread_std'] / true / np.sqrt(len(best[1]['seeds'])):.2g}%)",
                        "verdict": "reproduced" if within else "not reproduced",
                        "why": "eps at the regressor's noise floor stops learning from noise once the motion dies"
                               + ("" if within else "; not within 1% under this noise" if sysname != "disk_on_disk" else
                                  "; but the p noise enters y = lambda (p - p_f) - a_f at about the size of the signal "
                                  "Phi_f theta (SNR ~ 1): a seed-to-seed spread with a heavy tail, not an "
                                  f"errors-in-variables bias ({_q_only_text(res)}; docs/estimation.md §8.2); see the "
                                  "momentum-from-q row")})
            for key, v in noise.items():
                if v.get("filter_order", 1) == 1 and not v.get("q_momentum"):
                    continue
                out.append(_noise_row(sysname, key, v, true, f"estimation-{_slug(sysname)}-noise-{_slug(_filter_label(v['filter_order'], v['q_momentum']))}"))
        if sysname == "disk_on_disk":
            for r in res.get("noise_levels", []):
                out.append(_noise_level_row(r))
        lh = res.get("long_horizon", {}).get(sysname)
        if lh:
            out.append(_long_horizon_claim(sysname, lh, res))
        ne = res.get("no_excitation", {}).get(sysname)
        if ne:
            still = ne["max_abs_Delta"] == 0.0 and ne["final_estimate"] == ne["initial_estimate"]
            out.append({"id": f"estimation-{_slug(sysname)}-no-excitation", "statement":
                        f"{sysname}: at rest at q_e nothing is learnt (no excitation, Delta = 0)",
                        "where": "docs/estimation.md §8 (no excitation: identifiability)", "estimator": "drem finite-time (CE)",
                        "measured": f"estimate {ne['initial_estimate']:.6g} -> {ne['final_estimate']:.6g} (true "
                                    f"{ne['true']:.6g}), max |Delta| = {ne['max_abs_Delta']:.3g}",
                        "verdict": "reproduced" if still else "not reproduced",
                        "why": "the regressor vanishes at rest (G^T M^-1 p = 0 for friction, F(q_e) = 0 for theta)"})
    return out


def _q_only_text(res) -> str:
    """The q-only noise case of the noise-level study, as measured in this run (if it ran)."""
    row = next((r for r in res.get("noise_levels", []) if r["sigma_p"] == 0 and r["sigma_q"] > 0
                and r.get("filter_order", 1) == 1 and not r.get("q_momentum")), None)
    if row is None:
        return "the q-only noise case is in the noise-level study, reproduce estimation --noise-levels"
    return f"q-only noise: {100 * row['mean']:+.1f}% over {len(row['seeds'])} seeds"


def _noise_row(sysname, key, v, true, rid) -> dict:
    """Claims row of one noise-study setting (its noise size, filter and eps stated)."""
    n = len(v["seeds"])
    rel_sd = v["spread_std"] / true
    within = abs(v["relative_bias"]) <= 0.01
    return {"id": rid, "statement": f"{sysname}: under band-limited (5-50 rad/s) measurement noise of RMS "
            f"{v['sigma_q']:g} rad on q and {v['sigma_p']:g} on p, with the {_filter_label(v['filter_order'], v['q_momentum'])}, "
            "the estimate is unbiased to 1%", "where": "docs/estimation.md §2.1 (noise study)",
            "estimator": key,
            "measured": f"{key}: bias {100 * v['relative_bias']:+.2f}%, spread {100 * rel_sd:.2f}% over seeds "
                        f"{v['seeds']} (std. error of the bias ~{100 * rel_sd / np.sqrt(max(n, 1)):.2g}%)",
            "verdict": "reproduced" if within else "not reproduced",
            "why": ("momentum from q: p = d/dt (M q) with constant M, so the p noise does not enter the regression at all"
                    if v["q_momentum"] else
                    "the second-order filter removes p's direct feedthrough into y, but the estimate's error comes from "
                    "the noise near the bottom of its band (~lambda), which both filters pass (docs/estimation.md §2.1)")
            + ("" if within else "; not within 1% under this noise")}


def _noise_level_row(r) -> dict:
    """Claims row of one ``noise_levels`` entry (noise size, lambda, filter stated)."""
    fl = _filter_label(r.get("filter_order", 1), r.get("q_momentum", False))
    ok = abs(r["mean"]) <= 0.01
    return {"id": f"estimation-disk-on-disk-noise-level-q{r['sigma_q']:g}-p{r['sigma_p']:g}-lam{r['lam']:g}-"
                  + _slug(fl),
            "statement": f"disk_on_disk: under band-limited (5-50 rad/s) noise of RMS {r['sigma_q']:g} rad on q and "
                         f"{r['sigma_p']:g} on p (lambda = {r['lam']:g} rad/s, {fl}, eps at the noise floor "
                         f"{r['eps']:.2g}) the finite-time DREM estimate is unbiased to 1%",
            "where": "docs/estimation.md §8.2 (noise study)", "estimator": "drem finite-time (CE)",
            "measured": f"mean rel. error {100 * r['mean']:+.2f}% (std. error {100 * r['se']:.2g}%), std over seeds "
                        f"{100 * r['std']:.2f}%, RMS {100 * r['rms']:.2f}% (n = {len(r['seeds'])} seeds)",
            "verdict": "reproduced" if ok else "not reproduced",
            "why": "noise-free momentum path (p from q)" if r.get("q_momentum") else
                   ("the p noise in y near lambda, the finite-time amplification 1/(1 - w) and the CE loop "
                    "(docs/estimation.md §8.2)" if not ok else "within 1% at this noise level")}


def _long_horizon_claim(sysname, lh, res=None) -> dict:
    """The states claim over a longer horizon (additional row; the 20 s row stays)."""
    ft = next((r for r in (res or {}).get(sysname, []) if "finite-time" in r["estimator"]), None)
    est_from = None if ft is None else ft.get("within_1pct_from")
    main, known = lh["rows"][0], lh["rows"][1]
    ok = (main["settled_from"] is not None and known["settled_from"] is not None
          and main["settled_from"] <= known["settled_from"] + 1.0)

    def d(r):
        return (f"{r['loop']}: err(20 s) {r['err_20']:.3g}, err({lh['t1']:g} s) {r['err_t1']:.2g}, within "
                f"{lh['tol']:g} from t = {_fmt_t(r['settled_from'])} (slowest-mode prediction "
                f"{_fmt_t(r['predicted_settle'])})")
    return {"id": f"estimation-{_slug(sysname)}-states-converged-{lh['t1']:g}s", "statement":
            f"{sysname}: run to t1 = {lh['t1']:g} s, the states with the estimator converge to within {lh['tol']:g} "
            "no more than 1 s after the same loop with the friction known (the paper's gains)",
            "where": "docs/estimation.md §8.1.1 (longer horizon)", "estimator": main["loop"],
            "measured": "; ".join(d(r) for r in (main, known)) + f"; known-friction loop's slowest eigenvalue "
                        f"{lh['slowest_eigenvalue']:.3f} s^-1 (time constant {lh['time_constant']:.2f} s)",
            "verdict": "reproduced" if ok else "not reproduced",
            "why": (f"the paper's gains settle the Acrobot from (pi, 0, 0, 0) with time constant {lh['time_constant']:.2f} s: "
                    f"err(20 s) = {known['err_20']:.3g} even with the friction known, so 0.01 is reached only at "
                    f"{_fmt_t(known['settled_from'])}; the estimator adds {_fmt_t((main['settled_from'] or float('nan')) - (known['settled_from'] or float('nan')))}"
                    + (f" (its estimate is within 1% from t = {_fmt_t(est_from)})" if est_from is not None else "")
                    + ". Gains and tolerance unchanged.")}


def _states_claim(sysname, res, refs) -> dict:
    """Done-when 1 for the Acrobot (docs/estimation.md §8.1) also asks for the states converged (the outcome module's
    tolerance) at t1; the rows with the friction known say whether the paper's controller can."""
    tl = res["settings"][sysname]["t1"]
    main = next((r for r in res[sysname] if "finite-time" in r["estimator"]), res[sysname][0])
    known = refs[0]
    conv = main["outcome"] == "converged"

    def desc(r):
        return (f"{r['estimator']}: final state error {r['final_state_error']:.3g}, verdict {r['outcome']}, "
                f"within {CONVERGED_TOL:g} from t = {_fmt_t(r['settled_from'])}")

    why = ("the estimate is exact from t = " + _fmt_t(main["within_1pct_from"]) + ", and the loop with the friction "
           "known (Prop. 1's law with r_hat = r from t = 0) is itself not within the tolerance at t1: the paper's gains "
           "settle the Acrobot from (pi, 0, 0, 0) more slowly than that (" + _slow_text(res, sysname) + "; docs/estimation.md "
           "§8.1); the estimator adds only its own short transient") if not conv and         known["outcome"] != "converged" else ("the estimator's transient delays convergence: the known-friction loop "
                                              "converges" if not conv else "states converged at t1")
    return {"id": f"estimation-{_slug(sysname)}-states-converged", "statement":
            f"{sysname}: with the estimator the states converge (|q - q_e|, |p| <= {CONVERGED_TOL:g}, the outcome "
            f"module's tolerance) by t1 = {tl:g} s", "where": "docs/estimation.md §8.1",
            "estimator": main["estimator"], "measured": "; ".join(desc(r) for r in [main] + list(refs)),
            "verdict": "reproduced" if conv else "not reproduced", "why": why}


def _slow_text(res, sysname) -> str:
    lh = res.get("long_horizon", {}).get(sysname)
    if not lh:
        return "see the longer-horizon row"
    k = lh["rows"][1]
    return (f"known-friction loop: slowest eigenvalue {lh['slowest_eigenvalue']:.3f} s^-1, time constant "
            f"{lh['time_constant']:.2f} s, within {lh['tol']:g} from t = {_fmt_t(k['settled_from'])} in a "
            f"{lh['t1']:g} s run")


def _fmt_t(t):
    return "never" if t is None or (isinstance(t, float) and np.isnan(t)) else f"{t:.3g} s"


def report_markdown(res: dict, link_prefix: str = "") -> str:
    s = res["settings"]
    lines = ["## Estimates that converge (DREM, gradient, concurrent learning)", "",
             f"Gains: {s['gains']} (the same for every scenario). Noise model: band-limited sum of 8 sinusoids "
             f"per channel in 5-50 rad/s, RMS {NOISE['sigma_q']:g} rad on q and {NOISE['sigma_p']:g} on p, on the "
             "estimator's inputs only (docs/estimation.md §6).", ""]
    true_of = {"acrobot": s["acrobot"]["r"], "disk_on_disk": s["disk_on_disk"]["theta"]}
    for sysname, title in (("acrobot", f"Acrobot, r = {s['acrobot']['r']:g}, x0 = (pi, 0, 0, 0), t1 = {s['acrobot']['t1']:g} s"),
                           ("disk_on_disk", f"Disk-on-disk, theta = {s['disk_on_disk']['theta']:.7g}, x0 = "
                            f"{tuple(s['disk_on_disk']['x0'])}, theta_hat(0) = theta/2, t1 = {s['disk_on_disk']['t1']:g} s")):
        lines += [f"### {title}", ""]
        png = f"estimation_{sysname}.png"
        if png in res.get("figures", []):
            lines += [f"![{sysname}: estimate against the true value, excitation beneath]({link_prefix}{png})", ""]
        rows = [[r["estimator"], r["status"], r["final_estimate"], r["relative_error"], r["within_1pct_from"],
                 r["final_state_error"], r.get("outcome"), r.get("settled_from"), r["peak_excitation"]]
                for r in list(res[sysname]) + list(res.get("references", {}).get(sysname, []))]
        lines.append(md_table(["estimator", "status", "final estimate", "rel. error", "within 1% from [s]",
                               "final state error", f"outcome (tol {CONVERGED_TOL:g})",
                               f"within {CONVERGED_TOL:g} from [s]", "peak excitation"], rows))
        lines += ["", f"Noise study (seeds {res['noise'][sysname][next(iter(res['noise'][sysname]))]['seeds']}):", ""]
        rows = [[k, v.get("sigma_q", NOISE["sigma_q"]), v.get("sigma_p", NOISE["sigma_p"]), v["bias"],
                 v["relative_bias"], v["spread_std"], v["spread_std"] / true_of[sysname]]
                for k, v in res["noise"][sysname].items()]
        lines.append(md_table(["estimator, eps, filter", "noise RMS on q [rad]", "noise RMS on p", "bias",
                               "relative bias", "spread (std)", "relative spread"], rows))
        lh = res.get("long_horizon", {}).get(sysname)
        if lh:
            lines += ["", f"Longer horizon (t1 = {lh['t1']:g} s; the 20 s rows above are the main criterion): state error "
                      f"max(|q - q_e|, |p|); the known-friction loop's slowest eigenvalue is "
                      f"{lh['slowest_eigenvalue']:.3f} s^-1 (time constant {lh['time_constant']:.2f} s), paper's gains "
                      "unchanged:", "",
                      md_table(["loop", "err at 20 s", f"err at {lh['t1']:g} s", f"within {lh['tol']:g} from [s]",
                                "slowest-mode prediction [s]", "final estimate"],
                               [[r["loop"], r["err_20"], r["err_t1"], r["settled_from"], r["predicted_settle"],
                                 r["final_estimate"]] for r in lh["rows"]])]
        ne = res["no_excitation"][sysname]
        lines += ["", f"No excitation (at rest at q_e): estimate {ne['initial_estimate']:.6g} -> {ne['final_estimate']:.6g} "
                  f"(true {ne['true']:.6g}); max |Delta| = {ne['max_abs_Delta']:.3g}: the regressor vanishes at rest "
                  "(Phi = 0 at p = 0 for friction, F(q_e) = 0 for theta), so Delta stays 0 and nothing is learnt.", ""]
    if res.get("noise_levels"):
        lines += ["### Disk-on-disk: final estimate error against the noise level (finite-time DREM, eps at the "
                  "noise floor)", "",
                  md_table(["sigma_q", "sigma_p", "lambda [rad/s]", "filter", "eps", "mean rel. error (bias)",
                            "std over seeds", "std. error of the mean", "RMS", "seeds"],
                           [[r["sigma_q"], r["sigma_p"], r["lam"],
                             _filter_label(r.get("filter_order", 1), r.get("q_momentum", False)), r["eps"], r["mean"],
                             r["std"], r["se"], r["rms"], len(r["seeds"])] for r in res["noise_levels"]]), ""]
    if "paper_law" in res:
        lines += ["### The paper's adaptive laws from the same starts", "",
                  md_table(["system", "law", "final estimate", "rel. error", "within 1% from [s]", "converged"],
                           [[k, r["estimator"], r["final_estimate"], r["relative_error"], r["within_1pct_from"],
                             r["converged"]] for k, r in res["paper_law"].items()]), ""]
    lines += ["### Claims", "", md_table(["id", "statement", "where", "measured", "verdict", "why"],
                                         [[c["id"], c["statement"], c["where"], c["measured"], f"**{c['verdict']}**",
                                           c["why"]] for c in res["claims"]]), ""]
    return "\n".join(lines)
