"""Did the controller work?  An outcome verdict for a run, separate from the solver status.

The solver status (:class:`idapbc.sim.runner.Status`) says only whether the integration
finished.  :func:`classify` looks at the sampled trajectory and returns one verdict
(definitions and tolerances: docs/outcomes.md):

* ``converged``: at t1, ``|q - q_e|`` (angles wrapped) <= tol and ``|p|`` <= tol, with
  ``tol = idapbc.core.defaults.CONVERGENCE_TOL``, the storage settled (its change over the
  final window is at most ``STORAGE_SETTLE_RTOL`` of its change over the run), the error
  did not grow (``max(|q - q_e|, |p|)`` at t1 is at most ``GROWTH_FACTOR`` times its initial
  value: a start inside the tolerance that grows is not converged), and, where
  the closed loop's linearisation at the equilibrium is known, it is not unstable (a positive
  spectral abscissa: such an equilibrium is never ``converged``, however long it stays in
  the tolerance);
* ``settled_elsewhere``: at rest (``|p|`` <= tol and q moved by <= tol over the final
  window) at a point other than q_e that is (to first order) a critical point of Vd; the
  point, its Vd and the kind of critical point (Hessian) are in ``detail``;
* ``diverging``: the solver stopped on divergence or a non-finite state, or the storage
  grew by more than ``GROWTH_FACTOR`` times its initial value and is still growing, or the
  storage rose at some time and the (unwrapped) distance of (q, p) from (q_e, 0) grew by
  more than ``GROWTH_FACTOR`` times its initial value (from a start inside the tolerance
  too) and is still growing;
* ``oscillating``: bounded and not at rest, and the error envelope over the last quarter
  of the run is at least ``OSCILLATION_RATIO`` of that over the third quarter (no decay);
* ``not_settled``: bounded, not at rest, and still decaying: the horizon is too short.  With
  the linearisation's eigenvalues, the slowest mode's time constant ``1 / min |Re lambda|``
  and the horizon it needs to bring the error below tol are given;
* ``failed``: the solver stopped for another reason (step budget, step size); no verdict.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from idapbc.analysis.outcome_evidence import (
    _critical_info,
    _plan_eigs,
    equilibrium_eigs,
    slowest_mode,
    unstable_mode,
)
from idapbc.core import defaults
from idapbc.sim import metrics as _metrics

VERDICTS = ("converged", "settled_elsewhere", "diverging", "oscillating", "not_settled", "failed")

#: Fraction of the horizon at the end of the run that must be at rest / settled.
FINAL_WINDOW = 0.1
#: Storage settled: |S(t1) - S(t1 - window)| <= this times |S(0) - S(t1)| (+ the roundoff floor below).
STORAGE_SETTLE_RTOL = 0.05
#: Roundoff floor of the storage test, times max(1, |S(0)|) (was 1e-12, which called every storage
#: below 1e-12 settled, however it moved).
STORAGE_SETTLE_ATOL = 1e-14
#: Growth by more than this factor (storage or distance) counts as diverging; an error that grew by
#: more than this factor from its initial value is never converged.
GROWTH_FACTOR = 10.0
#: Growth is measured relative to the initial error, floored at this times tol (a start at the
#: equilibrium itself, or within the integrator's tolerances of it, has no meaningful ratio).
GROWTH_FLOOR_RTOL = 1e-6
#: Envelope ratio (last quarter / third quarter) at or above which a run is oscillating.
OSCILLATION_RATIO = 0.9


@dataclass(frozen=True)
class Outcome:
    """Verdict of one run (see module docstring); ``detail`` holds the evidence."""

    verdict: str
    final_error: float
    time_to_converge: float
    storage_max_increase: float
    detail: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict:
        def clean(v):
            if isinstance(v, float) and not math.isfinite(v):
                return None
            if isinstance(v, (np.floating, np.integer)):
                return clean(v.item())
            if isinstance(v, np.ndarray):
                return [clean(x) for x in v.tolist()]
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            if isinstance(v, Mapping):
                return {str(k): clean(x) for k, x in v.items()}
            return v
        return clean({"verdict": self.verdict, "final_error": self.final_error,
                      "time_to_converge": self.time_to_converge,
                      "storage_max_increase": self.storage_max_increase, **dict(self.detail)})

    def format(self) -> str:
        """One line, verdict first."""
        d = self.detail
        text = f"{self.verdict}: final |q - q_e| = {self.final_error:.3g}"
        if self.verdict == "converged":
            text += f", within tol = {d.get('tol')} from t = {self.time_to_converge:.4g}"
        elif self.verdict == "settled_elsewhere":
            q = ", ".join(f"{v:.4f}" for v in d.get("point", []))
            text += f"; at rest at q = ({q})"
            if d.get("Vd") is not None:
                text += (f", Vd - Vd(q_e) = {d['Vd_minus_Vd_qe']:.6g}, a {d.get('critical_kind')} of Vd "
                         f"(Hessian eigenvalues {', '.join(f'{v:.4g}' for v in d['hessian_eigenvalues'])})")
        elif self.verdict == "not_settled":
            why = d.get("not_converged_because") or []
            lin = d.get("linearisation") or {}
            if why:
                parts = {"unstable_equilibrium": "the equilibrium is linearly unstable (spectral abscissa "
                                                 f"{lin.get('max_real_part', float('nan')):+.3g})",
                         "error_grew": f"the error grew {d.get('error_growth', float('nan')):.3g}-fold from its "
                                       "initial value",
                         "storage_not_settled": "the storage is still changing"}
                text += "; within tol at t1 but " + ", ".join(parts[w] for w in why if w in parts)
            if d.get("slowest_time_constant") is not None:
                text += f"; slowest mode time constant {d['slowest_time_constant']:.4g} s"
                if d.get("horizon_needed") is not None:
                    text += f", horizon needed about {d['horizon_needed']:.4g} s (ran to {d.get('t_end'):.4g} s)"
            elif lin and not lin.get("stable", True):
                if "unstable_equilibrium" not in why:
                    text += (f"; the linearisation at the equilibrium is unstable (spectral abscissa "
                             f"{lin.get('max_real_part', float('nan')):+.3g})")
            elif not why:
                text += "; still decaying at the end of the horizon"
        elif self.verdict == "diverging":
            text += f"; {d.get('reason', '')}"
        elif self.verdict == "oscillating":
            text += f"; error envelope ratio {d.get('envelope_ratio', float('nan')):.3g} (no decay)"
        elif self.verdict == "failed":
            text += f"; solver status {d.get('status')}"
        if self.storage_max_increase > 0:
            text += f"; storage rose by up to {self.storage_max_increase:.3g}"
        return text


def _status_value(status) -> str:
    """The status label (``"success"``...), from a :class:`~idapbc.sim.results.Status` or a string."""
    label = getattr(status, "label", None)
    return label if isinstance(label, str) else str(status)



def classify(t, x, storage, q_e, angles, *, status="success", design=None, jacobian_eigs=None,
             tol: float = defaults.CONVERGENCE_TOL, vd_values: Mapping[str, float] | None = None,
             window: float = FINAL_WINDOW, plan_linearisation: bool = True) -> Outcome:
    """Verdict of one sampled run (module docstring; docs/outcomes.md).

    ``t``: (T,) sample times; ``x``: (T, D) states (q, p, xi...) with n = len(q_e); ``storage``:
    (T,) the controller's storage (Hd, eq. 4, or H_z); ``status``: the solver status;
    ``design``: the IDA-PBC design, to locate and classify a rest point on Vd;
    ``jacobian_eigs``: eigenvalues of the closed loop linearised at its equilibrium: an
    unstable one (positive spectral abscissa) is never ``converged``, and they give the
    slowest time constant of ``not_settled``; ``vd_values``: parameter values for Vd
    (default nominal).  ``plan_linearisation``: without ``jacobian_eigs``, a run that would be
    ``converged`` reads the linearisation a warm path's plan keeps for a classical controller
    (:func:`_plan_eigs`; one cached value per plan).
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    S = np.asarray(storage, dtype=float)
    q_e = np.asarray(q_e, dtype=float)
    n = q_e.size
    st = _status_value(status)
    if x.ndim != 2 or x.shape[0] != t.size or x.shape[1] < 2 * n or S.shape != t.shape:
        raise ValueError(f"classify: expected t (T,), x (T, >= {2 * n}) and storage (T,), got "
                         f"{t.shape}, {x.shape}, {S.shape}")
    finite = np.all(np.isfinite(x), axis=1) & np.isfinite(S)
    q, p = x[:, :n], x[:, n:2 * n]
    with np.errstate(invalid="ignore"):
        eq = _metrics.coordinate_error(q, q_e, angles)
        err_q = np.linalg.norm(eq, axis=-1)
        err_p = np.linalg.norm(p, axis=-1)
        err = np.maximum(err_q, err_p)
        rises = S - np.fmin.accumulate(np.where(np.isfinite(S), S, np.inf))
    max_rise = float(np.nanmax(rises)) if np.any(np.isfinite(rises)) else float("nan")
    base = {"status": st, "tol": tol, "t_end": float(t[finite][-1]) if finite.any() else float(t[0])}
    if not finite.any():
        return Outcome("diverging" if st in ("diverged", "nonfinite") else "failed", float("nan"), float("nan"),
                       max_rise, {**base, "reason": f"solver {st}: no finite sample"})
    last = int(np.nonzero(finite)[0][-1])
    fe = float(err_q[last])
    base["final_momentum"] = float(err_p[last])
    if st in ("diverged", "nonfinite"):
        return Outcome("diverging", fe, float("nan"), max_rise,
                       {**base, "reason": f"the solver stopped: {st} at t = {t[last]:.6g}"})
    if st != "success" or not finite.all():
        return Outcome("failed", fe, float("nan"), max_rise, {**base, "reason": f"solver {st}"})

    T = t.size
    w0 = int(np.searchsorted(t, t[-1] - window * (t[-1] - t[0])))
    w0 = min(max(w0, 0), T - 2)
    ttc = float(_metrics.settling_time(t, err, tol))
    ds_end = abs(S[-1] - S[w0])
    ds_run = abs(S[0] - S[-1])
    settled = ds_end <= STORAGE_SETTLE_RTOL * ds_run + STORAGE_SETTLE_ATOL * max(1.0, abs(S[0]))
    # growth of the error relative to its own initial value (not to tol: a start inside the
    # tolerance that grows 200-fold is not converged)
    e0 = max(float(err[0]), GROWTH_FLOOR_RTOL * tol)
    e_growth = float(err[-1] / e0)
    grew = e_growth > GROWTH_FACTOR
    base.update({"storage_initial": float(S[0]), "storage_final": float(S[-1]), "storage_settled": bool(settled),
                 "error_growth": e_growth})
    within = bool(err_q[-1] <= tol and err_p[-1] <= tol)
    if within and settled and not grew and jacobian_eigs is None and plan_linearisation and design is not None:
        jacobian_eigs = _plan_eigs(design)
    mode = slowest_mode(jacobian_eigs)
    unstable = unstable_mode(mode)
    if within and settled and not grew and not unstable:
        return Outcome("converged", fe, ttc, max_rise, base)
    if within:  # inside the tolerance at t1 and still not converged: say why
        base["not_converged_because"] = [why for why, bad in (
            ("storage_not_settled", not settled), ("error_grew", grew), ("unstable_equilibrium", unstable)) if bad]

    drift = float(np.max(np.linalg.norm(q[w0:] - q[-1], axis=-1)))
    at_rest = bool(np.max(err_p[w0:]) <= tol and drift <= tol)
    base.update({"at_rest": at_rest, "final_window_drift": drift})
    if mode is not None:
        base["linearisation"] = mode

    if at_rest and not (err_q[-1] <= tol):
        info = _critical_info(design, q[-1], vd_values) if design is not None else {}
        critical = info.get("newton_step", 0.0) <= tol if design is not None else None
        if design is None or critical:
            return Outcome("settled_elsewhere", fe, float("nan"), max_rise,
                           {**base, "point": q[-1].tolist(), "point_wrapped": (q_e + eq[-1]).tolist(),
                            "critical_point_of_Vd": critical, **info})
        base.update({"rest_point_check": info})

    # Growth of the storage or of the (unwrapped) distance to (q_e, 0): diverging.
    dist = np.linalg.norm(np.hstack([q - q_e, p]), axis=-1)
    half = T // 2
    s_scale = max(abs(S[0]), 1e-300)
    s_growth = (S[-1] - S[0]) / s_scale
    d_growth = dist[-1] / max(dist[0], GROWTH_FLOOR_RTOL * tol)  # from its initial value, inside tol too
    still_s = S[-1] > S[half]
    still_d = dist[-1] > dist[half]
    base.update({"storage_growth": float(s_growth), "distance_growth": float(d_growth)})
    # A storage that never rose keeps the state in a sublevel set: distance growth alone
    # (drift along a valley of Vd, as Prop. 2 on the disk-on-disk) is not divergence.
    rose = max_rise > 1e-6 * max(float(np.max(np.abs(S))), 1e-300)
    if (s_growth > GROWTH_FACTOR and still_s) or (rose and d_growth > GROWTH_FACTOR and still_d):
        why = (f"storage grew from {S[0]:.3g} to {S[-1]:.3g}" if s_growth > GROWTH_FACTOR and still_s else
               f"distance to (q_e, 0) grew from {dist[0]:.3g} to {dist[-1]:.3g}")
        return Outcome("diverging", fe, float("nan"), max_rise, {**base, "reason": why + " and is still growing"})

    q3, q4 = int(0.5 * T), int(0.75 * T)
    env3 = float(np.max(err[q3:q4])) if q4 > q3 else float(err[-1])
    env4 = float(np.max(err[q4:]))
    ratio = env4 / env3 if env3 > 0 else float("inf")
    base["envelope_ratio"] = ratio
    if mode is not None and mode["stable"] and math.isfinite(mode["time_constant"]):
        tau = mode["time_constant"]
        base["slowest_time_constant"] = tau
        # the error must come below tol; inside tol already, below GROWTH_FACTOR times its start
        target = tol if not within else GROWTH_FACTOR * e0 if grew else None
        if target is not None:
            base["horizon_needed"] = float(t[-1] + tau * max(0.0, math.log(max(err[-1], target) / target)))
    if ratio >= OSCILLATION_RATIO and not at_rest:
        return Outcome("oscillating", fe, float("nan"), max_rise, base)
    return Outcome("not_settled", fe, float("nan"), max_rise, base)


def plant_of_run(solution, controller):
    """The plant a run was simulated on, rebuilt from its recorded values (nominal when it has none)."""
    from idapbc.model.systems.plant import Plant

    values = solution.plant_values
    return Plant.of(controller.system, values=values) if values else Plant.of(controller.system)


def outcome_for(solution, controller=None, *, plant=None, linearise: bool = True,
                tol: float = defaults.CONVERGENCE_TOL) -> Outcome:
    """:func:`classify` for an :class:`idapbc.Solution`; with the controller, Vd classifies a
    rest point and (``linearise``, when the run neither converged nor diverged) the closed
    loop's eigenvalues at its equilibrium give the slowest time constant."""
    design = getattr(controller, "design", None)
    q_e = design.q_e if design is not None else (0.0,) * solution.q.shape[1]
    angles = design.system.angles if design is not None else (False,) * solution.q.shape[1]
    out = classify(solution.t, solution.x, solution.Hd, q_e, angles, status=solution.status, design=design, tol=tol)
    if linearise and controller is not None and out.verdict == "converged" and solution.xi.shape[1] == 0:
        # an unstable equilibrium is never converged (classical controllers: one cached
        # linearisation at q_e; the warm paths read the one beside their plan, _plan_eigs)
        if plant is None:
            plant = plant_of_run(solution, controller)
        eigs = equilibrium_eigs(controller, plant)
        if eigs is not None:
            out = classify(solution.t, solution.x, solution.Hd, q_e, angles, status=solution.status, design=design,
                           tol=tol, jacobian_eigs=eigs)
    if linearise and controller is not None and out.verdict in ("not_settled", "oscillating"):
        from idapbc.analysis.robustness import linearise as _lin
        if plant is None:
            plant = plant_of_run(solution, controller)
        try:
            # At the estimate the run ended with: any estimate at rest is an equilibrium.
            xi_end = solution.xi[-1] if solution.xi.shape[1] else None
            eigs = _lin(controller, plant, xi_e=xi_end)["eigenvalues"]
        except Exception:  # the equilibrium may not exist for this plant: no time constant then
            eigs = None
        out = classify(solution.t, solution.x, solution.Hd, q_e, angles, status=solution.status, design=design,
                       tol=tol, jacobian_eigs=eigs)
    return out


def classify_batch(t, y, storage, q_e, angles, *, statuses=None, design=None, jacobian_eigs=None,
                   tol: float = defaults.CONVERGENCE_TOL) -> dict:
    """:func:`classify` over a batch: ``y`` (B, T, D), ``storage`` (B, T), ``statuses`` (B,).

    Returns ``{"verdicts": (B,) array of str, "outcomes": [Outcome], "tally": {verdict: count}}``.
    """
    y = np.asarray(y, dtype=float)
    S = np.asarray(storage, dtype=float)
    B = y.shape[0]
    statuses = ["success"] * B if statuses is None else list(statuses)
    outs = [classify(t, y[i], S[i], q_e, angles, status=statuses[i], design=design, jacobian_eigs=jacobian_eigs,
                     tol=tol, plan_linearisation=False) for i in range(B)]
    verdicts = np.array([o.verdict for o in outs], dtype=object)
    tally = {v: int(np.sum(verdicts == v)) for v in VERDICTS if np.any(verdicts == v)}
    return {"verdicts": verdicts, "outcomes": outs, "tally": tally}


def verdicts_batch(t, y, storage, q_e, angles, *, statuses, design=None,
                   tol: float = defaults.CONVERGENCE_TOL, error_norm=None) -> np.ndarray:
    """The verdicts of :func:`classify_batch` without a linearisation ((B,) object array), without
    building every :class:`Outcome`: :func:`classify`'s tests, evaluated for the whole batch at
    once; only a run at rest away from q_e (``settled_elsewhere`` or not: Vd at the rest point
    decides) goes through :func:`classify` itself.  ``classify`` costs about 1.8 ms per
    trajectory (load 9), more than the C engine's integration of one.  ``error_norm``: the
    (B, T) :func:`idapbc.sim.metrics.error_norm` of ``y``'s coordinates when already computed
    (the C engine's, bit-identical), else computed here."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    S = np.asarray(storage, dtype=float)
    q_e = np.asarray(q_e, dtype=float)
    n = q_e.size
    B, T = S.shape
    st = np.array([_status_value(s) for s in statuses], dtype=object)
    # a finite sum means every sample is finite (one cheap pass); else the per-sample test
    with np.errstate(over="ignore", invalid="ignore"):
        total = np.sum(y)
    finite = np.isfinite(S) if np.isfinite(total) else np.all(np.isfinite(y), axis=-1) & np.isfinite(S)
    any_f, all_f = finite.any(axis=1), finite.all(axis=1)
    stopped = np.isin(st, ("diverged", "nonfinite"))
    out = np.empty(B, dtype=object)
    out[~any_f] = np.where(stopped[~any_f], "diverging", "failed")
    out[any_f & stopped] = "diverging"
    failed = any_f & ~stopped & ((st != "success") | ~all_f)
    out[failed] = "failed"
    rest = any_f & ~stopped & ~failed
    w0 = int(np.searchsorted(t, t[-1] - FINAL_WINDOW * (t[-1] - t[0])))
    w0 = min(max(w0, 0), T - 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        # classify's error max(e_q, |p|) at t0 and t1 (its growth test)
        ends = [0, T - 1]
        eq_w = np.linalg.norm(_metrics.coordinate_error(y[:, ends, :n], q_e, angles), axis=-1) \
            if error_norm is None else np.asarray(error_norm)[:, ends]
        ep_w = np.linalg.norm(y[:, ends, n:2 * n], axis=-1)
        err_w = np.maximum(eq_w, ep_w)
        err_q, err_p = eq_w[:, -1], ep_w[:, -1]
        settled = np.abs(S[:, -1] - S[:, w0]) <= STORAGE_SETTLE_RTOL * np.abs(S[:, 0] - S[:, -1]) \
            + STORAGE_SETTLE_ATOL * np.maximum(1.0, np.abs(S[:, 0]))
        grew = err_w[:, 1] / np.maximum(err_w[:, 0], GROWTH_FLOOR_RTOL * tol) > GROWTH_FACTOR
    converged = rest & (err_q <= tol) & (err_p <= tol) & settled & ~grew
    out[converged] = "converged"
    # The remaining branches of classify (without a linearisation), on the rows still undecided.
    idx = np.flatnonzero(rest & ~converged)
    if idx.size:
        SS = S[idx]
        half = T // 2
        q3, q4 = int(0.5 * T), int(0.75 * T)
        # classify's tests read q and p from w0 (or q3) on, and the distance at 0, T/2 and the end
        # only: the same formulas on those samples (elementwise, so identical values); only those
        # samples of the undecided rows are copied
        lo = min(w0, q3)
        tail = y[idx, lo:, :2 * n]
        q, p = tail[..., :n], tail[..., n:]
        with np.errstate(invalid="ignore"):
            eq = np.linalg.norm(_metrics.coordinate_error(q, q_e, angles), axis=-1) if error_norm is None \
                else np.asarray(error_norm)[idx, lo:]
            ep = np.linalg.norm(p, axis=-1)
            err = np.maximum(eq, ep)
            drift = np.max(np.linalg.norm(q[:, w0 - lo:] - q[:, -1:], axis=-1), axis=1)
            at_rest = (np.max(ep[:, w0 - lo:], axis=1) <= tol) & (drift <= tol)
            elsewhere = at_rest & ~(eq[:, -1] <= tol)  # a rest point away from q_e: Vd decides (classify)
            max_rise = np.max(SS - np.fmin.accumulate(SS, axis=1), axis=1)
            picks = y[idx[:, None], [0, half, T - 1], :2 * n]
            dist = np.linalg.norm(np.concatenate([picks[..., :n] - q_e, picks[..., n:]], axis=-1), axis=-1)
            s_growth = (SS[:, -1] - SS[:, 0]) / np.maximum(np.abs(SS[:, 0]), 1e-300)
            d_growth = dist[:, 2] / np.maximum(dist[:, 0], GROWTH_FLOOR_RTOL * tol)
            rose = max_rise > 1e-6 * np.maximum(np.max(np.abs(SS), axis=1), 1e-300)
            growing = ((s_growth > GROWTH_FACTOR) & (SS[:, -1] > SS[:, half])) | \
                (rose & (d_growth > GROWTH_FACTOR) & (dist[:, 2] > dist[:, 1]))
            env3 = np.max(err[:, q3 - lo:q4 - lo], axis=1) if q4 > q3 else err[:, -1]
            env4 = np.max(err[:, q4 - lo:], axis=1)
            ratio = np.where(env3 > 0, env4 / np.where(env3 > 0, env3, 1.0), np.inf)
        verdict = np.where(growing, "diverging", np.where((ratio >= OSCILLATION_RATIO) & ~at_rest, "oscillating",
                                                          "not_settled")).astype(object)
        out[idx] = verdict
        for i in idx[elsewhere]:
            out[i] = classify(t, y[i], S[i], q_e, angles, status=st[i], design=design, tol=tol,
                              plan_linearisation=False).verdict
    return out


def outcomes_for_batch(batch, controller=None, *, tol: float = defaults.CONVERGENCE_TOL) -> dict:
    """:func:`classify_batch` for an :class:`idapbc.BatchSolution`."""
    design = getattr(controller, "design", None)
    return classify_batch(batch.t, batch.y, batch.Hd, batch.q_e, batch.angles,
                          statuses=[_status_value(s) for s in batch.status], design=design, tol=tol)
