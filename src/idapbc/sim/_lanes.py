"""The lane engine: explicit Runge-Kutta with a step size per lane, over columns of lanes.

Each lane integrates one trajectory with its own step size and accept/reject decision.  The
algorithm is this engine's own: the tableaux and the dense output (Tsit5's continuous extension,
Dopri5's ``c_mid``) are the data of :mod:`idapbc.sim._butcher`, the step-size control is pure
integral control with the RMS norm, with constants read from a public ``diffrax.PIDController``
(``safety``, ``factormin``, ``factormax``, ``icoeff``; anything but pure integral control is
refused), a step ending within ``CLIP_ULPS`` of t1 is clipped onto it, and the first step is the
``dt0`` both paths are given explicitly (:data:`idapbc.core.defaults.DT0`).  These are the choices
``diffeqsolve`` makes, so ``tests/test_batch.py`` can check that a batch takes exactly the steps
of :func:`idapbc.sim.runner`: a diffrax release that changes its algorithm fails a test instead
of silently changing results.

Kept because it measured faster than ``jax.vmap`` of diffrax on the same fused field
(benchmarks/README.md, "Engine decision").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import diffrax
import jax.numpy as jnp
import numpy as np
from jax import lax

from idapbc.core import _jax  # noqa: F401  (64-bit floats)
from idapbc.errors import SimulationInputError
from idapbc.sim import _butcher
from idapbc.sim.results import Status

#: Solvers the lane engine implements.
LANE_SOLVERS = ("tsit5", "dopri5")

_CLIP_ULPS = _butcher.CLIP_ULPS
Tableau = _butcher.Tableau
tableau = _butcher.tableau


def _tsit5_weights(theta):
    """Weights ``(7, W)`` of Tsitouras' continuous extension at ``theta`` in [0, 1]."""
    return _butcher.tsit5_weights(theta, jnp)


@dataclass(frozen=True)
class StepControl:
    """Pure integral step-size control, constants from a ``diffrax.PIDController``."""

    safety: float
    factormin: float
    factormax: float
    icoeff: float

    @classmethod
    def of(cls, rtol: float, atol: float) -> StepControl:
        pid = diffrax.PIDController(rtol=rtol, atol=atol)
        if pid.pcoeff != 0 or pid.dcoeff != 0 or pid.dtmin is not None or pid.dtmax is not None \
                or getattr(pid.norm, "__name__", "") != "rms_norm":
            raise SimulationInputError(  # pragma: no cover - a diffrax whose defaults changed
                "this diffrax's PIDController defaults are not pure I control with the RMS norm; "
                "use engine='diffrax'")
        return cls(float(pid.safety), float(pid.factormin), float(pid.factormax), float(pid.icoeff))


def _clip_to_end(tprev, tnext, t1, floor, keep):
    return _butcher.clip_to_end(tprev, tnext, t1, floor, keep, jnp)


def _combine(coef, K):
    """``sum_j coef[j] K[j]`` over the stage axis of ``K`` (stages, D, W).

    Static coefficients become an unrolled sum without the zero terms.  Traced ones (the
    stage row inside the stage loop) use a dot for wide lanes (measured faster from 500
    lanes) and a fusable multiply-and-reduce for narrow ones (a dot costs ~0.1 us to launch).
    """
    if isinstance(coef, np.ndarray):
        terms = [float(c) * K[j] for j, c in enumerate(coef) if c != 0.0]
        out = terms[0]
        for t in terms[1:]:
            out = out + t
        return out
    if K.shape[-1] >= 32:
        return jnp.tensordot(coef, K, axes=1)
    return jnp.sum(coef[:, None, None] * K, axis=0)


def lane_program(columns: Callable, D: int, P: int, tab: Tableau, opts, lanes: int, samples: int, *,
                 barrier: bool = True, refill_every: int = 8):
    """Pure function ``(y0s (N, D), params (N, P), t0, t1, n_valid (1,)) -> (ys (N, S, D), fin (N, D + 3))``.

    Only the first ``n_valid`` rows are integrated (the rest pad a chunk to its compiled shape).
    ``fin`` rows are ``y_end, t_end, steps, code`` (a :class:`Status` code: success, max_steps or
    diverged for the divergence event).  Unsaved samples (after a failure) are ``inf``, as in diffrax.
    """
    W, S = int(lanes), int(samples)
    A = tab.a
    E = tab.b_error
    rtol, atol = float(opts.rtol), float(opts.atol)
    ctl = StepControl.of(rtol, atol)
    exponent = ctl.icoeff / tab.error_order
    dt0 = float(opts.dt0)
    bound = float(opts.divergence)
    max_steps = int(opts.max_steps)
    refill_at = max(1, W // refill_every)

    def field_(Y, Pm, flag):
        return jnp.stack(columns([Y[i] for i in range(D)], [Pm[j] for j in range(P)], flag))

    def interpolate(Y, Y1, K, theta):
        if tab.c_mid is None:
            w = _tsit5_weights(theta)
            return Y + sum(w[i][None, :] * K[i] for i in range(7))
        ymid = Y + _combine(tab.c_mid, K)
        f0, f1 = K[0], K[6]
        a = 2 * (f1 - f0) - 8 * (Y1 + Y) + 16 * ymid
        b = 5 * f0 - 3 * f1 + 18 * Y + 14 * Y1 - 32 * ymid
        c = f1 - 4 * f0 - 11 * Y - 5 * Y1 + 16 * ymid
        th = theta[None, :]
        return (((a * th + b) * th + c) * th + f0) * th + Y

    def run(y0s, params, t0, t1, n_valid):
        N = y0s.shape[0]
        i64 = jnp.int64
        Nq = jnp.minimum(n_valid.reshape(-1)[0], N)  # rows past Nq are padding: never integrated
        ts = jnp.linspace(t0, t1, S)
        flag = (t1 == t1) if barrier else None  # a runtime True for the cond barrier in the field
        floor = lax.fori_loop(0, _CLIP_ULPS, lambda i, x: _butcher.prev_float(x, jnp), t1)
        Acoef = jnp.asarray(A)
        lane0 = dict(
            sid=jnp.full((W,), N, i64), active=jnp.zeros((W,), bool),
            Y=jnp.zeros((D, W)), F=jnp.zeros((D, W)), Pm=jnp.broadcast_to(params[0][:, None], (P, W)),
            tprev=jnp.full((W,), t0, dtype=jnp.float64), tnext=jnp.full((W,), t1, dtype=jnp.float64),
            nsteps=jnp.zeros((W,), i64), sidx=jnp.zeros((W,), i64), code=jnp.zeros((W,), i64))
        out_ys = jnp.full((N * S + 1, D), jnp.inf)
        out_fin = jnp.zeros((N + 1, D + 3))

        def flush(lane, out_fin):
            """Write the lanes that finished (inactive, still holding a sample) and free them."""
            fin = ~lane["active"] & (lane["sid"] < N)
            row = jnp.where(fin, lane["sid"], N)
            vals = jnp.concatenate([lane["Y"].T, lane["tprev"][:, None], lane["nsteps"][:, None].astype(jnp.float64),
                                    lane["code"][:, None].astype(jnp.float64)], axis=1)
            out_fin = out_fin.at[row].set(vals)
            lane = dict(lane, sid=jnp.where(fin, N, lane["sid"]))
            return lane, out_fin

        def refill(carry):
            lane, out_fin, nxt = carry
            lane, out_fin = flush(lane, out_fin)
            free = ~lane["active"]
            new_sid = nxt + jnp.cumsum(free.astype(i64)) - 1
            take = free & (new_sid < Nq)
            src = jnp.minimum(new_sid, N - 1)
            Y0 = jnp.where(take[None, :], y0s[src].T, lane["Y"])
            Pm = jnp.where(take[None, :], params[src].T, lane["Pm"])
            F0 = field_(Y0, Pm, flag)
            lane = dict(
                sid=jnp.where(take, new_sid, lane["sid"]), active=lane["active"] | take, Y=Y0,
                F=jnp.where(take[None, :], F0, lane["F"]), Pm=Pm,
                tprev=jnp.where(take, t0, lane["tprev"]),
                # the first step is dt0, clipped to t1, as diffeqsolve does with an explicit dt0
                tnext=jnp.where(take, jnp.minimum(t0 + dt0, t1), lane["tnext"]),
                nsteps=jnp.where(take, 0, lane["nsteps"]), sidx=jnp.where(take, 0, lane["sidx"]),
                code=jnp.where(take, 0, lane["code"]))
            return lane, out_fin, nxt + jnp.sum(take.astype(i64))

        def cond(carry):
            lane, _, _, nxt = carry
            return jnp.any(lane["active"]) | (nxt < Nq)

        def body(carry):
            lane, out_ys, out_fin, nxt = carry
            n_free = jnp.sum((~lane["active"]).astype(i64))
            need = (nxt < Nq) & (n_free >= jnp.minimum(refill_at, Nq - nxt))
            lane, out_fin, nxt = lax.cond(need, refill, lambda c: c, (lane, out_fin, nxt))
            act = lane["active"]
            Y, Pm = lane["Y"], lane["Pm"]
            tprev, tnext = lane["tprev"], lane["tnext"]
            dt = tnext - tprev
            K = jnp.zeros((7, D, W)).at[0].set(lane["F"] * dt[None, :])

            def stage(i, c):
                K, _, _ = c
                Yi = Y + _combine(Acoef[i], K)
                Fi = field_(Yi, Pm, flag)
                return K.at[i + 1].set(Fi * dt[None, :]), Fi, Yi

            K, F1, Y1 = lax.fori_loop(0, 6, stage, (K, lane["F"], Y))  # FSAL: Y1 is the last stage input
            Yerr = _combine(E, K)
            Yerr = jnp.where(jnp.isnan(Yerr), jnp.inf, Yerr)
            Y1c = jnp.where(jnp.any(jnp.isnan(Y1), axis=0)[None, :], Y, Y1)
            scaled = Yerr / (atol + jnp.maximum(jnp.abs(Y), jnp.abs(Y1c)) * rtol)
            err = jnp.sqrt(jnp.sum(scaled * scaled, axis=0)) / math.sqrt(D)  # diffrax.rms_norm
            keep = err < 1
            factor = jnp.clip(ctl.safety * (1 / err) ** exponent, jnp.where(keep, 1.0, ctl.factormin),
                              jnp.where(keep, ctl.factormax, ctl.safety))
            ntprev = jnp.where(keep, tnext, tprev)
            ntnext = ntprev + dt * factor
            ntprev = jnp.minimum(ntprev, t1)
            ntnext = _clip_to_end(ntprev, ntnext, t1, floor, keep)

            save = keep & act

            def pending(sidx):
                return save & (sidx < S) & (ts[jnp.minimum(sidx, S - 1)] <= tnext)

            def save_body(c):
                sidx, out = c
                pend = pending(sidx)
                tsv = ts[jnp.minimum(sidx, S - 1)]
                same = tprev == tnext
                theta = jnp.where(same, 0.0, tsv - tprev) / jnp.where(same, 1.0, dt)
                vals = interpolate(Y, Y1, K, theta)
                rows = jnp.where(pend, lane["sid"] * S + sidx, N * S)
                return sidx + pend.astype(i64), out.at[rows].set(vals.T)

            def save_all(c):
                return lax.while_loop(lambda c_: jnp.any(pending(c_[0])), save_body, c)

            # the cond skips the loop machinery on the steps where no lane reaches a sample time
            sidx, out_ys = lax.cond(jnp.any(pending(lane["sidx"])), save_all, lambda c: c, (lane["sidx"], out_ys))
            Ynew = jnp.where(save[None, :], Y1, Y)
            Fnew = jnp.where(save[None, :], F1, lane["F"])
            tprev = jnp.where(act, ntprev, tprev)
            tnext = jnp.where(act, ntnext, tnext)
            nsteps = lane["nsteps"] + act.astype(i64)
            event = act & ((jnp.max(jnp.abs(Ynew), axis=0) > bound) | ~jnp.all(jnp.isfinite(Ynew), axis=0))
            code = jnp.where(event, int(Status.DIVERGED), lane["code"])
            done = act & (event | (tprev >= t1) | (nsteps >= max_steps))
            code = jnp.where(done & ~event & (tprev < t1), int(Status.MAX_STEPS), code)
            lane = dict(lane, active=act & ~done, Y=Ynew, F=Fnew, tprev=tprev, tnext=tnext, nsteps=nsteps,
                        sidx=sidx, code=code)
            return lane, out_ys, out_fin, nxt

        lane, out_ys, out_fin, _ = lax.while_loop(cond, body, (lane0, out_ys, out_fin, jnp.asarray(0, i64)))
        _, out_fin = flush(lane, out_fin)
        return out_ys[:N * S].reshape(N, S, D), out_fin[:N]

    return run
