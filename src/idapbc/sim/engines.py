"""Registered integration engines: what an engine implements and how :func:`idapbc.simulate` runs one.

An engine integrates the fused closed-loop field ``y' = f(t, y, params)`` of
:func:`idapbc.control.compile.compile_loop` (``y = (q, p, xi)``) and returns a :class:`Trajectory`:
the sample times, the states at them, its :class:`Status`, the time it stopped and its step
count.  It knows nothing of scenarios, sweeps or analysis.  The runner prepares the loop and the
options, and assembles the :class:`idapbc.Solution` (inputs, plant energy H and the controller's
storage at every sample, the status's advice) the same way for every engine, so a registered
engine gets the CLI's verdict, the certificate monitor and the JSON output unchanged.

The built-in engines (``jax``: diffrax; ``c``: the generated C of :mod:`idapbc.sim.engine_c`) are
not registered here; ``register_engine(key, cls)`` (:mod:`idapbc.core.registry`) adds one more key
to ``simulate(engine=...)`` and ``idapbc simulate --engine``.  docs/extending.md has a worked one.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from idapbc.errors import SimulationInputError
from idapbc.sim.results import Status


@dataclass(frozen=True)
class Trajectory:
    """What an engine returns: ``y[i]`` is the state at ``t[i]`` (NaN after a failure)."""

    t: np.ndarray
    y: np.ndarray
    status: Status
    t_final: float
    steps: int


class Engine:
    """Base of a registered engine.  Override :meth:`integrate`; :meth:`supports` by default
    refuses sampled-data and noisy runs (continuous-time loops only)."""

    def supports(self, controller, options, *, sample_period=None, noise=None) -> str | None:
        """``None`` where this engine runs the loop, else one line saying why not (the runner
        refuses the run with it)."""
        if sample_period is not None or noise is not None:
            return "runs continuous-time loops only (no sample_period or noise)"
        return None

    def integrate(self, rhs, start: np.ndarray, t0: float, t1: float, params: np.ndarray, options) -> Trajectory:
        """Integrate ``y' = rhs(t, y, params)`` (NumPy arrays in and out) from ``start`` over
        [t0, t1], sampling ``options.samples`` equally spaced times; ``options`` is the run's
        :class:`idapbc.SolverOptions` (tolerances, step budget, divergence bound)."""
        raise NotImplementedError(f"{type(self).__name__} does not implement integrate()")


def _numpy_rhs(loop):
    import jax
    import jax.numpy as jnp

    f = jax.jit(loop.rhs)

    def rhs(t, y, params):
        return np.asarray(f(jnp.float64(t), jnp.asarray(y, dtype=float), jnp.asarray(params, dtype=float)))

    return rhs


def run_registered(key: str, plant, controller, start: np.ndarray, t0: float, t1: float, opts, *,
                   sample_period=None, noise=None):
    """:func:`idapbc.simulate` on the registered engine ``key``: prepare, integrate, assemble."""
    import jax
    import jax.numpy as jnp

    from idapbc.control.compile import compile_loop
    from idapbc.core.registry import engines
    from idapbc.sim.exported import assemble, solution_meta

    eng = engines()[key].cls()
    if not isinstance(eng, Engine):
        raise SimulationInputError(f"engine {key!r}: its class must subclass idapbc.sim.engines.Engine")
    why = eng.supports(controller, opts, sample_period=sample_period, noise=noise)
    if why:
        raise SimulationInputError(f"engine {key!r} {why}; use engine='jax'")
    loop = compile_loop(plant, controller)
    params = np.asarray(plant.parameter_vector(), dtype=float)
    tr = eng.integrate(_numpy_rhs(loop), np.array(start, dtype=float), t0, t1, params, opts)
    if not isinstance(tr, Trajectory):
        raise SimulationInputError(f"engine {key!r}: integrate() must return an idapbc.sim.engines.Trajectory, "
                                   f"got {type(tr).__name__}")
    t, y = np.asarray(tr.t, dtype=float), np.asarray(tr.y, dtype=float)
    if t.shape != (opts.samples,) or y.shape != (opts.samples, start.size):
        raise SimulationInputError(f"engine {key!r}: integrate() returned t {t.shape} and y {y.shape}; "
                                   f"expected ({opts.samples},) and ({opts.samples}, {start.size})")
    pj = jnp.asarray(params)
    yj = jnp.asarray(np.nan_to_num(y))
    u = np.array(jax.vmap(loop.control)(yj), dtype=float).reshape(y.shape[0], -1)
    H = np.array(jax.vmap(lambda r: loop.energy(r, pj))(yj), dtype=float)
    Hd = np.array(jax.vmap(lambda r: loop.storage(r, pj))(yj), dtype=float)
    bad = ~np.all(np.isfinite(y), axis=1)  # samples after a failure stay NaN
    u[bad], H[bad], Hd[bad] = np.nan, np.nan, np.nan
    last = y[~bad][-1] if (~bad).any() else start
    return assemble(solution_meta(plant, controller, loop), opts, t=t, y=y, u=u, H=H, Hd=Hd,
                    status=Status(tr.status), t_final=float(tr.t_final), steps=int(tr.steps), y_end=last, engine=key)


def refuse_in_batch(engine: Any) -> None:
    """A registered engine runs single simulations; batches and sweeps run ``jax`` or ``c``."""
    raise SimulationInputError(f"engine {engine!r} is a registered single-run engine; simulate_batch and sweeps "
                               "run engine='jax', 'c' or 'auto'")
