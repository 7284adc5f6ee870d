"""Monte-Carlo and grid robustness sweeps, computed in resumable chunks.

A :class:`SweepSpec` is a :class:`idapbc.runs.scenario.Scenario` (what runs: system, controller and
gains, plant, x0, t1, solver options) plus ranges: what to vary (plant parameters by name,
initial-state coordinates) and how (seeded uniform samples or a full grid).  :func:`run_sweep`
generates every sample up front from the spec alone, integrates them in chunks of
``chunk_size`` with :func:`idapbc.sim.batch.simulate_batch` (all chunks share one compiled
program), and writes each finished chunk to ``DIR/chunks/`` atomically (temporary file then
``os.replace``), with its sha256 beside it (``chunk_NNNNN.npz.sha256``) and a line in
``DIR/chunks.log``.  ``DIR/manifest.json`` records the spec (the full scenario, with a model
file's sha256), the seed and the package version: a resume recomputes no finished chunk,
refuses a spec or model file that differs (:class:`SweepError`), recomputes a damaged chunk
with a warning, and ends with results bit-identical to an uninterrupted run (same samples,
same chunks, same program).  ``DIR/sweep.lock`` (``fcntl.flock``) keeps a second sweep out of
a directory in use.  The end of a sweep writes ``results.npz``, ``summary.json`` and the plots.
The spec is :mod:`idapbc.runs.sweep_spec`, the directory (lock, manifest, chunk files)
:mod:`idapbc.runs.sweep_store`, the summary and figures :mod:`idapbc.runs.sweep_report`.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from idapbc.core.fileio import atomic_write_bytes, json_default
from idapbc.errors import SweepError
from idapbc.runs.sweep_report import plot_sweep, summarize
from idapbc.runs.sweep_spec import SweepContext, SweepSpec, realise_spec, sample_inputs, spec_from_dict
from idapbc.runs.sweep_store import (
    _locked,
    _log,
    _npz_bytes,
    finished_chunks,
    load_results,
    prepare_directory,
    write_chunk,
)

# --------------------------------------------------------------------------- running


def compute_chunk(spec: SweepSpec, ctx: SweepContext, index: int, x0s, xi0s, params) -> dict[str, np.ndarray]:
    """Integrate chunk ``index`` and return its arrays (inputs, statuses, final states, metrics)."""
    from idapbc.sim.batch import simulate_batch

    lo = index * spec.chunk_size
    hi = min(spec.total, lo + spec.chunk_size)
    sl = slice(lo, hi)
    sol = simulate_batch(
        ctx.plant, ctx.controller, x0s[sl], spec.t1, xi0s=xi0s[sl],
        param_values={k: v[sl] for k, v in params.items()}, samples=spec.samples, solver=spec.solver,
        rtol=spec.rtol, atol=spec.atol, max_steps=spec.max_steps, divergence=spec.divergence,
        chunk_size=spec.chunk_size, engine="jax",  # the C engine's chunks are runs.c_sweep's
        varying=[r.name for r in spec.params])
    m = sol.metrics(tol=spec.tol, band=spec.band)
    from idapbc.analysis.outcome import VERDICTS, outcomes_for_batch

    verdicts = outcomes_for_batch(sol, ctx.controller, tol=spec.tol)["verdicts"]
    out: dict[str, Any] = {"verdict": np.array([VERDICTS.index(v) for v in verdicts], dtype=np.int64), "index": np.int64(index), "digest": np.str_(spec.digest()), "sample": np.arange(lo, hi),
           "codes": sol.codes.astype(np.int64), "t_final": sol.t_final, "steps": sol.steps, "y_end": sol.y_end,
           "y_t1": sol.y[:, -1], "x0": np.concatenate([sol.x0, sol.xi0], axis=1), "params": sol.params,
           "theta": sol.theta}
    out.update({f"metric_{k}": np.asarray(v) for k, v in m.items()})
    return out


#: Per worker process: spec digest -> (spec, context, x0s, xi0s, params), so that the chunks of
#: one sweep landing on the same worker rebuild the plant and controller once.
_WORKER_MEMO: dict[str, tuple] = {}


def compute_chunk_task(index: int, spec_dict: Mapping[str, Any], jax_cache: str | None = None) -> dict:
    """One chunk as a Dask task: rebuild the sweep from plain data, compute chunk ``index``.

    Runs in a worker process: configures JAX (64-bit floats; the persistent compilation
    cache ``jax_cache`` when given), realises the spec's scenario once per process (memoised by
    the spec digest) and calls the same :func:`compute_chunk` as an in-process sweep, so the
    arrays are bit-identical.  Returns them to the client, which writes the chunk file.
    """
    spec = spec_from_dict(spec_dict)
    key = spec.digest()
    entry = _WORKER_MEMO.get(key)
    if entry is None:
        import sys

        from idapbc.core._jax import configure

        if "equinox" not in sys.modules:  # as the CLI: programs the persistent cache can store
            os.environ.setdefault("EQX_ON_ERROR", "nan")
        configure(x64=True, persistent_cache=jax_cache or None)
        from idapbc.runs.scenario import Scenario

        ctx = SweepContext.from_realised(Scenario.from_dict(spec.scenario).realise())
        entry = (spec, ctx, *sample_inputs(spec, ctx))
        _WORKER_MEMO.clear()  # one sweep at a time per worker: drop older contexts
        _WORKER_MEMO[key] = entry
    spec, ctx, x0s, xi0s, params = entry
    return compute_chunk(spec, ctx, int(index), x0s, xi0s, params)


def _prefetch_figures():
    """Import matplotlib for the figures (about 0.5 s on the 2-core VM) in a thread while the
    chunks run: the C engine's calls release the GIL, and a chunk's Python work leaves the
    second core idle.  Errors are left for :func:`plot_sweep` to raise."""
    import threading

    def work():
        try:
            import matplotlib.backends.backend_agg  # noqa: F401
            import matplotlib.backends.backend_pdf  # noqa: F401

            from idapbc.analysis import plotting  # noqa: F401
        except Exception:  # noqa: BLE001 - plot_sweep imports again and reports
            pass

    thread = threading.Thread(target=work, name="idapbc-import-matplotlib", daemon=True)
    thread.start()
    return thread


@_locked
def run_sweep(directory: str, spec: SweepSpec, ctx: SweepContext | None = None, *, resume: bool = False,
              progress: bool = True, on_chunk: Callable[[int], None] | None = None,
              scheduler: Any = None, jax_cache: str | None = None,
              compute: Callable[..., dict] | None = None, engine_note: str | None = None,
              plots: bool = True) -> dict:
    """Run (or resume) ``spec`` in ``directory``; returns the summary (also saved as summary.json).

    Without ``ctx`` the spec's scenario is realised first (:func:`realise_spec`), so the
    manifest stores the scenario with every default filled in.  ``scheduler`` (a string or
    :class:`idapbc.runs.scheduler.Scheduler`; default in process) runs the chunks as Dask tasks
    (:func:`compute_chunk_task`); this process still writes every chunk file.  ``jax_cache``
    is the persistent compilation cache directory the workers should use.  ``compute``
    replaces :func:`compute_chunk` in process (same signature and arrays: the C engine's
    :func:`idapbc.runs.c_sweep.compute_chunk`, which needs no JAX); its ``engine`` attribute (default
    ``jax``) becomes the spec's ``engine``, recorded in the manifest and the summary with
    ``engine_note`` (why ``--engine auto`` fell back to JAX, if it did).  ``plots=False`` writes no
    figures (``summary["files"]`` is then empty) and never imports matplotlib.
    """
    if compute is None:
        from idapbc.core._jax import require_x64

        require_x64("a sweep")
    used = getattr(compute, "engine", "jax") if compute is not None else "jax"
    if spec.engine != used:
        from dataclasses import replace

        spec = replace(spec, engine=used)
    if ctx is None:
        spec, ctx = realise_spec(spec)
    manifest = prepare_directory(directory, spec, resume=resume, engine_note=engine_note)
    x0s, xi0s, params = sample_inputs(spec, ctx)
    done = finished_chunks(directory, spec) if resume else set()
    todo = [i for i in range(spec.n_chunks) if i not in done]
    delay = float(os.environ.get("IDAPBC_SWEEP_CHUNK_DELAY", "0") or 0)
    prefetch = _prefetch_figures() if spec.swept_names and plots else None
    started = time.perf_counter()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        sizes = [min(spec.total, (i + 1) * spec.chunk_size) - i * spec.chunk_size for i in range(spec.n_chunks)]
        bar = tqdm(total=spec.total, initial=sum(sizes[i] for i in done), unit="sim",
                   desc=f"sweep {spec.system}/{spec.controller}")
    from idapbc.runs.scheduler import Scheduler, map_unordered, parse_scheduler

    sched = scheduler if isinstance(scheduler, Scheduler) else parse_scheduler(scheduler)
    if sched.distributed:  # tasks get plain data (the C engine: and its plan); chunks arrive in completion order
        task, extra = compute.task() if hasattr(compute, "task") else (compute_chunk_task, (jax_cache,))  # type: ignore[union-attr]
        chunks = map_unordered(sched, task, todo, spec.to_dict(), *extra)
    elif hasattr(compute, "iterate"):  # the C engine: the next chunk integrates while this one is written
        chunks = compute.iterate(spec, ctx, todo, x0s, xi0s, params)  # type: ignore[union-attr]
    else:
        chunks = ((i, (compute or compute_chunk)(spec, ctx, i, x0s, xi0s, params)) for i in todo)
    try:
        for i, arrays in chunks:
            if str(arrays["digest"]) != spec.digest() or int(arrays["index"]) != i:
                raise SweepError(f"scheduler: chunk {i} came back for another sweep or chunk; check that the "
                                 "workers run the same idapbc version as this client")
            write_chunk(directory, i, arrays)
            _log(directory, f"computed chunk {i} pid {os.getpid()} at {time.time():.3f}")
            if bar is not None:
                bar.update(int(arrays["sample"].size))
            if on_chunk is not None:
                on_chunk(i)
            if delay:  # test aid: widen the window between two chunk files (kill/resume test)
                time.sleep(delay)
    finally:
        close = getattr(chunks, "close", None)
        if close is not None:  # stops a Dask client / LocalCluster promptly on an error
            close()
        if bar is not None:
            bar.close()
        if prefetch is not None:  # never leave a thread importing at interpreter exit
            prefetch.join()
    elapsed = time.perf_counter() - started
    results = load_results(directory, spec)
    from idapbc.control.estimation.summary import sweep_arrays  # final estimates vs true values (docs/estimation.md)

    results.update(sweep_arrays(ctx.controller, results, ctx.x0.size))
    atomic_write_bytes(os.path.join(directory, "results.npz"), _npz_bytes(results))
    summary = summarize(results, spec, ctx)
    summary["resumed_chunks"] = len(done)
    summary["computed_chunks"] = len(todo)
    summary["wall_time_s"] = elapsed
    summary["idapbc_version"] = manifest.get("idapbc_version")
    summary["engine"] = spec.engine
    if engine_note:
        summary["engine_fallback"] = engine_note
    summary["files"] = plot_sweep(directory, results, spec, ctx) if plots else []
    atomic_write_bytes(os.path.join(directory, "summary.json"),
                       (json.dumps(summary, indent=2, allow_nan=False, default=json_default) + "\n").encode())
    return summary
