"""Batched closed-loop simulation: many initial conditions and plant parameter sets in one call.

:func:`simulate_batch` integrates ``N`` closed loops (any system, any controller) whose initial
states and plant parameters (friction, masses, theta... by name) differ, and returns a
:class:`BatchSolution` with one status per sample: a sample that diverges, exhausts its step
budget or hits a singular control law is reported as such and never aborts the batch.

Engines (the vocabulary of :func:`idapbc.sim.runner.simulate`, ``ENGINES``):

* ``jax``: ``jax.vmap`` of :func:`idapbc.sim.runner.integrator` (diffrax's ``diffeqsolve``, any
  solver) on **one fused right-hand side**, the same as :func:`idapbc.sim.runner`'s
  (:func:`idapbc.control.compile.fused_field`), with the plant parameters that do not vary folded
  in.  **One shard per device**: the batch is split over the local devices with ``shard_map``;
  on CPU :func:`idapbc.configure` asks XLA for one CPU device per core (``jax_num_cpu_devices``)
  when called before JAX starts, so the shards run on all cores; on a GPU one shard.
* ``c``: the closed loop as generated C (:mod:`idapbc.sim.engine_c`; tsit5/dopri5, OpenMP over
  the samples, SIMD across trajectories where the CPU has it), diffrax's algorithm: the same
  steps to rounding.
* ``auto`` (the default): ``c`` where a C compiler is found and the run is supported, else ``jax``.

There was a third, a JAX "lane" engine (per-trajectory step sizes with lane refill); it was
removed because it never beat the C engine (docs/scale.md, "Batch engines").
"""

from __future__ import annotations

import functools
import time
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec, SingleDeviceSharding

from idapbc.control.compile import (
    CompiledLoop,
    FusedField,
    _as_plant,
    closed_loop_expressions,
    compile_loop,
    fused_field,
)
from idapbc.control.controllers.base import Controller
from idapbc.core import defaults as D
from idapbc.core._jax import require_x64
from idapbc.core._memo import Memo
from idapbc.errors import SimulationInputError
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.plant import Plant
from idapbc.sim.results import decode
from idapbc.sim.runner import ENGINES, Solution, SolverOptions, integrator, solver_options  # noqa: F401  (Solution re-exported)
from idapbc.sim.solution import BatchSolution, _as_rows, _check_inertia_batch, batch_parameters, resolve_options  # noqa: F401  (re-exported)

__all__ = ["simulate_batch", "BatchSolution", "FusedField", "fused_loop", "closed_loop_expressions",
           "batch_parameters", "decode_codes", "ENGINES"]

#: Former name of :func:`idapbc.control.compile.fused_field` (kept for callers of the batch module).
fused_loop = fused_field
FusedLoop = FusedField


def _jax_program(fused: FusedField, opts: SolverOptions):
    """``jax.vmap`` of :func:`idapbc.sim.runner.integrator` on the fused, folded field."""
    one = integrator(fused.rhs, opts)

    def run(y0s, params, t0, t1, n_valid):
        del n_valid  # padding rows are integrated too (vmap has no queue)
        _, ys, t_end, y_end, code, steps = jax.vmap(one, in_axes=(0, None, None, 0))(y0s, t0, t1, params)
        fin = jnp.concatenate([y_end, t_end[:, None], steps[:, None].astype(jnp.float64),
                               code[:, None].astype(jnp.float64)], axis=1)
        return ys, fin

    return run


# --------------------------------------------------------------------------- programs per device set

_programs = Memo()


def _devices(devices) -> list:
    if devices is None:
        return list(jax.local_devices())
    if isinstance(devices, int):
        avail = list(jax.local_devices())
        return avail[:max(1, min(devices, len(avail)))]
    return list(devices)


def _program(fused: FusedField, opts: SolverOptions, chunk: int, devices: list):
    """Jitted ``(y0s, params, t0, t1, n_valid) -> (ys, fin)`` for ``chunk`` samples split over ``devices``."""
    key = (opts, chunk, tuple(d.id for d in devices))
    return _programs.get(fused, key, lambda: _build_program(fused, opts, chunk, devices))


def _build_program(fused: FusedField, opts: SolverOptions, chunk: int, devices: list):
    ndev = len(devices)
    in_sharding: Any
    rep: Any
    run = _jax_program(fused, opts)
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
    return jitted, in_sharding


def _post_program(loop: CompiledLoop, fused: FusedField):
    """Jitted ``(ys, fin, params, varying) -> dict``: NaN masks, u, H, Hd on the samples and the
    field at the end (the integrated, folded one)."""
    def post(ys, fin, params, pv):
        dim = ys.shape[-1]
        finite = jnp.all(jnp.isfinite(ys), axis=-1)
        safe = jnp.where(finite[..., None], ys, 0.0)
        per_sample = jax.vmap(lambda yy, p: (
            jax.vmap(loop.control)(yy), jax.vmap(loop.energy, in_axes=(0, None))(yy, p),
            jax.vmap(loop.storage, in_axes=(0, None))(yy, p)))
        u, H, Hd = per_sample(safe, params)
        y_end = fin[:, :dim]
        y_safe = jnp.where(jnp.all(jnp.isfinite(y_end), axis=1)[:, None], y_end, 0.0)
        rhs_end = jax.vmap(lambda y, p: fused.rhs(0.0, y, p))(y_safe, pv)
        nan = jnp.nan
        return {"y": jnp.where(finite[..., None], ys, nan), "u": jnp.where(finite[..., None], u, nan),
                "H": jnp.where(finite, H, nan), "Hd": jnp.where(finite, Hd, nan), "rhs_end": rhs_end}

    return _programs.get(fused, ("post", loop), lambda: jax.jit(post))


def _theta_program(loop: CompiledLoop):
    """Jitted ``params (N, P) -> theta (N, k)``."""
    return _programs.get(loop, "theta", lambda: jax.jit(jax.vmap(loop.theta)))


@functools.lru_cache(maxsize=64)
def _sample_times_cached(t0: float, t1: float, samples: int) -> np.ndarray:
    return np.asarray(jnp.linspace(t0, t1, samples))  # exactly simulate's sample times


def _sample_times(t0: float, t1: float, samples: int) -> np.ndarray:
    return _sample_times_cached(t0, t1, samples).copy()


def decode_codes(code: np.ndarray, y_end: np.ndarray, rhs_end: np.ndarray) -> np.ndarray:
    """Vectorised :func:`idapbc.sim.runner.decode_status`: :class:`Status` codes."""
    return decode(code, y_end, rhs_end)


# --------------------------------------------------------------------------- engines

#: Former engine names, refused with what to pass instead.
_REMOVED = {"lanes": "the JAX lane engine was removed (docs/scale.md, 'Batch engines'); use 'c' or 'jax'",
            "diffrax": "vmapped diffrax is now called 'jax'"}


def _engine(engine: str, controller: Controller, solver: str, devices) -> str:
    """The engine that runs: ``jax`` or ``c`` (``auto``: C where a compiler is found and the run is
    supported, and no ``devices`` were asked for; else JAX)."""
    if engine not in ENGINES:
        from idapbc.core.registry import engines

        if engine in engines():
            from idapbc.sim.engines import refuse_in_batch

            refuse_in_batch(engine)
        why = f" ({_REMOVED[engine]})" if engine in _REMOVED else ""
        raise SimulationInputError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}{why}")
    if engine == "c" and devices is not None:
        raise SimulationInputError("devices applies to engine='jax' (JAX devices); the C engine runs one "
                                   "OpenMP thread per core: drop devices or pass engine='jax'")
    if engine != "auto":
        return engine
    from idapbc.native import toolchain
    from idapbc.sim import engine_c

    return "c" if devices is None and toolchain.available() and not engine_c.supported(controller, solver=solver) \
        else "jax"


def _bar(progress: bool, N: int, system, controller: Controller):
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=N, unit="sim", desc=f"{system.name}/{controller.key}")


# --------------------------------------------------------------------------- entry point


def _batch_c(plant: Plant, controller: Controller, Y0, X0, XI, params, t0: float, t1: float, opts, varying,
             chunk: int, progress: bool):
    """:func:`simulate_batch` on the C engine: one call per chunk of ``chunk`` samples, OpenMP over
    its samples (a trajectory's values do not depend on the chunk it is in)."""
    from idapbc.sim import engine_c

    reason = engine_c.supported(controller, solver=opts.solver)
    if reason:
        raise engine_c.CEngineUnsupported(reason)
    if not engine_c.available():
        raise engine_c.CEngineUnavailable(engine_c.compiler_problem())
    loop = engine_c.c_loop(plant, controller, opts.solver, tuple(varying))
    names = plant.parameter_names
    pv = np.ascontiguousarray(params[:, [names.index(v) for v in loop.varying]])
    N, system = Y0.shape[0], plant.system
    started = time.perf_counter()
    parts = []
    bar = _bar(progress, N, system, controller)
    try:
        for lo in range(0, N, chunk):
            out = loop.run(Y0[lo:lo + chunk], pv[lo:lo + chunk], t0, t1, opts)
            parts.append((out, engine_c.batch_arrays(loop, out, pv[lo:lo + chunk])))
            if bar is not None:
                bar.update(out["ys"].shape[0])
    finally:
        if bar is not None:
            bar.close()
    if len(parts) == 1:
        out, arr = parts[0]
    else:
        out = {k: np.concatenate([p[0][k] for p in parts]) for k in parts[0][0]}
        arr = {k: np.concatenate([p[1][k] for p in parts]) for k in parts[0][1]}
    wall = time.perf_counter() - started
    return BatchSolution(
        t=np.linspace(t0, t1, opts.samples), y=arr["y"], u=arr["u"], H=arr["H"], Hd=arr["Hd"], codes=arr["codes"],
        t_final=out["t_end"].copy(), steps=out["steps"].astype(np.int64), y_end=out["y_end"].copy(),
        x0=np.array(X0), xi0=np.array(XI), params=params,
        theta=arr["theta"] if controller.uncertain_names else np.zeros((N, 0)), parameter_names=plant.parameter_names,
        uncertain_names=tuple(controller.uncertain_names), coordinate_names=tuple(s.name for s in system.q),
        momentum_names=tuple(s.name for s in system.p), state_names=tuple(controller.state_names),
        q_e=tuple(controller.design.q_e), angles=tuple(system.angles), system=system.name,
        controller=controller.key, options=opts, engine=loop.engine_label, wall_time=wall, u_max=plant.u_max,
        storage_name=controller.storage_name)


def simulate_batch(plant: Plant | MechanicalSystem, controller: Controller, x0s, t1: float, *,
                   xi0s=None, param_values: Mapping[str, Any] | None = None, t0: float = 0.0,
                   samples: int = D.SAMPLES, solver: str = D.SOLVER, rtol: float = D.RTOL, atol: float = D.ATOL,
                   max_steps: int = D.MAX_STEPS, divergence: float = D.DIVERGENCE, chunk_size: int | None = None,
                   progress: bool = False, engine: str = "auto", devices=None,
                   varying: Sequence[str] | None = None, specialize: bool = True,
                   dt0: float = D.DT0, options: SolverOptions | None = None) -> BatchSolution:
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
    samples, solver, rtol, atol, max_steps, divergence, dt0, options: as :func:`idapbc.sim.runner.simulate`.
    chunk_size: samples per call (default: all).  JAX: every chunk has the same shape, the last
        one is padded, so one compilation serves all chunks; C: one call per chunk.
    progress: show a tqdm bar over the chunks.
    engine: ``"auto"`` (the default: ``"c"`` where a C compiler is found and the run is supported
        (tsit5/dopri5, no estimator) and ``devices`` is not given, else ``"jax"``), ``"jax"``
        (``jax.vmap`` of diffrax's ``diffeqsolve`` on the fused field, any solver, sharded over
        ``devices``) or ``"c"`` (the closed loop as generated C, :mod:`idapbc.sim.engine_c`,
        OpenMP over samples; tsit5/dopri5; without a compiler the JAX engine runs, after a
        one-line note).  The engine that ran is :attr:`BatchSolution.engine` (``jax``, ``c`` or
        ``c-simdW``).  The former ``"lanes"`` and ``"diffrax"`` are refused.
    devices: JAX devices to split the batch over (a count, a list, default all local devices);
        refused with ``engine="c"``.
    varying, specialize: both engines fold the plant parameters that do not vary into their
        compiled field; ``varying`` names those that stay arguments (default: the keys of
        ``param_values``; a sweep passes its swept names so that all its chunks share one
        program).  ``specialize=False`` keeps every parameter an argument (one program for
        any values).

    Every sample carries its own status and failure time; none aborts the batch.
    """
    if not isinstance(controller, Controller):
        raise SimulationInputError(f"controller must be a Controller, got {type(controller).__name__}")
    given = resolve_options(options, solver=solver, rtol=rtol, atol=atol, max_steps=max_steps,
                            divergence=divergence, samples=samples, dt0=dt0)
    solver = given["solver"]
    engine = _engine(engine, controller, solver, devices)
    if engine == "jax":
        require_x64("simulate_batch()")
    plant = _as_plant(plant)
    system = plant.system
    n, k = system.n, controller.n_states
    opts = solver_options(t0, t1, **given)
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
    from idapbc.model.systems.definiteness import check_start

    check_start(system, X0[:, :n], params[:, :len(system.parameters)])
    Y0 = np.concatenate([X0, XI], axis=1)
    if chunk_size is not None and (not isinstance(chunk_size, (int, np.integer)) or chunk_size < 1):
        raise SimulationInputError(f"chunk_size must be a positive integer, got {chunk_size!r}")

    if not specialize:
        varying = None
    elif varying is None:
        varying = tuple(param_values or ())
    if engine == "c":
        from idapbc.sim import engine_c

        try:
            return _batch_c(plant, controller, Y0, X0, XI, params, float(t0), float(t1), opts,
                            plant.parameter_names if varying is None else varying,
                            int(chunk_size) if chunk_size else max(N, 1), progress)
        except engine_c.CEngineUnavailable as exc:  # no compiler, or the build failed: JAX, with a note
            engine_c.note_fallback(exc)
            engine = "jax"
            require_x64("simulate_batch()")
    fused = fused_field(plant, controller, varying)
    loop = compile_loop(plant, controller)
    devs = _devices(devices)
    # With chunk_size every call has that shape (a sweep's chunks share one program).
    chunk = int(chunk_size) if chunk_size else N
    ndev = max(1, min(len(devs), chunk))
    devs = devs[:ndev]
    chunk = -(-chunk // ndev) * ndev  # equal shards
    prog, in_sharding = _program(fused, opts, chunk, devs)
    post = _post_program(loop, fused)

    started = time.perf_counter()
    cat: dict[str, np.ndarray] = {}
    bar = _bar(progress, N, system, controller)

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
        pv = fused.parameter_columns(params[idx])
        ys, fin_ = prog(y0c, pv, np.float64(t0), np.float64(t1), n_valid.astype(np.int64))
        out = post(ys, fin_, jax.device_put(pc, in_sharding), jax.device_put(pv, in_sharding))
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
    dim = fused.dim
    fin = cat["fin"]
    y_end = fin[:, :dim]
    codes = decode_codes(fin[:, dim + 2].astype(int), y_end, cat["rhs_end"])
    theta = np.asarray(_theta_program(loop)(params)) if controller.uncertain_names else np.zeros((N, 0))
    wall = time.perf_counter() - started
    design = controller.design
    return BatchSolution(
        t=_sample_times(float(t0), float(t1), opts.samples),
        y=cat["y"], u=cat["u"].reshape(N, opts.samples, -1), H=cat["H"], Hd=cat["Hd"], codes=codes,
        t_final=fin[:, dim].copy(), steps=fin[:, dim + 1].astype(np.int64), y_end=y_end.copy(), x0=np.array(X0),
        xi0=np.array(XI), params=params, theta=theta, parameter_names=plant.parameter_names,
        uncertain_names=tuple(controller.uncertain_names), coordinate_names=tuple(s.name for s in system.q),
        momentum_names=tuple(s.name for s in system.p), state_names=tuple(controller.state_names),
        q_e=tuple(design.q_e), angles=tuple(system.angles), system=system.name, controller=controller.key,
        options=opts, engine=engine, wall_time=wall, u_max=plant.u_max, storage_name=controller.storage_name)
