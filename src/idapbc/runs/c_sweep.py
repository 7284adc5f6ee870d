"""Sweep chunks on the C engine: pipelined blocks of rows through one compiled closed loop."""

from __future__ import annotations

from typing import Any

import numpy as np

from idapbc.runs.c_plan import Plan, _lazy_design, _realise
from idapbc.sim.engine_c import batch_arrays


class _PlantInfo:
    """What a sweep asks of its plant (names, values, kinds, units), from a plan; the real plant
    (SymPy) is built only to check the inertia of swept system parameters."""

    def __init__(self, plan: Plan):
        from types import SimpleNamespace

        info = plan.plant_info
        self._plan = plan
        self.parameter_names = tuple(info["names"])
        self.parameters = tuple(SimpleNamespace(name=n, kind=k, unit=u) for n, k, u in info["parameters"])
        self.u_max = info["u_max"]
        self._base = np.asarray(info["base"], dtype=float)

    def parameter_vector(self) -> np.ndarray:
        return self._base.copy()

    @property
    def system(self):
        return _SystemInfo(self._plan)

#: Per worker process: (plan key, spec digest) -> (spec, context, x0s, xi0s, params).
_WORKER_MEMO: dict = {}


class _SystemInfo:
    def __init__(self, plan: Plan):
        self._plan = plan
        self.parameter_names = tuple(plan.plant_info["system_parameter_names"])
        self.name = plan.plant_info["system"]

    def __getattr__(self, name):  # M, q, parameter_symbols...: the realised system (SymPy)
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(_realise(self._plan).plant.system, name)


def sweep_context(plan: Plan):
    """A :class:`idapbc.runs.sweep_spec.SweepContext` from a plan (no SymPy, no JAX)."""
    from idapbc.runs.sweep_spec import SweepContext

    n2 = 2 * plan.loop.n
    names = tuple(plan.meta["state_names_full"])
    return SweepContext(_PlantInfo(plan), None, plan.start[:n2].copy(), plan.start[n2:].copy(), names, plan.q_e)


#: Rows per integration call in :func:`iterate_chunks`' pipeline: a chunk of more rows is
#: integrated in blocks of at most this many, each block's outputs computed on the main thread
#: while the next block integrates, so that only the last block's work follows the last
#: integration (the rows are independent: the chunk's arrays are the same).
PIPELINE_ROWS = 1000


def _chunk_rows(spec, index: int) -> tuple[int, int]:
    lo = index * spec.chunk_size
    return lo, min(spec.total, lo + spec.chunk_size)


def _integrate(plan: Plan, spec, ctx, index: int, x0s, xi0s, params, rows: tuple[int, int] | None = None) -> tuple:
    """The C integration of chunk ``index`` (releases the GIL), or of its samples ``rows``
    ``(lo, hi)``: what :func:`_finish` needs."""
    from idapbc.sim.solution import batch_parameters, solver_options

    lo, hi = _chunk_rows(spec, index) if rows is None else rows
    sl = slice(lo, hi)
    opts = solver_options(0.0, spec.t1, solver=spec.solver, rtol=spec.rtol, atol=spec.atol,
                          max_steps=spec.max_steps, divergence=spec.divergence, samples=spec.samples)
    X0, XI = np.ascontiguousarray(x0s[sl]), np.ascontiguousarray(xi0s[sl])
    P = batch_parameters(ctx.plant, {k: v[sl] for k, v in params.items()}, hi - lo)
    names = ctx.plant.parameter_names
    pv = np.ascontiguousarray(P[:, [names.index(v) for v in plan.loop.varying]])
    out = plan.loop.run(np.concatenate([X0, XI], axis=1), pv, 0.0, spec.t1, opts)
    return index, lo, hi, opts, X0, XI, P, pv, out


def _finish(plan: Plan, spec, integrated: tuple) -> dict:
    """Outputs (u, H, Hd), metrics and verdicts of an integrated chunk: its arrays."""
    from idapbc.analysis.outcome import VERDICTS, verdicts_batch
    from idapbc.sim.solution import BatchSolution

    index, lo, hi, opts, X0, XI, P, pv, out = integrated
    N = hi - lo
    loop = plan.loop
    arr = batch_arrays(loop, out, pv)
    meta = plan.meta
    sol = BatchSolution(
        t=np.linspace(0.0, spec.t1, opts.samples), y=arr["y"], u=arr["u"], H=arr["H"], Hd=arr["Hd"],
        codes=arr["codes"], t_final=out["t_end"].copy(), steps=out["steps"].astype(np.int64),
        y_end=out["y_end"].copy(), x0=X0, xi0=XI, params=P,
        theta=arr["theta"] if plan.uncertain_names else np.zeros((N, 0)), parameter_names=plan.plant_info["names"],
        uncertain_names=plan.uncertain_names, coordinate_names=meta["coordinate_names"],
        momentum_names=meta["momentum_names"], state_names=meta["state_names"], q_e=plan.q_e, angles=plan.angles,
        system=meta["system"], controller=meta["controller"], options=opts, engine=loop.engine_label, u_max=meta["u_max"],
        storage_name=meta["storage_name"])
    # |q - q_e| at every sample, once, in C (the metrics' and the verdicts' costliest NumPy pass)
    err = loop.error_norm(sol.y, plan.q_e, plan.angles)
    m = sol.metrics(tol=spec.tol, band=spec.band, error_norm=err)
    from idapbc.sim.results import Status

    labels = [_LABELS[c] if 0 <= c < len(_LABELS) else Status(c).label for c in sol.codes.tolist()]
    verdicts = verdicts_batch(sol.t, sol.y, sol.Hd, plan.q_e, plan.angles, statuses=labels,
                              design=_lazy_design(plan), tol=spec.tol, error_norm=err)
    code_of = {v: i for i, v in enumerate(VERDICTS)}
    res: dict[str, Any] = {"verdict": np.fromiter((code_of[v] for v in verdicts), dtype=np.int64, count=N),
                           "index": np.int64(index), "digest": np.str_(spec.digest()), "sample": np.arange(lo, hi),
                           "codes": sol.codes.astype(np.int64), "t_final": sol.t_final, "steps": sol.steps,
                           "y_end": sol.y_end, "y_t1": sol.y[:, -1], "x0": np.concatenate([sol.x0, sol.xi0], axis=1),
                           "params": sol.params, "theta": sol.theta}
    res.update({f"metric_{k}": np.asarray(v) for k, v in m.items()})
    return res


def _status_labels() -> tuple[str, ...]:
    from idapbc.sim.results import Status

    return tuple(Status(i).label for i in range(len(Status)))


#: Status labels by code (``Status(code).label``), for a chunk's rows without an enum call each.
_LABELS = _status_labels()


def _join(parts: list[dict]) -> dict:
    """One chunk's arrays from its blocks' (:func:`_finish` of consecutive rows): the per-row
    arrays concatenated in row order, ``index`` and ``digest`` as they are."""
    if len(parts) == 1:
        return parts[0]
    return {k: v if k in ("index", "digest") else np.concatenate([p[k] for p in parts], axis=0)
            for k, v in parts[0].items()}


def compute_chunk(plan: Plan, spec, ctx, index: int, x0s, xi0s, params) -> dict:
    """:func:`idapbc.runs.sweep.compute_chunk` on the C engine: the same arrays, from the plan's loop."""
    return _finish(plan, spec, _integrate(plan, spec, ctx, index, x0s, xi0s, params))


def iterate_chunks(plan: Plan, spec, ctx, todo, x0s, xi0s, params, block_rows: int | None = None):
    """``(index, arrays)`` of each chunk in ``todo``, as :func:`compute_chunk` gives them, with
    the next block of rows integrating in a thread while this one's outputs, metrics and
    verdicts (single-threaded NumPy) are computed and the chunk written: the C call releases
    the GIL, so the second core is not left idle.  A chunk is integrated in blocks of at most
    ``block_rows`` rows (default :data:`PIPELINE_ROWS`), so that after the last integration only
    one block's work is left.  Each chunk's arrays are the same as alone."""
    from concurrent.futures import ThreadPoolExecutor

    per = max(1, int(block_rows or PIPELINE_ROWS))
    blocks = []
    for i in todo:
        lo, hi = _chunk_rows(spec, i)
        blocks += [(i, (a, min(hi, a + per))) for a in range(lo, hi, per)]
    if not blocks:
        return
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="idapbc-c-chunk")
    try:
        pending = pool.submit(_integrate, plan, spec, ctx, blocks[0][0], x0s, xi0s, params, blocks[0][1])
        parts: list[dict] = []
        for k, (i, _rows) in enumerate(blocks):
            integrated = pending.result()
            if k + 1 < len(blocks):
                j, rows = blocks[k + 1]
                pending = pool.submit(_integrate, plan, spec, ctx, j, x0s, xi0s, params, rows)
            parts.append(_finish(plan, spec, integrated))
            if k + 1 == len(blocks) or blocks[k + 1][0] != i:
                yield i, _join(parts)
                parts = []
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


class ChunkEngine:
    """The C engine's ``compute`` for :func:`idapbc.runs.sweep.run_sweep`: callable as
    :func:`compute_chunk`, and :meth:`iterate` pipelines the chunks (:func:`iterate_chunks`)."""

    def __init__(self, plan: Plan):
        self.plan = plan

    @property
    def engine(self) -> str:
        """``c`` or ``c-simdW`` (:attr:`CLoop.engine_label`): the spec's engine, in its digest."""
        return self.plan.loop.engine_label

    def __call__(self, spec, ctx, index, x0s, xi0s, params) -> dict:
        return compute_chunk(self.plan, spec, ctx, index, x0s, xi0s, params)

    def iterate(self, spec, ctx, todo, x0s, xi0s, params):
        return iterate_chunks(self.plan, spec, ctx, todo, x0s, xi0s, params)

    def task(self) -> tuple:
        """``(function, extra arguments)`` of one chunk as a Dask task (:func:`compute_chunk_task`)."""
        return compute_chunk_task, (self.plan,)


def compute_chunk_task(index: int, spec_dict, plan: Plan) -> dict:
    """One chunk of a C sweep as a Dask task: the plan travels with the task (picklable: the
    generated source, not the library), the worker loads or compiles the library (artefact
    cache) and calls the same :func:`compute_chunk` as an in-process sweep, so the arrays are
    bit-identical.  No JAX, no SymPy."""
    from idapbc.runs.sweep_spec import sample_inputs, spec_from_dict

    spec = spec_from_dict(spec_dict)
    plan.loop.use(spec.engine)  # the variant the sweep records (refused where this worker cannot run it)
    key = (plan.loop.key, spec.digest())
    entry = _WORKER_MEMO.get(key)
    if entry is None:
        ctx = sweep_context(plan)
        entry = (plan, ctx, *sample_inputs(spec, ctx))
        _WORKER_MEMO.clear()  # one sweep at a time per worker
        _WORKER_MEMO[key] = entry
    plan, ctx, x0s, xi0s, params = entry
    return compute_chunk(plan, spec, ctx, int(index), x0s, xi0s, params)
