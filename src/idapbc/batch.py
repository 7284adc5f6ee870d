"""Batched closed-loop simulation: many initial conditions and plant parameter sets in one call.

:func:`simulate_batch` integrates ``N`` closed loops (any system, any controller) whose initial
states and plant parameters (friction, masses, theta... by name) differ, and returns a
:class:`BatchSolution` with one status per sample: a sample that diverges, exhausts its step
budget or hits a singular control law is reported as such and never aborts the batch.

Design (measured in ``benchmarks/README.md``):

* **One fused right-hand side.**  The plant field with the control law substituted and the
  controller's update law are one list of SymPy expressions, CSE'd together and printed once
  (:func:`fused_loop`).  It is evaluated on *columns* (one array per state component, one entry
  per lane), so every arithmetic operation is a vector operation over lanes.
* **Lanes with their own step size.**  The explicit solvers (``tsit5``, ``dopri5``) are
  re-implemented as a fixed-structure Runge-Kutta loop in ``jax.lax.while_loop`` in which each
  lane has its own step size and accept/reject decision, with *exactly* diffrax's algorithm
  (same tableau digits, PID/I controller, first step 0.01, snapping onto t1, dense output,
  divergence event), so a batch reproduces :func:`idapbc.simulate` to rounding error.  The
  stages run in an inner ``fori_loop``: it forces XLA to materialise each stage, where a fully
  unrolled step lets XLA's CPU fusion recompute a stage's sines in every consumer (a first
  prototype compiled to 738 sine evaluations per step instead of ~40).
* **Lane refill.**  A lane whose trajectory ends takes the next pending sample (in groups, so
  the refill, which evaluates the RHS once, stays rare): all lanes keep working until the
  queue is empty, instead of everyone waiting for the slowest trajectory.
* **One shard per device.**  The batch is split over the local devices with ``shard_map``;
  on CPU ``idapbc._jax`` asks XLA for one CPU device per core (``jax_num_cpu_devices``) when
  idapbc is imported before JAX starts, so the shards run on all cores.  On a GPU the same code runs
  with one shard and one lane per sample.
* Solvers without a lane implementation (``dopri8``, ``kvaerno5``) fall back to ``jax.vmap``
  of :func:`idapbc.simulate.make_solver` (the same shards, slower).
"""

from __future__ import annotations

import functools
import math
import threading
import time
import weakref
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import jax
import numpy as np

from ._jax import require_x64  # noqa: E402

import jax.numpy as jnp  # noqa: E402
import sympy as sp  # noqa: E402
from jax import lax  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec, SingleDeviceSharding  # noqa: E402

from . import metrics as _metrics  # noqa: E402
from .compile import CompiledLoop, compile_loop  # noqa: E402
from .controllers.base import Controller  # noqa: E402
from .errors import ModelError, ParameterError, SimulationInputError  # noqa: E402
from .simulate import (_CODES, Solution, SolverOptions, Status, _advice, _as_plant, make_solver,  # noqa: E402
                       solver_options)
from .symbolic import numpy_function  # noqa: E402
from .systems.mechanical import MechanicalSystem  # noqa: E402
from .systems.plant import Plant  # noqa: E402

__all__ = ["simulate_batch", "BatchSolution", "FusedLoop", "fused_loop", "closed_loop_expressions",
           "batch_parameters", "decode_codes", "LANE_SOLVERS"]

#: Solvers integrated by the lane engine (others use vmapped diffrax).
LANE_SOLVERS = ("tsit5", "dopri5")

# --------------------------------------------------------------------------- fused closed loop


@dataclass(frozen=True, eq=False)
class FusedLoop:
    """The closed loop ``y' = f(y, params)`` (y = q, p, xi) as one CSE'd expression list.

    ``columns(ys, ps, barrier)`` takes one array per state component and one per *varying*
    plant parameter (``varying``, all arrays of one shape, typically ``(lanes,)``) and returns
    the ``dim`` derivative arrays; the other plant parameters are numbers folded into the
    expressions (``fixed``).  ``barrier`` (a traced ``True`` or ``None``) puts the
    transcendental leaves (sin, cos, exp, sqrt...) behind a ``lax.cond``: XLA's CPU fusion
    otherwise recomputes a shared ``cos(q2)`` in every output that uses it (measured: 11
    instead of 6 transcendental evaluations per Acrobot field, 67 ns against 37 ns a lane).
    ``key`` identifies the expressions (state and parameter layout included).
    """

    loop: CompiledLoop
    dim: int
    varying: tuple
    fixed: tuple
    columns: Callable
    key: str
    n_transcendental: int

    @property
    def n_params(self) -> int:
        return len(self.varying)

    def parameter_columns(self, params: np.ndarray) -> np.ndarray:
        """The varying columns of a full ``(N, P)`` plant parameter matrix."""
        names = self.loop.parameter_names
        return np.ascontiguousarray(params[:, [names.index(v) for v in self.varying]])


_fused_lock = threading.Lock()
_fused_cache: "weakref.WeakKeyDictionary[Controller, dict]" = weakref.WeakKeyDictionary()


def closed_loop_expressions(plant: Plant, controller: Controller) -> tuple[list, list]:
    """(state symbols + parameter symbols, closed-loop field expressions) of the loop.

    The plant field (eq. 12) with ``u`` replaced by the controller's law (nominal model
    values), followed by the controller's update law; the controller's q, p symbols are
    mapped to the plant's by name (the plant is checked compatible by :func:`compile_loop`).
    """
    system = plant.system
    model = controller.system
    u_num, xi_num = controller.numeric_laws()
    rename = {ms: ps for ms, ps in zip(tuple(model.q) + tuple(model.p), tuple(system.q) + tuple(system.p))}
    u = [e.xreplace(rename) for e in u_num]
    xi_dot = [e.xreplace(rename) for e in xi_num]
    field_ = plant.field.xreplace(dict(zip(plant.u_symbols, u)))
    args = list(system.q) + list(system.p) + list(controller.state_symbols) + list(plant.parameter_symbols)
    return args, list(field_) + xi_dot


def _transcendental_leaves(exprs: Sequence[sp.Expr]) -> list:
    """Outermost non-rational sub-expressions (function applications, fractional powers)."""
    leaves: dict = {}

    def visit(e):
        if isinstance(e, sp.Function) or (isinstance(e, sp.Pow) and not e.exp.is_Integer):
            leaves.setdefault(e, None)
            return
        for a in e.args:
            visit(a)

    for e in exprs:
        visit(e)
    return list(leaves)


def fused_loop(plant: Plant | MechanicalSystem, controller: Controller,
               varying: Sequence[str] | None = None) -> FusedLoop:
    """Compile (and cache) the fused closed-loop field of ``controller`` on ``plant``.

    ``varying`` names the plant parameters that stay arguments (default: all of them); the
    others are replaced by ``plant``'s values, which XLA then constant-folds.
    """
    import hashlib

    plant = _as_plant(plant)
    system = plant.system
    loop = compile_loop(plant, controller)  # checks compatibility; its functions serve post-processing
    names = plant.parameter_names
    varying = tuple(names) if varying is None else tuple(v for v in names if v in set(varying))
    unknown = set(varying or ()) - set(names)
    if unknown:
        raise ParameterError(f"plant of {system.name!r} has no parameter(s) {sorted(unknown)}")
    fixed = tuple((nm, float(v)) for nm, v in plant.values if nm not in varying)
    cache_key = (system, varying, fixed)
    with _fused_lock:
        hit = _fused_cache.get(controller, {}).get(cache_key)
    if hit is not None:
        return hit
    args, exprs = closed_loop_expressions(plant, controller)
    dim = 2 * system.n + controller.n_states
    by_name = dict(zip(names, plant.parameter_symbols))
    exprs = [e.xreplace({by_name[nm]: sp.Float(v) for nm, v in fixed}) for e in exprs]
    args = args[:dim] + [by_name[v] for v in varying]
    # Dummies avoid clashes between user symbol names and the printer's CSE names.
    dummies = [sp.Dummy(f"a{i}") for i in range(len(args))]
    exprs = [sp.sympify(e).xreplace(dict(zip(args, dummies))) for e in exprs]
    leaves = _transcendental_leaves(exprs)
    tsyms = [sp.Dummy(f"t{i}") for i in range(len(leaves))]
    phase1 = sp.lambdify(dummies, leaves, modules="jax", cse=True) if leaves else None
    phase2 = sp.lambdify(dummies + tsyms, [e.xreplace(dict(zip(leaves, tsyms))) for e in exprs],
                         modules="jax", cse=True)

    def columns(ys, ps, barrier=None):
        shape = jnp.shape(ys[0])
        cols = list(ys) + list(ps)
        if phase1 is None:
            T = []
        elif barrier is None:
            T = list(phase1(*cols))
        else:
            def leaves_fn(c):
                return jnp.stack([jnp.broadcast_to(jnp.asarray(v, dtype=jnp.float64), shape) for v in phase1(*c)])

            stacked = lax.cond(barrier, leaves_fn, lambda c: jnp.zeros((len(leaves),) + shape), cols)
            T = [stacked[i] for i in range(len(leaves))]
        out = phase2(*cols, *T)
        return [jnp.broadcast_to(jnp.asarray(o, dtype=jnp.float64), shape) for o in out]

    canon = [e.xreplace({d: sp.Symbol(f"_a{i}") for i, d in enumerate(dummies)}) for e in exprs]
    key = hashlib.sha256((sp.srepr(canon) + repr((dim, varying))).encode()).hexdigest()[:24]
    out = FusedLoop(loop, dim, varying, fixed, columns, key, len(leaves))
    with _fused_lock:
        _fused_cache.setdefault(controller, {})[cache_key] = out
    return out


# --------------------------------------------------------------------------- tableaus


@dataclass(frozen=True)
class _Tableau:
    name: str
    a: np.ndarray  # (6, 7) stage coefficients, row i builds the input of stage i + 1
    b_error: np.ndarray  # (7,)
    error_order: float
    c_mid: np.ndarray | None  # dopri5 dense output; None for tsit5's own interpolant


def _tableau(name: str) -> _Tableau:
    """Coefficients taken from diffrax itself, so that the lane engine reproduces it."""
    import diffrax

    cls = {"tsit5": diffrax.Tsit5, "dopri5": diffrax.Dopri5}[name]
    tab = cls.tableau
    a = np.zeros((6, 7))
    for i, row in enumerate(tab.a_lower):
        a[i, :len(row)] = np.asarray(row, dtype=float)
    order = cls().error_order(diffrax.ODETerm(lambda t, y, args: y))
    c_mid = np.asarray(cls.interpolation_cls.c_mid, dtype=float) if name == "dopri5" else None
    return _Tableau(name, a, np.asarray(tab.b_error, dtype=float), float(order), c_mid)


def _tsit5_weights(t):
    """Tsitouras' continuous extension (the polynomials of diffrax's ``_Tsit5Interpolation``)."""
    b1 = -1.0530884977290216 * t * (t - 1.3299890189751412) * (t**2 - 1.4364028541716351 * t + 0.7139816917074209)
    b2 = 0.1017 * t**2 * (t**2 - 2.1966568338249754 * t + 1.2949852507374631)
    b3 = 2.490627285651252793 * t**2 * (t**2 - 2.38535645472061657 * t + 1.57803468208092486)
    b4 = -16.54810288924490272 * (t - 1.21712927295533244) * (t - 0.61620406037800089) * t**2
    b5 = 47.37952196281928122 * (t - 1.203071208372362603) * (t - 0.658047292653547382) * t**2
    b6 = -34.87065786149660974 * (t - 1.2) * (t - 0.666666666666666667) * t**2
    b7 = 2.5 * (t - 1) * (t - 0.6) * t**2
    return [b1, b2, b3, b4, b5, b6, b7]


# --------------------------------------------------------------------------- lane engine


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


def _lane_program(columns: Callable, D: int, P: int, tab: _Tableau, opts: SolverOptions, lanes: int,
                  samples: int, *, barrier: bool = True, refill_every: int = 8):
    """Pure function ``(y0s (N, D), params (N, P), t0, t1, n_valid (1,)) -> (ys (N, S, D), fin (N, D + 3))``.

    Only the first ``n_valid`` rows are integrated (the rest pad a chunk to its compiled shape).

    ``fin`` rows are ``y_end, t_end, steps, code`` (code 0 success, 1 max_steps, 2 divergence
    event).  Unsaved samples (after a failure) are ``inf``, as in diffrax.
    """
    W, S = int(lanes), int(samples)
    A = tab.a
    E = tab.b_error
    rtol, atol = float(opts.rtol), float(opts.atol)
    exponent = 1.0 / tab.error_order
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
        # diffrax snaps a step ending within 100 ulp of t1 onto t1
        floor = lax.fori_loop(0, 100, lambda i, x: jnp.where(x == 0, -jnp.finfo(x.dtype).tiny,
                                                                 jnp.nextafter(x, -jnp.inf)), t1)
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
                # diffrax's first step is 0.01 (its initial-step heuristic is skipped for wrapped terms)
                tnext=jnp.where(take, jnp.minimum(t0 + 0.01, t1), lane["tnext"]),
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
            err = jnp.sqrt(jnp.sum(scaled * scaled, axis=0)) / math.sqrt(D)
            keep = err < 1
            factor = jnp.clip(0.9 * (1 / err) ** exponent, jnp.where(keep, 1.0, 0.2), jnp.where(keep, 10.0, 0.9))
            ntprev = jnp.where(keep, tnext, tprev)
            ntnext = ntprev + dt * factor
            ntprev = jnp.minimum(ntprev, t1)
            ntnext = jnp.where(ntnext > floor, jnp.where(keep, t1, ntprev + 0.5 * (t1 - ntprev)), ntnext)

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
            code = jnp.where(event, 2, lane["code"])
            done = act & (event | (tprev >= t1) | (nsteps >= max_steps))
            code = jnp.where(done & ~event & (tprev < t1), 1, code)
            lane = dict(lane, active=act & ~done, Y=Ynew, F=Fnew, tprev=tprev, tnext=tnext, nsteps=nsteps,
                        sidx=sidx, code=code)
            return lane, out_ys, out_fin, nxt

        lane, out_ys, out_fin, _ = lax.while_loop(cond, body, (lane0, out_ys, out_fin, jnp.asarray(0, i64)))
        _, out_fin = flush(lane, out_fin)
        return out_ys[:N * S].reshape(N, S, D), out_fin[:N]

    return run


def _diffrax_program(loop: CompiledLoop, opts: SolverOptions):
    """Fallback for solvers without a lane implementation: vmapped :func:`make_solver`."""
    one = make_solver(loop, opts)

    def run(y0s, params, t0, t1, n_valid):
        del n_valid  # padding rows are integrated too (vmap has no queue)
        out = jax.vmap(one, in_axes=(0, None, None, 0))(y0s, t0, t1, params)
        ys = jnp.where(jnp.isnan(out["y"]), jnp.inf, out["y"])  # same convention as the lane engine
        fin = jnp.concatenate([out["y_end"], out["t_end"][:, None], out["steps"][:, None].astype(jnp.float64),
                               out["code"][:, None].astype(jnp.float64)], axis=1)
        return ys, fin

    return run


# --------------------------------------------------------------------------- programs per device set

_prog_lock = threading.Lock()
_prog_cache: dict = {}


def _default_lanes(platform: str, per_shard: int) -> int:
    # CPU: enough lanes to amortise the per-operation cost of the loop body, few enough that
    # the tail of the queue (lanes idling at the end) stays short; GPU: one lane per sample.
    if platform == "cpu":
        return max(1, min(per_shard, 256))
    return max(1, per_shard)


def _devices(devices) -> list:
    if devices is None:
        return list(jax.local_devices())
    if isinstance(devices, int):
        avail = list(jax.local_devices())
        return avail[:max(1, min(devices, len(avail)))]
    return list(devices)


def _program(fused: FusedLoop, opts: SolverOptions, engine: str, chunk: int, devices: list, lanes: int | None):
    """Jitted ``(y0s, params, t0, t1) -> (ys, fin)`` for ``chunk`` samples split over ``devices``."""
    key = (id(fused), opts, engine, chunk, tuple(d.id for d in devices), lanes)
    with _prog_lock:
        hit = _prog_cache.get(key)
        if hit is not None and hit[0] is fused:
            return hit[1]
    ndev = len(devices)
    per_shard = chunk // ndev
    if engine == "lanes":
        W = lanes or _default_lanes(devices[0].platform, per_shard)
        run = _lane_program(fused.columns, fused.dim, fused.n_params, _tableau(opts.solver), opts,
                            min(W, per_shard), opts.samples,
                            # the cond barrier pays from a few lanes on (measured: 1 lane 0.87 ms without,
                            # 1.1 ms with, per Acrobot trajectory); GPUs fuse differently and pay a launch per cond
                            barrier=devices[0].platform == "cpu" and min(W, per_shard) >= 8)
    else:
        run = _diffrax_program(fused.loop, opts)
    if ndev > 1:
        mesh = Mesh(np.array(devices), ("d",))
        spec = PartitionSpec("d")
        sharded = jax.shard_map(run, mesh=mesh, in_specs=(spec, spec, PartitionSpec(), PartitionSpec(), spec),
                                out_specs=(spec, spec), check_vma=False)
        in_sharding = NamedSharding(mesh, spec)
        rep = NamedSharding(mesh, PartitionSpec())
    else:
        sharded = run
        in_sharding = rep = SingleDeviceSharding(devices[0])
    # in_shardings let host (NumPy) inputs go straight to their shards: no separate device_put calls
    jitted = jax.jit(sharded, in_shardings=(in_sharding, in_sharding, rep, rep, in_sharding))
    fn = (jitted, in_sharding)
    with _prog_lock:
        _prog_cache[key] = (fused, fn)
    return fn


_post_lock = threading.Lock()
_post_cache: dict = {}


def _post_program(loop: CompiledLoop):
    """Jitted ``(ys, fin, params) -> dict``: NaN masks, u, H, Hd on the samples and the field at the end."""
    with _post_lock:
        hit = _post_cache.get(id(loop))
        if hit is not None and hit[0] is loop:
            return hit[1]

    def post(ys, fin, params):
        D = ys.shape[-1]
        finite = jnp.all(jnp.isfinite(ys), axis=-1)
        safe = jnp.where(finite[..., None], ys, 0.0)
        per_sample = jax.vmap(lambda yy, p: (
            jax.vmap(loop.control)(yy), jax.vmap(loop.energy, in_axes=(0, None))(yy, p),
            jax.vmap(loop.storage, in_axes=(0, None))(yy, p)))
        u, H, Hd = per_sample(safe, params)
        y_end = fin[:, :D]
        y_safe = jnp.where(jnp.all(jnp.isfinite(y_end), axis=1)[:, None], y_end, 0.0)
        rhs_end = jax.vmap(lambda y, p: loop.rhs(0.0, y, p))(y_safe, params)
        nan = jnp.nan
        return {"y": jnp.where(finite[..., None], ys, nan), "u": jnp.where(finite[..., None], u, nan),
                "H": jnp.where(finite, H, nan), "Hd": jnp.where(finite, Hd, nan), "rhs_end": rhs_end}

    fn = jax.jit(post)
    with _post_lock:
        _post_cache[id(loop)] = (loop, fn)
    return fn


def _theta_program(loop: CompiledLoop):
    """Jitted ``params (N, P) -> theta (N, k)``, cached per loop."""
    with _post_lock:
        hit = _post_cache.get(("theta", id(loop)))
        if hit is not None and hit[0] is loop:
            return hit[1]
    fn = jax.jit(jax.vmap(loop.theta))
    with _post_lock:
        _post_cache[("theta", id(loop))] = (loop, fn)
    return fn


@functools.lru_cache(maxsize=64)
def _sample_times_cached(t0: float, t1: float, samples: int) -> np.ndarray:
    return np.asarray(jnp.linspace(t0, t1, samples))  # exactly simulate's sample times


def _sample_times(t0: float, t1: float, samples: int) -> np.ndarray:
    return _sample_times_cached(t0, t1, samples).copy()


def decode_codes(code: np.ndarray, y_end: np.ndarray, rhs_end: np.ndarray) -> np.ndarray:
    """Vectorised :func:`idapbc.simulate.decode_status`: indices into ``simulate._CODES``."""
    code = np.asarray(code, dtype=int).copy()
    bad_end = ~np.all(np.isfinite(y_end), axis=-1)
    bad_rhs = ~np.all(np.isfinite(rhs_end), axis=-1)
    nonfinite = _CODES.index(Status.NONFINITE)
    code[(code == _CODES.index(Status.DIVERGED)) & bad_end] = nonfinite
    code[(code == _CODES.index(Status.MAX_STEPS)) & bad_rhs] = nonfinite
    return code


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class BatchSolution:
    """Result of :func:`simulate_batch`: ``N`` closed-loop simulations sampled at ``t``.

    Arrays have the sample index first.  After a failure a sample's rows past the failure
    time are NaN (as in :class:`idapbc.Solution`).  ``codes`` index
    ``idapbc.simulate._CODES``; :attr:`status` gives the :class:`Status` of each sample.
    ``params`` holds every plant parameter of every sample (columns ``parameter_names``) and
    ``theta`` the true values of the parameters the controller estimates
    (``uncertain_names``; empty for non-adaptive controllers).
    """

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    H: np.ndarray
    Hd: np.ndarray
    codes: np.ndarray
    t_final: np.ndarray
    steps: np.ndarray
    y_end: np.ndarray
    x0: np.ndarray
    xi0: np.ndarray
    params: np.ndarray
    theta: np.ndarray
    parameter_names: tuple
    uncertain_names: tuple
    coordinate_names: tuple
    momentum_names: tuple
    state_names: tuple
    q_e: tuple
    angles: tuple
    system: str
    controller: str
    options: SolverOptions
    engine: str = "lanes"
    wall_time: float = float("nan")

    # ------------------------------------------------------------------ views
    def __len__(self) -> int:
        return int(self.codes.shape[0])

    @property
    def n(self) -> int:
        return len(self.coordinate_names)

    @property
    def q(self) -> np.ndarray:
        return self.y[..., :self.n]

    @property
    def p(self) -> np.ndarray:
        return self.y[..., self.n:2 * self.n]

    @property
    def xi(self) -> np.ndarray:
        return self.y[..., 2 * self.n:]

    @property
    def columns(self) -> list[str]:
        return list(self.coordinate_names + self.momentum_names + self.state_names)

    @property
    def status(self) -> np.ndarray:
        """:class:`Status` of every sample (object array)."""
        return np.array([_CODES[int(c)] for c in self.codes], dtype=object)

    @property
    def success(self) -> np.ndarray:
        return self.codes == 0

    def param(self, name: str) -> np.ndarray:
        """Values of the plant parameter ``name`` over the samples."""
        if name not in self.parameter_names:
            raise ParameterError(f"no plant parameter {name!r}; known: {', '.join(self.parameter_names)}")
        return self.params[:, self.parameter_names.index(name)]

    def status_counts(self) -> dict[str, int]:
        return {s.value: int(np.sum(self.codes == i)) for i, s in enumerate(_CODES) if np.any(self.codes == i)}

    def message(self, i: int) -> str:
        """The advice :func:`idapbc.simulate` would print for sample ``i``."""
        status = _CODES[int(self.codes[i])]
        worst = ""
        if status is not Status.SUCCESS:
            end = self.y_end[i]
            mags = np.where(np.isfinite(end), np.abs(end), np.inf)
            worst = self.columns[int(np.argmax(mags))]
        return _advice(status, float(self.t_final[i]), self.options, worst)

    def solution(self, i: int) -> Solution:
        """Sample ``i`` as an :class:`idapbc.Solution` (the same object :func:`simulate` returns)."""
        n = self.n
        y = self.y[i]
        return Solution(
            t=self.t.copy(), q=y[:, :n].copy(), p=y[:, n:2 * n].copy(), xi=y[:, 2 * n:].copy(),
            u=self.u[i].copy(), H=self.H[i].copy(), Hd=self.Hd[i].copy(), status=_CODES[int(self.codes[i])],
            message=self.message(i), t_final=float(self.t_final[i]), steps=int(self.steps[i]),
            coordinate_names=self.coordinate_names, momentum_names=self.momentum_names,
            state_names=self.state_names, system=self.system, controller=self.controller,
            options=self.options, plant_values=dict(zip(self.parameter_names, self.params[i].tolist())))

    # ------------------------------------------------------------------ metrics
    def metrics(self, *, tol: float = 1e-2, band: float = 0.05) -> dict[str, np.ndarray]:
        """Per-sample metrics (:mod:`idapbc.metrics`), NaN where undefined.

        * ``success``: the integration completed (status success);
        * ``converged``: success and, at ``t1``, ``|q - q_e| <= tol`` (angles modulo 2 pi) and
          ``|p| <= tol``;
        * ``final_error``: ``|q(t1) - q_e|`` (angles wrapped);
        * ``settling_time``: first time after which ``|q - q_e|`` stays within ``band``;
        * ``max_abs_u``, ``control_energy`` (``int |u|^2 dt``, trapezoidal on the samples);
        * ``estimate_error``: ``|theta_hat(t1) - theta|`` for a controller estimating plant
          parameters (``uncertain_names``), NaN otherwise.
        """
        q, p = self.q, self.p
        success = self.success
        final_q, final_p = q[:, -1], p[:, -1]
        with np.errstate(invalid="ignore"):
            converged = success & _metrics.converged(final_q, final_p, self.q_e, self.angles, tol)
            err = _metrics.error_norm(q, self.q_e, self.angles)
            settle = _metrics.settling_time(self.t, err, band)
            settle = np.where(success, settle, np.nan)
            if self.theta.shape[1] and self.xi.shape[-1] == self.theta.shape[1]:
                est = _metrics.estimate_error(self.xi[:, -1], self.theta)
            else:
                est = np.full(len(self), np.nan)
            return {
                "success": success, "converged": converged, "final_error": err[:, -1], "settling_time": settle,
                "max_abs_u": np.where(success, _metrics.max_abs_input(self.u), np.nan),
                "control_energy": np.where(success, _metrics.control_energy(self.t, self.u), np.nan),
                "estimate_error": est,
            }


# --------------------------------------------------------------------------- inputs


def _as_rows(name: str, value, width: int, count: int | None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise SimulationInputError(f"{name} must be an array of numbers, got {type(value).__name__}") from None
    if arr.ndim == 1 and arr.size == width:
        arr = arr[None, :]
    if width == 0 and arr.size == 0:
        arr = np.zeros((count or 1, 0))
    if arr.ndim != 2 or arr.shape[1] != width:
        raise SimulationInputError(f"{name} must have shape (N, {width}) or ({width},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[:5].tolist()
        raise SimulationInputError(f"{name} must be finite; non-finite entries at (sample, column) {bad}")
    return arr


def batch_parameters(plant: Plant, param_values: Mapping[str, Any] | None, count: int | None) -> np.ndarray:
    """Plant parameter matrix ``(N, P)``: ``plant``'s values with the columns in ``param_values`` replaced.

    Values are checked like :meth:`Plant.of` does (finite, sign of their kind, positive-definite
    inertia where system parameters change); the error names the offending samples.
    """
    names = plant.parameter_names
    base = plant.parameter_vector()
    param_values = dict(param_values or {})
    cols = {}
    for name, val in param_values.items():
        if name not in names:
            raise ParameterError(f"plant of {plant.system.name!r} has no parameter {name!r}; known: {', '.join(names)}")
        arr = np.atleast_1d(np.asarray(val, dtype=float)).ravel()
        cols[name] = arr
    sizes = {a.size for a in cols.values() if a.size != 1}
    if count is not None:
        sizes.add(count)
    if len(sizes) > 1:
        raise SimulationInputError(f"param_values and x0s disagree on the number of samples: {sorted(sizes)}")
    N = sizes.pop() if sizes else 1
    out = np.tile(base, (N, 1))
    kinds = {p.name: p.kind for p in plant.parameters}
    for name, arr in cols.items():
        col = np.broadcast_to(arr, (N,))
        bad = ~np.isfinite(col)
        if kinds[name] == "positive":
            bad |= ~(col > 0)
        elif kinds[name] == "nonnegative":
            bad |= ~(col >= 0)
        if np.any(bad):
            idx = np.flatnonzero(bad)
            raise ParameterError(
                f"parameter {name!r} must be {'finite' if kinds[name] == 'real' else kinds[name]}; samples "
                f"{idx[:5].tolist()}{'...' if idx.size > 5 else ''} have {col[idx[:5]].tolist()}")
        out[:, names.index(name)] = col
    sys_names = set(plant.system.parameter_names)
    if any(name in sys_names for name in cols):
        _check_inertia_batch(plant.system, out[:, :len(plant.system.parameters)])
    return out


def _check_inertia_batch(system: MechanicalSystem, values: np.ndarray, samples: int = 32) -> None:
    """Vectorised :meth:`MechanicalSystem.check_inertia` over parameter sets (rows of ``values``)."""
    uniq, inverse = np.unique(values, axis=0, return_inverse=True)
    rng = np.random.default_rng(0)
    qs = rng.uniform(-np.pi, np.pi, size=(samples, system.n))
    qs[0] = 0.0
    Mnum = numpy_function([system.q, system.parameter_symbols], system.M)
    mats = Mnum(qs[None, :, :], uniq[:, None, :])  # (U, samples, n, n)
    eig = np.linalg.eigvalsh(mats).min(axis=-1).min(axis=-1)
    bad_u = ~np.isfinite(mats).all(axis=(1, 2, 3)) | ~(eig > 0)
    if np.any(bad_u):
        bad = np.flatnonzero(bad_u[inverse.ravel()])
        raise ModelError(
            f"M(q) of {system.name} is not positive definite for samples {bad[:5].tolist()}"
            f"{'...' if bad.size > 5 else ''} (e.g. {dict(zip(system.parameter_names, values[bad[0]].tolist()))}); "
            "narrow the swept parameter ranges")


# --------------------------------------------------------------------------- entry point


def simulate_batch(plant: Plant | MechanicalSystem, controller: Controller, x0s, t1: float, *,
                   xi0s=None, param_values: Mapping[str, Any] | None = None, t0: float = 0.0,
                   samples: int = 201, solver: str = "tsit5", rtol: float = 1e-8, atol: float = 1e-10,
                   max_steps: int = 200_000, divergence: float = 1e6, chunk_size: int | None = None,
                   progress: bool = False, engine: str = "auto", lanes: int | None = None,
                   devices=None, varying: Sequence[str] | None = None, specialize: bool = True) -> BatchSolution:
    """Simulate ``controller`` on ``plant`` for many initial states and plant parameter sets.

    Parameters
    ----------
    plant: the base plant; its parameter values apply wherever ``param_values`` says nothing.
    controller: any :class:`Controller` (its state starts at ``xi0s``, default
        ``controller.default_xi0()``).
    x0s: initial ``(q, p)``, shape ``(N, 2n)`` (or ``(2n,)``, shared by all samples).
    t1: final time (> t0), shared by all samples.
    param_values: plant parameter values by name (``friction``, ``friction_q1``, masses,
        ``theta``...), each a scalar or an array of N values.
    samples, solver, rtol, atol, max_steps, divergence: as :func:`idapbc.simulate`.
    chunk_size: samples per compiled call (default: all; every chunk has the same shape, the
        last one is padded, so one compilation serves all chunks).
    progress: show a tqdm bar over the chunks.
    engine: ``"lanes"`` (tsit5/dopri5: per-lane adaptive steps with lane refill),
        ``"diffrax"`` (vmapped :func:`idapbc.simulate.make_solver`, any solver) or ``"auto"``.
    lanes: lanes per device for the lane engine (default 256 on CPU, one per sample on GPU).
    devices: devices to split the batch over (a count, a list, default all local devices).
    varying, specialize: the lane engine folds the plant parameters that do not vary into its
        compiled field; ``varying`` names those that stay arguments (default: the keys of
        ``param_values``; a sweep passes its swept names so that all its chunks share one
        program).  ``specialize=False`` keeps every parameter an argument (one program for
        any values).

    Every sample carries its own status and failure time; none aborts the batch.
    """
    require_x64("simulate_batch()")
    if not isinstance(controller, Controller):
        raise SimulationInputError(f"controller must be a Controller, got {type(controller).__name__}")
    plant = _as_plant(plant)
    system = plant.system
    n, k = system.n, controller.n_states
    opts = solver_options(t0, t1, solver=solver, rtol=rtol, atol=atol, max_steps=max_steps,
                          divergence=divergence, samples=samples)
    if engine not in ("auto", "lanes", "diffrax"):
        raise SimulationInputError(f"engine must be 'auto', 'lanes' or 'diffrax', got {engine!r}")
    if engine == "auto":
        engine = "lanes" if solver in LANE_SOLVERS else "diffrax"
    if engine == "lanes" and solver not in LANE_SOLVERS:
        raise SimulationInputError(f"the lane engine implements {', '.join(LANE_SOLVERS)}; use engine='diffrax' "
                                   f"for {solver!r}")
    X0 = _as_rows("x0s", x0s, 2 * n, None)
    XI = _as_rows("xi0s", controller.default_xi0() if xi0s is None else xi0s, k, None)
    counts = {a.shape[0] for a in (X0, XI) if a.shape[0] != 1}
    if len(counts) > 1:
        raise SimulationInputError(f"x0s and xi0s disagree on the number of samples: {sorted(counts)}")
    params = batch_parameters(plant, param_values, counts.pop() if counts else None)
    N = params.shape[0]
    if N == 1 and max(X0.shape[0], XI.shape[0]) > 1:
        N = max(X0.shape[0], XI.shape[0])
        params = np.tile(params, (N, 1))
    X0 = np.broadcast_to(X0, (N, 2 * n))
    XI = np.broadcast_to(XI, (N, k))
    Y0 = np.concatenate([X0, XI], axis=1)
    if chunk_size is not None and (not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1):
        raise SimulationInputError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    if lanes is not None and (not isinstance(lanes, (int, np.integer)) or lanes < 1):
        raise SimulationInputError(f"lanes must be a positive integer, got {lanes!r}")

    if not specialize:
        varying = None
    elif varying is None:
        varying = tuple(param_values or ())
    fused = fused_loop(plant, controller, varying)
    loop = fused.loop
    devs = _devices(devices)
    # With chunk_size every call has that shape (a sweep's chunks share one program); padding
    # rows are never integrated by the lane engine.
    chunk = int(chunk_size) if chunk_size else N
    ndev = max(1, min(len(devs), chunk))
    devs = devs[:ndev]
    chunk = -(-chunk // ndev) * ndev  # equal shards
    prog, in_sharding = _program(fused, opts, engine, chunk, devs, lanes)
    post = _post_program(loop)

    started = time.perf_counter()
    cat: dict[str, np.ndarray] = {}
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=N, unit="sim", desc=f"{system.name}/{controller.key}")

    per_shard = chunk // ndev

    def layout(m):
        """Rows of the first m samples in a chunk: dealt round-robin so every shard gets its share."""
        j = np.arange(m)
        return (j % ndev) * per_shard + j // ndev, np.array([(m - d + ndev - 1) // ndev for d in range(ndev)])

    def launch(lo):
        m = min(N, lo + chunk) - lo
        rows, n_valid = layout(m)
        idx = np.full(chunk, lo)
        idx[rows] = lo + np.arange(m)
        y0c = np.ascontiguousarray(Y0[idx])
        pc = np.ascontiguousarray(params[idx])
        pv = fused.parameter_columns(params[idx]) if engine == "lanes" else pc
        ys, fin_ = prog(y0c, pv, np.float64(t0), np.float64(t1), n_valid.astype(np.int64))
        out = post(ys, fin_, jax.device_put(pc, in_sharding))
        out["fin"] = fin_
        return out, rows

    try:
        starts = list(range(0, N, chunk))
        pending = launch(starts[0])
        for j, lo in enumerate(starts):
            out, rows = pending
            if j + 1 < len(starts):
                pending = launch(starts[j + 1])  # dispatched before this chunk is fetched: overlaps
            out = jax.device_get(out)
            m = rows.size
            if len(starts) == 1 and m == chunk and ndev == 1:
                cat = {key: np.asarray(v) for key, v in out.items()}
            else:
                for key, v in out.items():
                    if key not in cat:
                        cat[key] = np.empty((N,) + v.shape[1:], dtype=v.dtype)
                    cat[key][lo:lo + m] = v[rows]
            if bar is not None:
                bar.update(m)
    finally:
        if bar is not None:
            bar.close()
    D = fused.dim
    fin = cat["fin"]
    y_end = fin[:, :D]
    codes = decode_codes(fin[:, D + 2].astype(int), y_end, cat["rhs_end"])
    theta = np.asarray(_theta_program(loop)(params)) if controller.uncertain_names else np.zeros((N, 0))
    wall = time.perf_counter() - started
    design = controller.design
    return BatchSolution(
        t=_sample_times(float(t0), float(t1), opts.samples),
        y=cat["y"], u=cat["u"].reshape(N, opts.samples, -1), H=cat["H"], Hd=cat["Hd"], codes=codes,
        t_final=fin[:, D].copy(), steps=fin[:, D + 1].astype(np.int64), y_end=y_end.copy(), x0=np.array(X0),
        xi0=np.array(XI), params=params, theta=theta, parameter_names=plant.parameter_names,
        uncertain_names=tuple(controller.uncertain_names), coordinate_names=tuple(s.name for s in system.q),
        momentum_names=tuple(s.name for s in system.p), state_names=tuple(controller.state_names),
        q_e=tuple(design.q_e), angles=tuple(system.angles), system=system.name, controller=controller.key,
        options=opts, engine=engine, wall_time=wall)
