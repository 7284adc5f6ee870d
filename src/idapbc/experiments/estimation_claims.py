"""The estimation experiment's claims rows (the report's format: id, statement, where, measured,
verdict, why): the estimate converging to the true value for the paper's laws and each estimator,
the states converging (against the known-friction loop), the longer horizon, the noise studies and
the no-excitation run, each judged on the numbers the runs measured.
"""

from __future__ import annotations

import numpy as np

from idapbc.experiments.common import CONVERGED_TOL
from idapbc.experiments.estimation_noise import _filter_label
from idapbc.experiments.estimation_runs import NOISE, R_TRUE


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
