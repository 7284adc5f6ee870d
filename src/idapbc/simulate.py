"""One entry point for closed-loop simulation: :func:`simulate`.

Integration uses diffrax adaptive solvers inside one jitted function per (closed loop,
solver options); failures never raise from inside JAX: they come back as a
:class:`Status` with the time of failure and advice.
"""

from __future__ import annotations

import csv
import enum
import io
import math
import os
import threading
from dataclasses import dataclass, field
from typing import Any, Sequence

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

from ._jax import require_x64
from .compile import CompiledLoop, compile_loop
from .controllers.base import Controller
from .errors import SimulationInputError
from .fileio import atomic_write_text  # noqa: F401  (re-exported)
from .systems.mechanical import MechanicalSystem
from .systems.plant import Plant

SOLVERS = {
    "tsit5": diffrax.Tsit5,
    "dopri5": diffrax.Dopri5,
    "dopri8": diffrax.Dopri8,
    "kvaerno5": diffrax.Kvaerno5,
}
#: Solvers for stiff problems (implicit).
STIFF_SOLVERS = ("kvaerno5",)


class Status(str, enum.Enum):
    """Outcome of one simulation."""

    SUCCESS = "success"
    MAX_STEPS = "max_steps"
    DIVERGED = "diverged"
    NONFINITE = "nonfinite"
    STEP_SIZE = "step_size_collapse"
    SOLVER_FAILURE = "solver_failure"


_CODES = [Status.SUCCESS, Status.MAX_STEPS, Status.DIVERGED, Status.NONFINITE, Status.STEP_SIZE,
          Status.SOLVER_FAILURE]


@dataclass(frozen=True)
class SolverOptions:
    """Integration options (hashable: they key the compilation cache)."""

    solver: str = "tsit5"
    rtol: float = 1e-8
    atol: float = 1e-10
    max_steps: int = 200_000
    divergence: float = 1e6
    samples: int = 201

    def validate(self) -> "SolverOptions":
        if self.solver not in SOLVERS:
            raise SimulationInputError(f"solver must be one of {sorted(SOLVERS)}, got {self.solver!r}")
        for name in ("rtol", "atol"):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise SimulationInputError(f"{name} must be a finite number > 0, got {val!r}")
        if not (isinstance(self.max_steps, (int, np.integer)) and self.max_steps > 0):
            raise SimulationInputError(f"max_steps must be a positive integer, got {self.max_steps!r}")
        if not (isinstance(self.samples, (int, np.integer)) and not isinstance(self.samples, bool)) or self.samples < 2:
            raise SimulationInputError(f"samples must be an integer >= 2, got {self.samples!r}")
        if not (math.isfinite(self.divergence) and self.divergence > 0):
            raise SimulationInputError(f"divergence must be a finite number > 0, got {self.divergence!r}")
        return self


def _advice(status: Status, t_fail: float, opts: SolverOptions, worst: str) -> str:
    if status is Status.SUCCESS:
        return "integration completed"
    if status is Status.MAX_STEPS:
        stiff = "" if opts.solver in STIFF_SOLVERS else " or a stiff solver (solver='kvaerno5')"
        return (f"stopped at t = {t_fail:.6g}: the solver reached max_steps = {opts.max_steps}; increase "
                f"max_steps, loosen rtol/atol{stiff}")
    if status is Status.DIVERGED:
        return (f"stopped at t = {t_fail:.6g}: |{worst}| exceeded {opts.divergence:g}; the closed loop diverges "
                "from this initial condition (check gains, friction and the estimate's initial value)")
    if status is Status.NONFINITE:
        return (f"stopped at t = {t_fail:.6g}: the state or the vector field became NaN/inf ({worst}); "
                "the control law is singular there or the closed loop blew up")
    if status is Status.STEP_SIZE:
        return f"stopped at t = {t_fail:.6g}: the step size collapsed; try solver='kvaerno5' or looser tolerances"
    return f"stopped at t = {t_fail:.6g}: the solver failed"


_fn_lock = threading.Lock()
_solve_cache: dict = {}


def _result_code(result) -> jax.Array:
    R = diffrax.RESULTS
    return jnp.select(
        [result == R.successful, result == R.max_steps_reached, result == R.event_occurred,
         result == R.dt_min_reached, result == R.nonfinite],
        [jnp.int32(0), jnp.int32(1), jnp.int32(2), jnp.int32(4), jnp.int32(3)], jnp.int32(5))


def make_solver(loop: CompiledLoop, opts: SolverOptions):
    """Pure (un-jitted) function ``(y0, t0, t1, params) -> dict`` integrating the closed loop.

    Suitable for ``jax.jit`` and ``jax.vmap`` (batch module).  Returned arrays: ``t``
    (samples), ``y`` (samples x dim; inf after a failure), ``u``, ``H``, ``Hd``, ``t_end``,
    ``y_end``, ``code`` (index into the status list), ``steps``, ``rhs_end`` (field at the end).
    """
    solver = SOLVERS[opts.solver]()
    controller = diffrax.PIDController(rtol=opts.rtol, atol=opts.atol)
    bound = opts.divergence

    def cond_fn(t, y, args, **kwargs):
        return jnp.logical_or(jnp.max(jnp.abs(y)) > bound, jnp.logical_not(jnp.all(jnp.isfinite(y))))

    event = diffrax.Event(cond_fn)

    def run(y0, t0, t1, params):
        ts = jnp.linspace(t0, t1, opts.samples)
        saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)])
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(loop.rhs), solver, t0, t1, None, y0, args=params, saveat=saveat,
            stepsize_controller=controller, max_steps=opts.max_steps, throw=False, event=event)
        ys = sol.ys[0]
        t_end, y_end = sol.ts[1][-1], sol.ys[1][-1]
        finite = jnp.all(jnp.isfinite(ys), axis=1)
        safe = jnp.where(finite[:, None], ys, 0.0)
        u = jax.vmap(loop.control)(safe)
        H = jax.vmap(loop.energy, in_axes=(0, None))(safe, params)
        Hd = jax.vmap(loop.storage, in_axes=(0, None))(safe, params)
        nan = jnp.nan
        return {
            "t": ts, "y": jnp.where(finite[:, None], ys, nan),
            "u": jnp.where(finite[:, None], u, nan), "H": jnp.where(finite, H, nan),
            "Hd": jnp.where(finite, Hd, nan), "t_end": t_end, "y_end": y_end,
            "code": _result_code(sol.result), "steps": sol.stats["num_steps"],
            "rhs_end": loop.rhs(t_end, jnp.where(jnp.all(jnp.isfinite(y_end)), y_end, 0.0), params),
        }

    return run


def jitted_solver(loop: CompiledLoop, opts: SolverOptions):
    """Cached ``jax.jit`` of :func:`make_solver`."""
    key = (id(loop), opts)
    with _fn_lock:
        hit = _solve_cache.get(key)
        if hit is not None and hit[0] is loop:
            return hit[1]
    fn = jax.jit(make_solver(loop, opts))
    with _fn_lock:
        _solve_cache[key] = (loop, fn)
    return fn


@dataclass(frozen=True)
class Solution:
    """Result of :func:`simulate`.

    Arrays are sampled at ``t`` (equally spaced over [t0, t1]); after a failure the samples
    past the failure time are NaN.  ``Hd`` is the controller's closed-loop storage function
    (Hd of eq. 4 for IDA-PBC, H_z for the adaptive controllers) evaluated with the plant's
    true parameters; ``H`` the plant's own energy (eq. 2).
    """

    t: np.ndarray
    q: np.ndarray
    p: np.ndarray
    xi: np.ndarray
    u: np.ndarray
    H: np.ndarray
    Hd: np.ndarray
    status: Status
    message: str
    t_final: float
    steps: int
    coordinate_names: tuple
    momentum_names: tuple
    state_names: tuple
    system: str
    controller: str
    options: SolverOptions
    plant_values: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status is Status.SUCCESS

    @property
    def x(self) -> np.ndarray:
        """State samples (q, p, xi), one row per time."""
        return np.hstack([self.q, self.p, self.xi])

    @property
    def columns(self) -> list[str]:
        return list(self.coordinate_names + self.momentum_names + self.state_names)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: the CLI contract (status, t, x, u, Hd) plus metadata."""
        def clean(a):
            return [[None if not np.isfinite(v) else float(v) for v in row] for row in np.atleast_2d(a)] \
                if np.ndim(a) == 2 else [None if not np.isfinite(v) else float(v) for v in a]
        return {
            "status": self.status.value, "message": self.message, "t_final": self.t_final,
            "system": self.system, "controller": self.controller, "columns": self.columns,
            "t": clean(self.t), "x": clean(self.x), "u": clean(self.u), "Hd": clean(self.Hd),
            "H": clean(self.H), "steps": self.steps,
            "options": {"solver": self.options.solver, "rtol": self.options.rtol, "atol": self.options.atol,
                        "max_steps": self.options.max_steps},
            "plant": self.plant_values,
        }

    def to_csv(self, path: str | os.PathLike) -> None:
        """Write t, states, inputs and energies as CSV (atomically)."""
        buf = io.StringIO()
        writer = csv.writer(buf)
        ucols = [f"u{i + 1}" for i in range(self.u.shape[1])]
        writer.writerow(["t"] + self.columns + ucols + ["H", "Hd"])
        for i in range(self.t.size):
            writer.writerow([repr(float(self.t[i]))] + [repr(float(v)) for v in self.x[i]]
                            + [repr(float(v)) for v in self.u[i]] + [repr(float(self.H[i])), repr(float(self.Hd[i]))])
        atomic_write_text(path, buf.getvalue())


def _as_plant(plant) -> Plant:
    if isinstance(plant, Plant):
        return plant
    if isinstance(plant, MechanicalSystem):
        return Plant.of(plant)
    raise SimulationInputError(f"plant must be a Plant or a MechanicalSystem, got {type(plant).__name__}")


def _vector(name: str, value, size: int) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float).ravel()
    except (TypeError, ValueError):
        raise SimulationInputError(f"{name} must be a sequence of {size} numbers, got {value!r}") from None
    if arr.size != size:
        raise SimulationInputError(f"{name} must have {size} entries, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        bad = [i for i, v in enumerate(arr) if not np.isfinite(v)]
        raise SimulationInputError(f"{name} must be finite; entries {bad} are {arr[bad].tolist()}")
    return arr


def solver_options(t0, t1, *, solver, rtol, atol, max_steps, divergence, samples) -> SolverOptions:
    """Validate the time span and the integration options shared by simulate and simulate_batch."""
    for name, val in (("t0", t0), ("t1", t1)):
        if not isinstance(val, (int, float, np.floating, np.integer)) or not math.isfinite(val):
            raise SimulationInputError(f"{name} must be a finite number, got {val!r}")
    if not t1 > t0:
        raise SimulationInputError(f"t1 must be greater than t0 = {t0}, got t1 = {t1}")
    for name, val in (("rtol", rtol), ("atol", atol), ("divergence", divergence)):
        if not isinstance(val, (int, float, np.floating, np.integer)) or isinstance(val, bool):
            raise SimulationInputError(f"{name} must be a number, got {val!r}")
    steps = int(max_steps) if isinstance(max_steps, (int, np.integer)) and not isinstance(max_steps, bool) \
        else max_steps
    return SolverOptions(solver, float(rtol), float(atol), steps, float(divergence), samples).validate()


def simulate(plant: Plant | MechanicalSystem, controller: Controller, x0: Sequence[float], t1: float, *,
             xi0: Sequence[float] | None = None, t0: float = 0.0, samples: int = 201, solver: str = "tsit5",
             rtol: float = 1e-8, atol: float = 1e-10, max_steps: int = 200_000,
             divergence: float = 1e6) -> Solution:
    """Simulate ``controller`` in closed loop with ``plant`` from ``x0 = (q, p)`` over [t0, t1].

    Parameters
    ----------
    plant: the simulated plant (true parameters and friction); a bare system means a plant
        with nominal values and no friction.
    controller: any :class:`Controller`; its state starts at ``xi0`` (default
        ``controller.default_xi0()``).
    x0: initial (q, p), length 2n.
    t1: final time (> t0).
    samples: number of equally spaced output times (>= 2).
    solver: ``tsit5`` (default), ``dopri5``, ``dopri8`` or ``kvaerno5`` (stiff).
    rtol, atol: tolerances of the adaptive step-size controller.
    max_steps: step budget; exhausting it is reported as ``Status.MAX_STEPS``.
    divergence: a state component larger than this stops the run (``Status.DIVERGED``).
    """
    require_x64("simulate()")
    if not isinstance(controller, Controller):
        raise SimulationInputError(f"controller must be a Controller, got {type(controller).__name__}")
    plant = _as_plant(plant)
    n = plant.system.n
    x0 = _vector("x0", x0, 2 * n)
    xi0 = _vector("xi0", controller.default_xi0() if xi0 is None else xi0, controller.n_states)
    opts = solver_options(t0, t1, solver=solver, rtol=rtol, atol=atol, max_steps=max_steps,
                          divergence=divergence, samples=samples)
    start = np.concatenate([x0, xi0])
    if np.abs(start).max(initial=0.0) > opts.divergence:
        names = tuple(v.name for v in plant.system.x) + controller.state_names
        k = int(np.argmax(np.abs(start)))
        raise SimulationInputError(
            f"the initial {names[k]} = {start[k]:g} is already beyond divergence = {opts.divergence:g}; "
            "pass a larger divergence bound")
    loop = compile_loop(plant, controller)
    fn = jitted_solver(loop, opts)
    params = jnp.asarray(plant.parameter_vector())
    out = jax.device_get(fn(jnp.asarray(start), float(t0), float(t1), params))
    return _solution(out, plant, controller, loop, opts)


def decode_status(code: int, y_end: np.ndarray, rhs_end: np.ndarray) -> Status:
    status = _CODES[int(code)]
    if status is Status.DIVERGED and not np.all(np.isfinite(y_end)):
        status = Status.NONFINITE
    if status is Status.MAX_STEPS and not np.all(np.isfinite(rhs_end)):
        status = Status.NONFINITE
    return status


def _solution(out: dict, plant: Plant, controller: Controller, loop: CompiledLoop, opts: SolverOptions) -> Solution:
    n = loop.n
    y = np.asarray(out["y"], dtype=float)
    y_end = np.asarray(out["y_end"], dtype=float)
    status = decode_status(int(out["code"]), y_end, np.asarray(out["rhs_end"]))
    worst = ""
    if status is not Status.SUCCESS:
        mags = np.where(np.isfinite(y_end), np.abs(y_end), np.inf)
        worst = loop.state_names[int(np.argmax(mags))]
    t_final = float(out["t_end"])
    s = plant.system
    return Solution(
        t=np.asarray(out["t"], dtype=float), q=y[:, :n], p=y[:, n:2 * n], xi=y[:, 2 * n:],
        u=np.asarray(out["u"], dtype=float).reshape(y.shape[0], -1), H=np.asarray(out["H"], dtype=float),
        Hd=np.asarray(out["Hd"], dtype=float), status=status, message=_advice(status, t_final, opts, worst),
        t_final=t_final, steps=int(out["steps"]), coordinate_names=tuple(v.name for v in s.q),
        momentum_names=tuple(v.name for v in s.p), state_names=controller.state_names,
        system=s.name, controller=controller.key, options=opts, plant_values=plant.value_dict())
