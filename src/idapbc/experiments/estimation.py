"""Experiment: estimates that converge (docs/estimation.md): DREM, gradient and concurrent learning.

Scenarios (docs/estimation.md §7):
* Acrobot swing-up, plant friction r = 2, x0 = (pi, 0, 0, 0), r_hat(0) = 0, t1 = 20 s;
* disk-on-disk, true theta = 0.0476766, x0 = (0, 0.1, 0, 0) (experiments/disk_on_disk.X0),
  theta_hat(0) = theta / 2, t1 = 60 s;
* the same with band-limited measurement noise on the estimator's q, p (estimation.noise), a few seeds;
* no excitation: start at rest at q_e.
Every estimator runs with the library defaults (eps = 1e-6, lambda = 5, gamma = 1, a = 1, mu = 0.05):
no gain is chosen per scenario.

The scenarios' constants and closed-loop runs are in :mod:`idapbc.experiments.estimation_runs`, the
noise studies in :mod:`idapbc.experiments.estimation_noise`, the figure in
:mod:`idapbc.experiments.estimation_figures` and the claims rows in
:mod:`idapbc.experiments.estimation_claims`; this module runs them all (:func:`run`) and writes the
report section (:func:`report_markdown`).
"""

from __future__ import annotations

import os
import time

from idapbc.core.fileio import atomic_write_text
from idapbc.design.acrobot import acrobot_design
from idapbc.design.disk_on_disk import disk_on_disk_design
from idapbc.experiments.common import CONVERGED_TOL, md_table, progress_step, sanitize, write_json
from idapbc.experiments.estimation_claims import claims
from idapbc.experiments.estimation_noise import _filter_label, _noise_study, noise_levels
from idapbc.experiments.estimation_runs import (
    ACROBOT_X0,
    DISK_X0,
    NOISE,
    R_TRUE,
    VARIANTS,
    _long_horizon,
    _no_excitation,
    _paper_law,
    _references,
    _scenario,
)
from idapbc.model.systems.plant import Plant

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
