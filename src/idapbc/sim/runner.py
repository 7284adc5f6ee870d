"""One entry point for closed-loop simulation: :func:`simulate`.

Two engines (``ENGINES``, the same vocabulary as :func:`idapbc.sim.batch.simulate_batch` and the
CLI's ``--engine``): ``jax`` integrates with diffrax adaptive solvers inside one jitted function
per (closed loop, solver options); ``c`` runs the closed loop as generated C
(:mod:`idapbc.sim.engine_c`); ``auto``, the default, picks C where a compiler is found and the
run is supported, else JAX.  Failures never raise from inside an engine: they come back as a
:class:`Status` with the time of failure and advice.  The right-hand side is the fused
closed-loop field of :mod:`idapbc.control.compile`, the same one the batch integrates.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from idapbc.control.compile import CompiledLoop, _as_plant, compile_loop  # noqa: F401  (_as_plant re-exported)
from idapbc.control.controllers.base import Controller
from idapbc.core import defaults as D
from idapbc.core._jax import require_x64
from idapbc.core._memo import Memo
from idapbc.errors import SimulationInputError
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.plant import Plant
from idapbc.sim.results import STIFF_SOLVERS, Status, decode, worst_component
from idapbc.sim.solution import SOLVER_NAMES, Solution, SolverOptions, _vector, resolve_options, solver_options  # noqa: F401  (re-exported)

__all__ = ["simulate", "Solution", "Status", "SolverOptions", "SOLVERS", "STIFF_SOLVERS", "make_solver",
           "integrator", "solver_options"]

SOLVERS = {
    "tsit5": diffrax.Tsit5,
    "dopri5": diffrax.Dopri5,
    "dopri8": diffrax.Dopri8,
    "kvaerno5": diffrax.Kvaerno5,
}

#: Statuses in code order (``_CODES[code]``), kept for code written before :class:`Status` was an IntEnum.
_CODES = list(Status)

#: Integration engines of :func:`simulate` and :func:`idapbc.simulate_batch` (see their ``engine``).
ENGINES = ("jax", "c", "auto")
assert tuple(SOLVERS) == SOLVER_NAMES  # the JAX-free option check names the same solvers


def _advice(status: Status, t_fail: float, opts: SolverOptions, worst: str) -> str:
    return Status(status).advice(t_fail, opts, worst)


def _result_code(result) -> jax.Array:
    R = diffrax.RESULTS
    return jnp.select(
        [result == R.successful, result == R.max_steps_reached, result == R.event_occurred,
         result == R.dt_min_reached, result == R.nonfinite],
        [jnp.int32(int(s)) for s in (Status.SUCCESS, Status.MAX_STEPS, Status.DIVERGED, Status.STEP_SIZE,
                                     Status.NONFINITE)], jnp.int32(int(Status.SOLVER_FAILURE)))


def integrator(rhs, opts: SolverOptions):
    """Pure function ``(y0, t0, t1, args) -> (ts, ys, t_end, y_end, code, steps)`` integrating
    ``y' = rhs(t, y, args)`` with diffrax: samples at ``opts.samples`` equally spaced times
    (``inf`` after a failure), a divergence event, first step ``opts.dt0``.  Traceable
    (``jit``, ``vmap``)."""
    solver = SOLVERS[opts.solver]()
    controller = diffrax.PIDController(rtol=opts.rtol, atol=opts.atol)
    bound = opts.divergence

    def cond_fn(t, y, args, **kwargs):
        return jnp.logical_or(jnp.max(jnp.abs(y)) > bound, jnp.logical_not(jnp.all(jnp.isfinite(y))))

    event = diffrax.Event(cond_fn)

    def run(y0, t0, t1, args):
        ts = jnp.linspace(t0, t1, opts.samples)
        saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)])
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(rhs), solver, t0, t1, opts.dt0, y0, args=args, saveat=saveat,
            stepsize_controller=controller, max_steps=opts.max_steps, throw=False, event=event)
        return ts, sol.ys[0], sol.ts[1][-1], sol.ys[1][-1], _result_code(sol.result), sol.stats["num_steps"]

    return run


def make_solver(loop: CompiledLoop, opts: SolverOptions):
    """Pure (un-jitted) function ``(y0, t0, t1, params) -> dict`` integrating the closed loop.

    Returned arrays: ``t`` (samples), ``y`` (samples x dim; NaN after a failure), ``u``,
    ``H``, ``Hd``, ``t_end``, ``y_end``, ``code`` (a :class:`Status` code), ``steps``,
    ``rhs_end`` (field at the end).
    """
    integrate = integrator(loop.rhs, opts)

    def run(y0, t0, t1, params):
        ts, ys, t_end, y_end, code, steps = integrate(y0, t0, t1, params)
        finite = jnp.all(jnp.isfinite(ys), axis=1)
        safe = jnp.where(finite[:, None], ys, 0.0)
        u = jax.vmap(loop.control)(safe)
        H = jax.vmap(loop.energy, in_axes=(0, None))(safe, params)
        Hd = jax.vmap(loop.storage, in_axes=(0, None))(safe, params)
        nan = jnp.nan
        return {
            "t": ts, "y": jnp.where(finite[:, None], ys, nan),
            "u": jnp.where(finite[:, None], u, nan), "H": jnp.where(finite, H, nan),
            "Hd": jnp.where(finite, Hd, nan), "t_end": t_end, "y_end": y_end, "code": code, "steps": steps,
            "rhs_end": loop.rhs(t_end, jnp.where(jnp.all(jnp.isfinite(y_end)), y_end, 0.0), params),
        }

    return run


_jitted = Memo()


def jitted_solver(loop: CompiledLoop, opts: SolverOptions):
    """Memoised ``jax.jit`` of :func:`make_solver`."""
    return _jitted.get(loop, opts, lambda: jax.jit(make_solver(loop, opts)))


_programs = Memo()


def solver_program(plant: Plant, controller: Controller, loop: CompiledLoop, opts: SolverOptions):
    """The program :func:`simulate` calls: the exported program of :func:`jitted_solver` from the
    artefact cache when one is stored (a new process skips tracing diffrax), else the jitted
    solver, exported and stored for the next process (:func:`idapbc.sim.exported.solver_program`)."""
    from idapbc.sim import exported

    return _programs.get(loop, (opts, exported.enabled()),
                         lambda: exported.solver_program(plant, controller, loop, opts, jitted_solver(loop, opts)))


def simulate(plant: Plant | MechanicalSystem, controller: Controller, x0: Sequence[float], t1: float, *,
             xi0: Sequence[float] | None = None, t0: float = 0.0, samples: int = D.SAMPLES,
             solver: str = D.SOLVER, rtol: float = D.RTOL, atol: float = D.ATOL,
             max_steps: int = D.MAX_STEPS, divergence: float = D.DIVERGENCE, dt0: float = D.DT0,
             sample_period: float | None = None, noise: dict | None = None, engine: str = "auto",
             options: SolverOptions | None = None) -> Solution:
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
    dt0: first step size (later ones are chosen by the step-size controller).
    sample_period: run the controller as a sampled-data controller at period T (see
        :func:`simulate_sampled`); ``None`` (default) is the continuous loop of eq. 4.
    noise: ``dict(std=..., seed=...)``: Gaussian noise of that standard deviation added to the
        measured (q, p) at every sample (needs ``sample_period``).
    options: a :class:`SolverOptions` holding solver, rtol, atol, max_steps, divergence, samples
        and dt0 together (the solver keywords must then stay at their defaults).
    engine: a registered engine's key (:func:`idapbc.register_engine`), or ``auto`` (the default: ``c`` when a C compiler is found and the run is supported,
        else ``jax``, without a note), ``jax`` (diffrax's ``diffeqsolve``, any solver, sampled-data
        and noisy runs) or ``c`` (the closed loop as generated C, :mod:`idapbc.sim.engine_c`;
        tsit5/dopri5, continuous time, no estimator; diffrax's algorithm: the same steps, agreement
        to rounding, not bit for bit; refused with a one-line error on a run it does not support,
        and without a compiler the JAX engine runs after a one-line note).  The engine that ran
        is :attr:`Solution.engine` (``jax``, ``c`` or ``c-simdW``).  Pass ``engine="jax"`` where
        results must be bit-identical to a traced JAX program (or across machines with and
        without a compiler).

    Returns a :class:`Solution`; a failed integration is a status (``Solution.status``, with the
    failure time and advice), never an exception.
    """
    registered = engine not in ENGINES
    if registered:
        from idapbc.core.registry import engine_names

        if engine not in engine_names():
            raise SimulationInputError(f"engine must be one of {', '.join(engine_names())}, got {engine!r}")
    if engine != "c":
        require_x64("simulate()")
    if not isinstance(controller, Controller):
        raise SimulationInputError(f"controller must be a Controller, got {type(controller).__name__}")
    plant = _as_plant(plant)
    n = plant.system.n
    x0v = _vector("x0", x0, 2 * n)
    xi0v = _vector("xi0", controller.default_xi0() if xi0 is None else xi0, controller.n_states)
    opts = solver_options(t0, t1, **resolve_options(options, solver=solver, rtol=rtol, atol=atol, max_steps=max_steps,
                                                    divergence=divergence, samples=samples, dt0=dt0))
    start = np.concatenate([x0v, xi0v])
    from idapbc.model.systems.definiteness import check_start

    check_start(plant.system, x0v[:n], plant.parameter_vector()[:len(plant.system.parameters)])
    if np.abs(start).max(initial=0.0) > opts.divergence:
        names = tuple(v.name for v in plant.system.x) + controller.state_names
        k = int(np.argmax(np.abs(start)))
        raise SimulationInputError(
            f"the initial {names[k]} = {start[k]:g} is already beyond divergence = {opts.divergence:g}; "
            "pass a larger divergence bound")
    if noise is not None and sample_period is None:
        raise SimulationInputError("noise: measurement noise needs a sampled-data loop; pass sample_period=T too")
    if registered:
        from idapbc.sim.engines import run_registered

        return run_registered(engine, plant, controller, start, float(t0), float(t1), opts,
                              sample_period=sample_period, noise=noise)
    if engine != "jax":
        from idapbc.native import toolchain
        from idapbc.sim import engine_c

        why = engine_c.supported(controller, solver=opts.solver, sample_period=sample_period, noise=noise)
        if engine == "c" and why:
            raise engine_c.CEngineUnsupported(why)
        if engine == "auto" and not toolchain.available():
            why = "no compiler"  # auto: JAX without a note (engine='c' says why it fell back)
        if not why:
            try:
                return engine_c.simulate_c(plant, controller, start, float(t0), float(t1), opts)
            except engine_c.CEngineUnavailable as exc:  # no compiler: the JAX engine, with a note
                engine_c.note_fallback(exc)
        require_x64("simulate()")
    if sample_period is not None:
        return simulate_sampled(plant, controller, start, float(t0), float(t1), opts, sample_period, noise)
    loop = compile_loop(plant, controller)
    fn = solver_program(plant, controller, loop, opts)
    params = jnp.asarray(plant.parameter_vector())
    out = jax.device_get(fn(jnp.asarray(start), float(t0), float(t1), params))
    return _solution(out, plant, controller, loop, opts)


def decode_status(code: int, y_end: np.ndarray, rhs_end: np.ndarray) -> Status:
    return Status(int(decode(code, y_end, rhs_end)))


def _solution(out: dict, plant: Plant, controller: Controller, loop: CompiledLoop, opts: SolverOptions) -> Solution:
    from idapbc.sim.exported import solution_meta, solution_of

    return solution_of(out, solution_meta(plant, controller, loop), opts)


# --------------------------------------------------------------------------- sampled data

#: The most sample periods a sampled-data run integrates (one adaptive solve per period).
MAX_PERIODS = 1_000_000
_CHUNK = 128  # periods per jitted scan (one compilation per loop and options, whatever T)
_sampled = Memo()


def _noise_spec(noise) -> tuple[float, int]:
    if noise is None:
        return 0.0, D.SEED
    if not isinstance(noise, dict) or set(noise) - {"std", "seed"}:
        raise SimulationInputError(f"noise must be dict(std=..., seed=...), got {noise!r}")
    std, seed = noise.get("std", 0.0), noise.get("seed", D.SEED)
    if isinstance(std, bool) or not isinstance(std, (int, float)) or not math.isfinite(std) or std < 0:
        raise SimulationInputError(f"noise: std must be a finite number >= 0, got {std!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SimulationInputError(f"noise: seed must be an integer >= 0, got {seed!r}")
    return float(std), int(seed)


def _sampled_program(plant: Plant, controller: Controller, loop: CompiledLoop, opts: SolverOptions):
    """Jitted ``(y, code, t, steps, ts, hs, noise, params) -> (carry, rows)`` over one chunk of periods."""
    from idapbc.core.lambdify import jax_function
    from idapbc.core.symbolic import Matrix

    def build():
        system, model = plant.system, controller.system
        n, k = system.n, controller.n_states
        u_num, xi_num = controller.numeric_laws()
        xi = controller.state_symbols
        law = jax_function([model.q, model.p, xi], Matrix(list(u_num) + list(xi_num)))
        f_open = jax_function([system.q, system.p, plant.u_symbols, plant.parameter_symbols], system_field(plant))
        lim = jnp.asarray(plant.u_max if plant.u_max is not None else (np.inf,) * system.m)
        solver = SOLVERS[opts.solver]()
        stepping = diffrax.PIDController(rtol=opts.rtol, atol=opts.atol)
        m = system.m

        def rhs(t, y, args):
            u, xidot, params = args
            return jnp.concatenate([f_open(y[:n], y[n:2 * n], u, params).reshape(2 * n), xidot])

        def period(carry, inp):
            y, code, t_end, steps = carry
            tk, h, eps, params = inp
            meas = y[:2 * n] + eps  # measured (q, p)
            out = law(meas[:n], meas[n:], y[2 * n:]).reshape(m + k)
            u = jnp.clip(out[:m], -lim, lim)  # zero-order hold of the applied input
            xidot = out[m:]  # held rate: xi integrated with the rate of the sample
            alive = (code == 0) & (h > 0)

            def advance(y):
                sol = diffrax.diffeqsolve(
                    diffrax.ODETerm(rhs), solver, tk, tk + h, jnp.minimum(opts.dt0, h), y, args=(u, xidot, params),
                    saveat=diffrax.SaveAt(t1=True), stepsize_controller=stepping, max_steps=opts.max_steps,
                    throw=False)
                return sol.ys[-1], _result_code(sol.result), sol.stats["num_steps"]

            y1, c1, s1 = lax.cond(alive, advance, lambda y: (y, jnp.int32(0), jnp.asarray(0, dtype=jnp.int64)), y)
            bad = ~jnp.all(jnp.isfinite(y1))
            big = jnp.max(jnp.abs(jnp.where(jnp.isfinite(y1), y1, 0.0))) > opts.divergence
            c1 = jnp.where(c1 != 0, c1, jnp.where(bad, jnp.int32(int(Status.NONFINITE)),
                                                  jnp.where(big, jnp.int32(int(Status.DIVERGED)), jnp.int32(0))))
            new_code = jnp.where(alive, c1, code)
            new_y = jnp.where(alive & jnp.all(jnp.isfinite(y1)), y1, y)
            new_t = jnp.where(alive, tk + h, t_end)
            row = (y, jnp.where(code == 0, u, jnp.nan), alive)
            return (new_y, new_code, new_t, steps + s1.astype(jnp.int64)), row

        def chunk(y, code, t_end, steps, ts, hs, eps, params):
            P = jnp.broadcast_to(params, (ts.shape[0],) + params.shape)
            return lax.scan(period, (y, code, t_end, steps), (ts, hs, eps, P))

        def measure_u(y, eps):
            meas = y[:2 * n] + eps
            return jnp.clip(law(meas[:n], meas[n:], y[2 * n:]).reshape(m + k)[:m], -lim, lim)

        return jax.jit(chunk), jax.jit(measure_u)

    return _sampled.get(loop, (opts, "sampled"), build)


def system_field(plant: Plant):
    """The plant's open-loop field (eq. 12) as a Matrix in (q, p, u, parameters)."""
    return plant.field


def simulate_sampled(plant: Plant, controller: Controller, start: np.ndarray, t0: float, t1: float,
                     opts: SolverOptions, sample_period: float, noise: dict | None = None) -> Solution:
    """Sampled-data closed loop: the controller runs at period ``T`` with zero-order hold.

    At each sample instant t_k = t0 + k T the controller reads the measured (q, p) (the true
    state plus, with ``noise``, seeded Gaussian noise of standard deviation ``std``), computes
    u_k = clip(alpha(q, p, xi), -u_max, u_max) and xi'_k = beta(q, p, xi); over [t_k, t_k + T]
    the plant (eq. 12) is integrated with u_k held and xi with the held rate xi'_k (an Euler
    step of the update law).  The last period ends at t1.  The solution has one row per
    sample instant plus t1 (``samples`` does not apply); ``u`` is the input held from that
    instant.  As T -> 0 this tends to the continuous loop of :func:`simulate`.
    """
    if isinstance(sample_period, bool) or not isinstance(sample_period, (int, float, np.floating)) \
            or not math.isfinite(sample_period) or sample_period <= 0:
        raise SimulationInputError(f"sample_period must be a finite number > 0, got {sample_period!r}")
    std, seed = _noise_spec(noise)
    T = float(sample_period)
    N = int(math.ceil((t1 - t0) / T - 1e-9))
    if N > MAX_PERIODS:  # one solve per period: beyond this a run takes hours
        raise SimulationInputError(f"sample_period = {T:g} gives {N} periods over [{t0:g}, {t1:g}]; use a larger period")
    n = plant.system.n
    loop = compile_loop(plant, controller)
    chunk, measure_u = _sampled_program(plant, controller, loop, opts)
    rng = np.random.default_rng(seed)
    eps_all = rng.normal(0.0, std, (N + 1, 2 * n)) if std > 0 else np.zeros((N + 1, 2 * n))
    tk_all = t0 + T * np.arange(N + 1)
    tk_all[-1] = t1
    h_all = np.diff(tk_all)
    params = jnp.asarray(plant.parameter_vector())
    y = jnp.asarray(start)
    code, t_end, steps = jnp.int32(0), jnp.asarray(t0), jnp.asarray(0, dtype=jnp.int64)
    Ys, Us = [], []
    for lo in range(0, N, _CHUNK):
        hi = min(N, lo + _CHUNK)
        pad = _CHUNK - (hi - lo)
        ts = np.concatenate([tk_all[lo:hi], np.full(pad, tk_all[hi])])
        hs = np.concatenate([h_all[lo:hi], np.zeros(pad)])  # h = 0: an inactive period
        eps = np.concatenate([eps_all[lo:hi], np.zeros((pad, 2 * n))])
        (y, code, t_end, steps), (yr, ur, _) = chunk(y, code, t_end, steps, jnp.asarray(ts), jnp.asarray(hs),
                                                      jnp.asarray(eps), params)
        Ys.append(np.asarray(yr)[:hi - lo])
        Us.append(np.asarray(ur)[:hi - lo])
        if int(code) != 0:
            break
    y_end = np.asarray(y)
    code = int(code)
    u_last = np.asarray(measure_u(y, jnp.asarray(eps_all[-1]))) if code == 0 else np.full(plant.system.m, np.nan)
    Y = np.concatenate(Ys + [y_end[None]]) if code == 0 else np.concatenate(Ys)
    U = np.concatenate(Us + [u_last[None]]) if code == 0 else np.concatenate(Us)
    t = tk_all[:Y.shape[0]]
    if code != 0:  # rows after the failure: NaN, as in the continuous run
        Y = np.concatenate([Y, np.full((N + 1 - Y.shape[0], Y.shape[1]), np.nan)])
        U = np.concatenate([U, np.full((N + 1 - U.shape[0], U.shape[1]), np.nan)])
        t = tk_all
    finite = np.all(np.isfinite(Y), axis=1)
    safe = jnp.asarray(np.where(finite[:, None], Y, 0.0))
    H = np.where(finite, np.asarray(jax.vmap(loop.energy, in_axes=(0, None))(safe, params)), np.nan)
    Hd = np.where(finite, np.asarray(jax.vmap(loop.storage, in_axes=(0, None))(safe, params)), np.nan)
    status = Status(code)
    t_final = float(t_end)
    worst = "" if status is Status.SUCCESS else worst_component(y_end, loop.state_names)
    s = plant.system
    return Solution(
        t=np.asarray(t, dtype=float), y=Y, u=U.reshape(Y.shape[0], -1), H=H, Hd=Hd, status=status,
        message=status.advice(t_final, opts, worst) + (f"; sampled at T = {T:g} s" if status is Status.SUCCESS else ""),
        t_final=t_final, steps=int(steps), coordinate_names=tuple(v.name for v in s.q),
        momentum_names=tuple(v.name for v in s.p), state_names=controller.state_names, system=s.name,
        controller=controller.key, storage_name=controller.storage_name, options=opts, plant_values=plant.value_dict(), u_max=plant.u_max,
        sampling={"sample_period": T, "noise_std": std, "noise_seed": seed})
