"""The estimation experiment's noise studies (docs/estimation.md §2.1, §8.2).

Band-limited measurement noise on the estimator's q and p over a few seeds: the per-scenario study
(:func:`_noise_study`: default eps and eps at the regressor's noise floor, first- and second-order
filters, the momentum taken from q where the regression allows it) and the disk-on-disk's final
estimate error against the noise level, the filter bandwidth and the filters (:func:`noise_levels`).
"""

from __future__ import annotations

import numpy as np

from idapbc.control.controllers.estimated import EstimatedController
from idapbc.control.estimation.noise import NoiseModel, regressor_noise_floor
from idapbc.design.disk_on_disk import disk_on_disk_design
from idapbc.errors import GainError
from idapbc.experiments.estimation_runs import DISK_X0, NOISE, _label, _run
from idapbc.model.systems.plant import Plant
from idapbc.sim.runner import simulate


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
