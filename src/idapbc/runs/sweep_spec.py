"""What a sweep is: its spec, its ranges and the samples they give.

:class:`SweepSpec` (a realised :class:`idapbc.runs.scenario.Scenario` dict plus the :class:`Range`
of each swept or fixed quantity, the seed, grid or random samples, chunk size, tolerances and
engine) is everything that determines a sweep's results and its digest; :func:`parse_range`
reads ``NAME=LO:HI`` / ``NAME=VALUE`` and :func:`spec_from_dict` the plain JSON form the
manifest and the Dask tasks carry.  :class:`SweepContext` is what a sweep needs besides the
spec (the built plant and controller), :func:`realise_spec` builds both, and
:func:`sample_inputs` turns the spec's samples into the initial states and plant parameter
values of every run.  Running is :mod:`idapbc.runs.sweep`, the directory
:mod:`idapbc.runs.sweep_store`.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from idapbc.core import defaults as D
from idapbc.core.fileio import check_memory
from idapbc.errors import SweepError

#: Engines a sweep's chunks can be computed with (``auto`` resolves to one of them first).
ENGINES = ("jax", "c")


@dataclass(frozen=True)
class Range:
    """One swept (``lo < hi``) or fixed (``lo == hi``) quantity."""

    name: str
    lo: float
    hi: float

    @property
    def swept(self) -> bool:
        return self.hi != self.lo


def parse_range(text: str, what: str) -> Range:
    """``NAME=LO:HI`` (swept) or ``NAME=VALUE`` (fixed)."""
    if "=" not in text:
        raise SweepError(f"{what}: expected NAME=LO:HI or NAME=VALUE, got {text!r}")
    name, val = (s.strip() for s in text.split("=", 1))
    if not name:
        raise SweepError(f"{what}: missing name in {text!r}")
    parts = val.split(":")
    try:
        nums = [float(p) for p in parts]
    except ValueError:
        raise SweepError(f"{what}: {name}: {val!r} is not a number or LO:HI range") from None
    if len(nums) == 1:
        nums = nums * 2
    if len(nums) != 2:
        raise SweepError(f"{what}: {name}: expected LO:HI, got {val!r}")
    lo, hi = nums
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise SweepError(f"{what}: {name}: bounds must be finite, got {val!r}")
    if hi < lo:
        raise SweepError(f"{what}: {name}: LO must not exceed HI, got {lo:g}:{hi:g}")
    return Range(name, lo, hi)


@dataclass(frozen=True)
class SweepSpec:
    """Everything that determines a sweep's results (stored in the manifest): a scenario plus
    ranges.

    ``scenario`` is the full, realised :class:`idapbc.runs.scenario.Scenario` dict (every default
    filled in), so a resume compares what actually runs; ``params`` are plant parameter
    ranges; ``x0_ranges`` ranges of initial-state entries by name (``q1``, ``p2``, a
    controller state...), the others taken from the scenario's x0/xi0.  ``tol`` and ``band``
    are the convergence tolerance and settling band of the metrics.  ``engine`` is the
    integration engine that computes the chunks (``jax`` or ``c``, :mod:`idapbc.sim.engine_c`): part
    of the digest of a C sweep, so a resume never mixes chunks of two engines (a JAX spec's
    dict leaves it out, so the digests of JAX sweeps are those of earlier versions).
    """

    scenario: Mapping[str, Any]
    n: int
    seed: int = D.SEED
    grid: bool = False
    chunk_size: int = 500
    params: tuple = ()
    x0_ranges: tuple = ()
    tol: float = D.CONVERGENCE_TOL
    band: float = D.SETTLING_BAND
    engine: str = "jax"

    def __post_init__(self):
        from idapbc.runs.scenario import Scenario

        sc = self.scenario
        if isinstance(sc, str):
            sc = Scenario(sc)
        if isinstance(sc, Scenario):
            sc = sc.to_dict()
        if not isinstance(sc, Mapping):
            raise SweepError(f"scenario: expected a Scenario or its dict, got {type(sc).__name__}")
        Scenario.from_dict(sc)  # validates
        object.__setattr__(self, "scenario", json.loads(json.dumps(dict(sc))))
        if not isinstance(self.n, (int, np.integer)) or isinstance(self.n, bool) or self.n < 1:
            raise SweepError(f"n: must be a positive integer, got {self.n!r}")
        if not isinstance(self.chunk_size, (int, np.integer)) or self.chunk_size < 1:
            raise SweepError(f"chunk_size: must be a positive integer, got {self.chunk_size!r}")
        names = [r.name for r in self.params] + [r.name for r in self.x0_ranges]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise SweepError(f"params/x0_ranges: each quantity may be given once; repeated: {', '.join(dup)}")
        for name in ("tol", "band"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise SweepError(f"{name}: must be a finite number > 0, got {v!r}")
        if self.engine not in ENGINES and not (str(self.engine).startswith("c-simd") and str(self.engine)[6:].isdigit()):
            raise SweepError(f"engine: must be one of {', '.join(ENGINES)}, got {self.engine!r}")
        if self.grid and not self.swept_names:
            raise SweepError("grid: needs at least one swept range (NAME=LO:HI)")
        if not isinstance(self.seed, (int, np.integer)) or isinstance(self.seed, bool) or self.seed < 0:
            raise SweepError(f"seed: must be an integer >= 0, got {self.seed!r}")
        self._check_memory()

    def _check_memory(self) -> None:
        """Refuse sizes whose arrays cannot fit: every chunk is padded to ``chunk_size`` rows of
        ``samples`` output times (:func:`idapbc.sim.batch.simulate_batch`), and the samples'
        inputs and results are held for all ``total`` samples at once."""
        sc = self.scenario
        # floats per output time of one trajectory (state and controller state; 2 * 12 + 4 unknown)
        width = len(sc.get("x0") or ()) + len(sc.get("xi0") or ()) or 28
        samples = self.samples
        check_memory("samples", samples, 8 * 4 * (width + 2), "output times per trajectory")
        check_memory("chunk_size", int(self.chunk_size), 8 * 4 * (width + 2) * samples,
                     f"samples per chunk of {samples} output times each")
        per_sample = 8 * (6 * width + 32 + len(self.params))
        check_memory("n", int(self.n), per_sample, "samples")
        check_memory("n", self.total, per_sample, "samples (the grid's points)")

    @property
    def system(self) -> str:
        return self.scenario["system"]

    @property
    def controller(self) -> str:
        return self.scenario["controller"]

    def _run(self, key: str, default=None):
        value = self.scenario.get(key)
        return default if value is None else value

    @property
    def t1(self) -> float:
        return float(self._run("t1", 20.0))

    @property
    def samples(self) -> int:
        return int(self._run("samples", D.SAMPLES))

    @property
    def solver(self) -> str:
        return self._run("solver", D.SOLVER)

    @property
    def rtol(self) -> float:
        return float(self._run("rtol", D.RTOL))

    @property
    def atol(self) -> float:
        return float(self._run("atol", D.ATOL))

    @property
    def max_steps(self) -> int:
        return int(self._run("max_steps", D.MAX_STEPS))

    @property
    def divergence(self) -> float:
        return float(self._run("divergence", D.DIVERGENCE))

    @property
    def swept_names(self) -> list[str]:
        return [r.name for r in self.params + self.x0_ranges if r.swept]

    @property
    def grid_points(self) -> int:
        """Points per swept axis of a grid (the total is this to the number of axes)."""
        d = len(self.swept_names)
        return max(2, int(round(self.n ** (1.0 / d)))) if d else 1

    @property
    def total(self) -> int:
        """Number of samples (a grid rounds ``n`` to a power of the points per axis)."""
        return self.grid_points ** len(self.swept_names) if self.grid else int(self.n)

    @property
    def n_chunks(self) -> int:
        return -(-self.total // self.chunk_size)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["params"] = [[r.name, r.lo, r.hi] for r in self.params]
        d["x0_ranges"] = [[r.name, r.lo, r.hi] for r in self.x0_ranges]
        if d["engine"] == "jax":  # as before engines were recorded: the same digests
            del d["engine"]
        return json.loads(json.dumps(d))  # plain JSON types, as read back from the manifest

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()[:16]

    # ------------------------------------------------------------------ samples
    def sample(self) -> dict[str, np.ndarray]:
        """Values of every swept quantity for every sample (deterministic in the spec and seed)."""
        swept = [r for r in self.params + self.x0_ranges if r.swept]
        if not swept:
            return {}
        if self.grid:
            k = self.grid_points
            axes = [np.linspace(r.lo, r.hi, k) for r in swept]
            mesh = np.meshgrid(*axes, indexing="ij")
            return {r.name: m.ravel() for r, m in zip(swept, mesh)}
        rng = np.random.default_rng(self.seed)
        return {r.name: rng.uniform(r.lo, r.hi, self.total) for r in swept}


@dataclass
class SweepContext:
    """What a sweep needs besides the spec: the built plant, controller and model bundle."""

    plant: Any
    controller: Any
    x0: np.ndarray
    xi0: np.ndarray
    state_names: tuple
    q_e: tuple = ()

    @classmethod
    def from_realised(cls, r) -> SweepContext:
        """The context of a realised scenario (:meth:`idapbc.runs.scenario.Scenario.realise`)."""
        names = tuple(s.name for s in r.plant.system.x) + tuple(r.controller.state_names)
        return cls(r.plant, r.controller, np.asarray(r.x0, dtype=float), np.asarray(r.xi0, dtype=float).ravel(),
                   names, tuple(r.controller.design.q_e))


def realise_spec(spec: SweepSpec) -> tuple[SweepSpec, SweepContext]:
    """Realise the spec's scenario: the spec with every default filled in, and its context."""
    from dataclasses import replace

    from idapbc.runs.scenario import Scenario

    r = Scenario.from_dict(spec.scenario).realise()
    return replace(spec, scenario=r.scenario.to_dict()), SweepContext.from_realised(r)


def sample_inputs(spec: SweepSpec, ctx: SweepContext) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """(x0s (N, 2n), xi0s (N, k), plant parameter values by name) of every sample."""
    N = spec.total
    values = spec.sample()
    n2 = ctx.x0.size
    Y = np.tile(np.concatenate([ctx.x0, ctx.xi0]), (N, 1))
    names = list(ctx.state_names)
    for r in spec.x0_ranges:
        if r.name not in names:
            raise SweepError(f"x0_ranges: {r.name} is not a state of this closed loop; states: {', '.join(names)}")
        Y[:, names.index(r.name)] = values[r.name] if r.swept else r.lo
    plant_names = ctx.plant.parameter_names
    params = {}
    for r in spec.params:
        if r.name not in plant_names:
            raise SweepError(f"params: the plant has no parameter {r.name}; known: {', '.join(plant_names)}")
        params[r.name] = values[r.name] if r.swept else np.full(N, r.lo)
    return Y[:, :n2], Y[:, n2:], params


def spec_from_dict(d: Mapping[str, Any]) -> SweepSpec:
    """The :class:`SweepSpec` of :meth:`SweepSpec.to_dict` (plain JSON data)."""
    d = dict(d)
    d["params"] = tuple(Range(str(a), float(b), float(c)) for a, b, c in d.get("params", ()))
    d["x0_ranges"] = tuple(Range(str(a), float(b), float(c)) for a, b, c in d.get("x0_ranges", ()))
    return SweepSpec(**d)
