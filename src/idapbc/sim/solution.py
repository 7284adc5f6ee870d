"""Result and option types of simulations, without JAX: :class:`Solution`, :class:`BatchSolution`,
:class:`SolverOptions` and the batch's parameter matrix (:func:`batch_parameters`).

Kept apart from :mod:`idapbc.sim.runner` (which imports diffrax and JAX) so that the C engine
(:mod:`idapbc.sim.engine_c`) builds the same objects on a warm path that never imports JAX.
"""

from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from idapbc.core import defaults as D
from idapbc.core.checks import finite_positive, integer_at_least
from idapbc.core.fileio import atomic_write_text, jsonable
from idapbc.errors import ModelError, ParameterError, SimulationInputError
from idapbc.sim import metrics as _metrics
from idapbc.sim.results import Result, Status, worst_component

#: Names of the solvers :func:`idapbc.sim.runner` accepts (``idapbc.sim.runner.SOLVERS`` maps them to diffrax).
SOLVER_NAMES = ("tsit5", "dopri5", "dopri8", "kvaerno5")


@dataclass(frozen=True)
class SolverOptions:
    """Integration options (hashable: they key the compilation cache).

    ``dt0`` is the first step size, passed explicitly to diffrax (and used by the C engine)
    so that both integrators start alike by documented behaviour, not by a library default.
    """

    solver: str = D.SOLVER
    rtol: float = D.RTOL
    atol: float = D.ATOL
    max_steps: int = D.MAX_STEPS
    divergence: float = D.DIVERGENCE
    samples: int = D.SAMPLES
    dt0: float = D.DT0

    def validate(self) -> SolverOptions:
        if self.solver not in SOLVER_NAMES:
            raise SimulationInputError(f"solver must be one of {sorted(SOLVER_NAMES)}, got {self.solver!r}")
        for name in ("rtol", "atol", "dt0", "divergence"):
            finite_positive(name, getattr(self, name), sep=" ")
        # int32 step counters in diffrax's loop, C longs in the C engine: beyond 2**31 - 1 both would wrap
        integer_at_least("max_steps", self.max_steps, 1, sep=" ", high=MAX_STEPS_LIMIT)
        integer_at_least("samples", self.samples, 2, sep=" ")
        return self


#: The solver keywords of :func:`idapbc.simulate` and :func:`idapbc.simulate_batch`, one per field.
SOLVER_FIELDS = tuple(f.name for f in fields(SolverOptions))


def resolve_options(options: SolverOptions | None, **given) -> dict:
    """The solver keywords a call runs with: its own keywords, or the fields of ``options``.

    ``given`` holds the call's solver keywords (``solver``, ``rtol``... as passed or defaulted).  With
    ``options`` (a :class:`SolverOptions`) every keyword must be at its default: a keyword given
    beside ``options=`` is refused, not silently overridden.
    """
    if options is None:
        return given
    if not isinstance(options, SolverOptions):
        raise SimulationInputError(f"options must be an idapbc.SolverOptions, got {type(options).__name__}")
    default = SolverOptions()
    clash = [k for k, v in given.items() if not (v is getattr(default, k) or v == getattr(default, k))]
    if clash:
        raise SimulationInputError(f"options: {', '.join(clash)} given both as keyword(s) and in options=; "
                                   "set them in the SolverOptions (SolverOptions(..., rtol=...)) or drop options=")
    return {k: getattr(options, k) for k in given}


#: The largest step budget accepted (a run that needs more steps than this is not a practical run).
MAX_STEPS_LIMIT = 2 ** 31 - 1


@dataclass(frozen=True, kw_only=True)
class Solution(Result):
    """Result of :func:`simulate`.

    Arrays are sampled at ``t`` (equally spaced over [t0, t1]); after a failure the samples
    past the failure time are NaN.  ``Hd`` is the controller's closed-loop storage function
    (Hd of eq. 4 for IDA-PBC, H_z for the adaptive controllers) evaluated with the plant's
    true parameters; ``H`` the plant's own energy (eq. 2).  ``q``, ``p``, ``xi`` and ``x``
    are views of ``y``.
    """

    status: Status
    message: str
    t_final: float
    steps: int
    plant_values: dict = field(default_factory=dict)
    sampling: dict | None = None  # sample period and noise of a sampled-data run
    #: The engine that integrated the run: ``jax`` (diffrax) or ``c`` / ``c-simdW`` (the generated C).
    engine: str = "jax"

    @property
    def success(self) -> bool:
        return self.status is Status.SUCCESS

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: the CLI contract (status, t, x, u, storage, storage_name; Hd as a deprecated
        alias for classical storages) plus metadata."""
        return jsonable({"status": self.status.label, "message": self.message, "t_final": self.t_final,
                         **self._common_dict(), "steps": self.steps, "options": self._options_dict(),
                         "plant": self.plant_values, "inputs": self.input_metrics(),
                         **({"sampling": self.sampling} if self.sampling else {})})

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


def solver_options(t0, t1, *, solver, rtol, atol, max_steps, divergence, samples, dt0=D.DT0) -> SolverOptions:
    """Validate the time span and the integration options shared by simulate and simulate_batch."""
    for name, val in (("t0", t0), ("t1", t1)):
        if not isinstance(val, (int, float, np.floating, np.integer)) or not math.isfinite(val):
            raise SimulationInputError(f"{name} must be a finite number, got {val!r}")
    if not t1 > t0:
        raise SimulationInputError(f"t1 must be greater than t0 = {t0}, got t1 = {t1}")
    for name, val in (("rtol", rtol), ("atol", atol), ("divergence", divergence), ("dt0", dt0)):
        if not isinstance(val, (int, float, np.floating, np.integer)) or isinstance(val, bool):
            raise SimulationInputError(f"{name} must be a number, got {val!r}")
    steps = int(max_steps) if isinstance(max_steps, (int, np.integer)) and not isinstance(max_steps, bool) \
        else max_steps
    return SolverOptions(solver, float(rtol), float(atol), steps, float(divergence), samples, float(dt0)).validate()


@dataclass(frozen=True, kw_only=True)
class BatchSolution(Result):
    """Result of :func:`simulate_batch`: ``N`` closed-loop simulations sampled at ``t``.

    Arrays have the sample index first.  After a failure a sample's rows past the failure
    time are NaN (as in :class:`idapbc.Solution`).  ``codes`` are :class:`Status` codes;
    :attr:`status` gives the :class:`Status` of each sample.  ``params`` holds every plant
    parameter of every sample (columns ``parameter_names``) and ``theta`` the true values of
    the parameters the controller estimates (``uncertain_names``; empty for non-adaptive
    controllers).
    """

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
    q_e: tuple
    angles: tuple
    #: The engine that integrated the batch: ``jax`` (vmapped diffrax) or ``c`` / ``c-simdW``.
    engine: str = "jax"
    wall_time: float = float("nan")

    def __len__(self) -> int:
        return int(self.codes.shape[0])

    @property
    def status(self) -> np.ndarray:
        """:class:`Status` of every sample (object array)."""
        return np.array([Status(int(c)) for c in self.codes], dtype=object)

    @property
    def success(self) -> np.ndarray:
        return self.codes == Status.SUCCESS

    def param(self, name: str) -> np.ndarray:
        """Values of the plant parameter ``name`` over the samples."""
        if name not in self.parameter_names:
            raise ParameterError(f"no plant parameter {name!r}; known: {', '.join(self.parameter_names)}")
        return self.params[:, self.parameter_names.index(name)]

    def status_counts(self) -> dict[str, int]:
        """Samples per status, by :attr:`Status.label` (statuses that occur)."""
        return {s.label: int(np.sum(self.codes == s)) for s in Status if np.any(self.codes == s)}

    def message(self, i: int) -> str:
        """The advice :func:`idapbc.sim.runner` would print for sample ``i``."""
        status = Status(int(self.codes[i]))
        worst = "" if status is Status.SUCCESS else worst_component(self.y_end[i], self.columns)
        return status.advice(float(self.t_final[i]), self.options, worst)

    def solution(self, i: int) -> Solution:
        """Sample ``i`` as an :class:`idapbc.Solution` (the same object :func:`simulate` returns)."""
        return Solution(
            t=self.t.copy(), y=self.y[i].copy(), u=self.u[i].copy(), H=self.H[i].copy(), Hd=self.Hd[i].copy(),
            status=Status(int(self.codes[i])), message=self.message(i), t_final=float(self.t_final[i]),
            steps=int(self.steps[i]), coordinate_names=self.coordinate_names, momentum_names=self.momentum_names,
            state_names=self.state_names, system=self.system, controller=self.controller,
            options=self.options, plant_values=dict(zip(self.parameter_names, self.params[i].tolist())),
            u_max=self.u_max, storage_name=self.storage_name)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: per-sample status labels, end times, steps and plant parameters, plus
        the samples of every trajectory (sample index first)."""
        return jsonable({"status": [Status(int(c)).label for c in self.codes], "t_final": self.t_final,
                         "steps": self.steps, **self._common_dict(), "parameter_names": self.parameter_names,
                         "params": self.params, "engine": self.engine})

    # ------------------------------------------------------------------ metrics
    def metrics(self, *, tol: float = D.CONVERGENCE_TOL, band: float = D.SETTLING_BAND,
                error_norm=None) -> dict[str, np.ndarray]:
        """Per-sample metrics (:mod:`idapbc.sim.metrics`), NaN where undefined.

        * ``success``: the integration completed (status success);
        * ``converged``: success and, at ``t1``, ``|q - q_e| <= tol`` (angles modulo 2 pi) and
          ``|p| <= tol``;
        * ``final_error``: ``|q(t1) - q_e|`` (angles wrapped);
        * ``settling_time``: first time after which ``|q - q_e|`` stays within ``band``;
        * ``max_abs_u``, ``control_energy`` (``int |u|^2 dt``, trapezoidal on the samples);
        * ``estimate_error``: ``|theta_hat(t1) - theta|`` for a controller estimating plant
          parameters (``uncertain_names``), NaN otherwise.

        ``error_norm``: :func:`idapbc.sim.metrics.error_norm` of ``q`` when already computed (the C
        engine computes it in C, bit-identical), shape ``(N, T)``.
        """
        q, p = self.q, self.p
        success = self.success
        final_q, final_p = q[:, -1], p[:, -1]
        with np.errstate(invalid="ignore"):
            converged = success & _metrics.converged(final_q, final_p, self.q_e, self.angles, tol)
            err = _metrics.error_norm(q, self.q_e, self.angles) if error_norm is None else error_norm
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


# --------------------------------------------------------------------------- inputs of a batch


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
    if arr.shape[0] == 0:
        raise SimulationInputError(f"{name} is empty; give at least one sample (shape (N, {width}), N >= 1)")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[:5].tolist()
        raise SimulationInputError(f"{name} must be finite; non-finite entries at (sample, column) {bad}")
    return arr


def batch_parameters(plant, param_values: Mapping[str, Any] | None, count: int | None) -> np.ndarray:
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


def _check_inertia_batch(system, values: np.ndarray, samples: int = 32) -> None:
    """Vectorised :meth:`MechanicalSystem.check_inertia` over parameter sets (rows of ``values``)."""
    uniq, inverse = np.unique(values, axis=0, return_inverse=True)
    from idapbc.core._pd import min_eigenvalue, sample_points
    from idapbc.core.lambdify import numpy_function

    qs = sample_points(system.n, samples, seed=D.SEED)
    Mnum = numpy_function([system.q, system.parameter_symbols], system.M)
    mats = np.broadcast_to(Mnum(qs[None, :, :], uniq[:, None, :]), (uniq.shape[0], samples, system.n, system.n))
    bad_u = ~(min_eigenvalue(mats).min(axis=-1) > 0)
    if np.any(bad_u):
        bad = np.flatnonzero(bad_u[inverse.ravel()])
        raise ModelError(
            f"M(q) of {system.name} is not positive definite for samples {bad[:5].tolist()}"
            f"{'...' if bad.size > 5 else ''} (e.g. {dict(zip(system.parameter_names, values[bad[0]].tolist()))}); "
            "narrow the swept parameter ranges")
