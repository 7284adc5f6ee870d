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
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import math
import os
import socket
import time
import warnings
from collections.abc import Callable, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from idapbc.core import defaults as D
from idapbc.core.fileio import atomic_write_bytes, check_memory, json_default, safe_text
from idapbc.errors import SweepError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX: no lock
    fcntl = None  # type: ignore[assignment]

#: Manifest format (2: the spec holds the full scenario; 3: chunks carry sha256 files).
FORMAT = 3
#: Engines a sweep's chunks can be computed with (``auto`` resolves to one of them first).
ENGINES = ("jax", "c")
#: Percentiles reported in the summary.
PERCENTILES = (5, 25, 50, 75, 95)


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


# --------------------------------------------------------------------------- files


def _npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **dict(arrays))  # type: ignore[arg-type]  # numpy stub: savez(**arrays) reads as allow_pickle
    return buf.getvalue()


def chunk_path(directory: str, index: int) -> str:
    return os.path.join(directory, "chunks", f"chunk_{index:05d}.npz")


def _package_version() -> str:
    from idapbc.core._version import __version__

    return __version__


def _spec_diff(old: Mapping, new: Mapping, prefix: str = "") -> list[str]:
    keys = sorted(set(old) | set(new))
    out = []
    for k in keys:
        a, b = old.get(k), new.get(k)
        if a == b:
            continue
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            out += _spec_diff(a, b, f"{prefix}{k}.")
        else:
            out.append(f"{prefix}{k}: stored {a!r}, now {b!r}")
    return out


# ------------------------------------------------------------------ lock

#: Lock file of a sweep directory (``fcntl.flock``; the file holds the holder's pid and host).
LOCK_NAME = "sweep.lock"
_HELD: dict[str, list] = {}  # realpath -> [fd, depth]: this process's locks (re-entrant)


def _make_directory(directory: str) -> None:
    if os.path.islink(directory) and not os.path.exists(directory):
        raise SweepError(f"out: {directory} is a dangling symbolic link; choose another output directory")
    try:
        os.makedirs(directory, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"out: cannot create the directory {directory} ({exc.strerror or exc}); "
                         "choose another output directory") from None
    if not os.path.isdir(directory):
        raise SweepError(f"out: {directory} is not a directory; choose another output directory")


@contextmanager
def sweep_lock(directory: str):
    """Hold ``DIR/sweep.lock`` (an exclusive ``fcntl.flock``) while a sweep writes into ``directory``.

    Re-entrant within a process; a second process gets a one-line :class:`SweepError` naming
    the holder.  The kernel drops the lock when its holder exits, even when it is killed.
    """
    directory = os.fspath(directory)
    key = os.path.realpath(directory)
    if key not in _HELD:
        _make_directory(directory)
        path = os.path.join(directory, LOCK_NAME)
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise SweepError(f"out: cannot open the lock file {path} ({exc.strerror or exc}); "
                             "choose another output directory") from None
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                try:
                    holder = os.read(fd, 200).decode("utf-8", "replace").strip() or "holder unknown"
                finally:
                    os.close(fd)
                raise SweepError(f"out: {directory} is in use by another sweep ({holder}; lock file {path}); "
                                 "wait for it to finish or choose another output directory") from None
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"pid {os.getpid()} on {socket.gethostname()} since "
                         f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}\n".encode())
        except OSError:
            pass  # the lock itself holds; only the holder's note is missing
        _HELD[key] = [fd, 0]
    _HELD[key][1] += 1
    try:
        yield
    finally:
        _HELD[key][1] -= 1
        if _HELD[key][1] == 0:
            os.close(_HELD.pop(key)[0])  # closing the descriptor releases the flock


def _locked(fn):
    """Run ``fn(directory, ...)`` holding :func:`sweep_lock` on ``directory``."""

    @functools.wraps(fn)
    def wrapper(directory, *args, **kwargs):
        with sweep_lock(directory):
            return fn(directory, *args, **kwargs)

    return wrapper


# ------------------------------------------------------------------ manifest


def _chunk_files(directory: str) -> list[str]:
    """Names of the chunk files in ``DIR/chunks`` (finished or damaged)."""
    try:
        return sorted(f for f in os.listdir(os.path.join(directory, "chunks"))
                      if f.startswith("chunk_") and f.endswith(".npz"))
    except OSError:
        return []


def prepare_directory(directory: str, spec: SweepSpec, *, resume: bool, engine_note: str | None = None) -> dict:
    """Create or check ``directory``'s manifest; returns it.

    A resume (``resume=True``) must match the stored spec (the full scenario, with the model
    file's sha256) and package version exactly, else :class:`SweepError` says what differs.
    Without ``resume`` a directory holding chunk files is refused; a manifest without any
    chunk file (a start that failed before its first chunk) holds no results and is
    replaced, so a corrected re-run is never blocked.  The manifest records the engine
    (``spec.engine``, with ``engine_note``: why ``--engine auto`` fell back to JAX).
    """
    directory = os.fspath(directory)
    with sweep_lock(directory):
        return _prepare(directory, spec, resume, engine_note)


def _prepare(directory: str, spec: SweepSpec, resume: bool, engine_note: str | None = None) -> dict:
    path = os.path.join(directory, "manifest.json")
    manifest = {"format": FORMAT, "spec": spec.to_dict(), "digest": spec.digest(), "seed": spec.seed,
                "idapbc_version": _package_version(), "total": spec.total, "n_chunks": spec.n_chunks,
                "engine": spec.engine, **({"engine_fallback": engine_note} if engine_note else {})}
    chunks = _chunk_files(directory)
    fresh = "" if chunks else " (no chunk is finished: run without --resume to start afresh)"
    if os.path.lexists(path) and resume:
        try:
            with open(path, encoding="utf-8") as fh:
                stored = json.load(fh)
            if not isinstance(stored, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError, RecursionError) as exc:
            raise SweepError(f"out: {path} is not a readable sweep manifest ({exc}); "
                             + (f"{directory} holds {len(chunks)} chunk file(s): move them away or use a new "
                                "output directory" if chunks else "run without --resume to start afresh")) from None
        old_spec: dict = stored["spec"] if isinstance(stored.get("spec"), dict) else {}
        old_sc: dict = old_spec["scenario"] if isinstance(old_spec.get("scenario"), dict) else {}
        new_spec: dict = spec.to_dict()
        new_sc: dict = new_spec["scenario"]
        if old_sc.get("system") == new_sc.get("system") and old_sc.get("system_hash") != new_sc.get("system_hash"):
            raise SweepError(
                f"resume: the model file {new_sc.get('system')} changed since the sweep in {directory} started "
                f"(sha256 {str(old_sc.get('system_hash'))[:12]}..., now {str(new_sc.get('system_hash'))[:12]}...); "
                f"restore the file or sweep into a new output directory{fresh}")
        # a spec without "engine" is a JAX sweep (SweepSpec.to_dict leaves the default out)
        diffs = _spec_diff({"engine": "jax", **old_spec}, {"engine": "jax", **new_spec})
        if stored.get("idapbc_version") != manifest["idapbc_version"]:
            diffs.append(f"idapbc_version: stored {stored.get('idapbc_version')!r}, now {manifest['idapbc_version']!r}")
        if stored.get("format") != FORMAT:
            diffs.append(f"format: stored {stored.get('format')!r}, now {FORMAT}")
        if diffs:
            raise SweepError(f"resume: cannot resume the sweep in {directory}: its spec differs "
                             f"({'; '.join(diffs)}); rerun with the stored options or use a new output "
                             f"directory{fresh}")
        return stored
    if os.path.lexists(path):
        if chunks:
            raise SweepError(f"resume: {directory} already holds a sweep ({len(chunks)} chunk file(s)); add "
                             "--resume (resume=True) to continue it, or choose another output directory")
        # a start that failed before its first chunk left only its manifest: nothing to lose
        _log(directory, f"replaced the manifest of a start without chunks, pid {os.getpid()} at {time.time():.3f}")
    atomic_write_bytes(path, (json.dumps(manifest, indent=2) + "\n").encode())
    return manifest


# ------------------------------------------------------------------ chunks


def _checksum_path(path: str) -> str:
    return path + ".sha256"


def write_chunk(directory: str, index: int, arrays: Mapping[str, np.ndarray]) -> str:
    """Write the sha256 of chunk ``index`` (``chunk_NNNNN.npz.sha256``), then the chunk, each
    atomically.

    The checksum goes first, so a kill between the two leaves no chunk file (it is computed
    again) rather than a chunk without its checksum.  A chunk whose checksum file is missing or
    differs (a flipped bit, a foreign copy) is not finished: :func:`finished_chunks`
    recomputes it.  Returns the chunk's path.
    """
    path = chunk_path(directory, index)
    data = _npz_bytes(arrays)
    atomic_write_bytes(_checksum_path(path),
                       f"{hashlib.sha256(data).hexdigest()}  {os.path.basename(path)}\n".encode())
    atomic_write_bytes(path, data)
    return path


def read_chunk(directory: str, spec: SweepSpec, index: int) -> dict[str, np.ndarray]:
    """The arrays of chunk ``index``, checked against its sha256 and the spec's digest.

    Raises :class:`SweepError` (one line, with the reason) for a missing, damaged or
    foreign chunk; never a ``zipfile`` or NumPy error.
    """
    path = chunk_path(directory, index)
    try:
        with open(path, "rb") as fh:
            data = fh.read()
    except FileNotFoundError:
        raise SweepError(f"resume: chunk {index} of the sweep in {directory} is missing; run again with "
                         "--resume to compute it") from None
    except OSError as exc:
        raise SweepError(f"resume: chunk {index} ({path}) cannot be read ({exc.strerror or exc})") from None
    try:
        with open(_checksum_path(path), encoding="ascii") as fh:
            want = fh.read(200).split()[0]
    except (OSError, UnicodeDecodeError, IndexError):
        raise SweepError(f"resume: chunk {index} ({path}) has no readable checksum file (a write cut short?)") \
            from None
    got = hashlib.sha256(data).hexdigest()
    if got != want:
        raise SweepError(f"resume: chunk {index} ({path}) is damaged: sha256 {got[:12]}..., recorded "
                         f"{want[:12]}...")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays: dict[str, np.ndarray] = {k: np.asarray(z[k]) for k in z.files}
    except Exception as exc:  # noqa: BLE001 - any decoding failure of a checksummed file is damage
        raise SweepError(f"resume: chunk {index} ({path}) cannot be decoded ({type(exc).__name__}: {exc})") from None
    if str(arrays.get("digest")) != spec.digest() or int(arrays.get("index", -1)) != index:
        raise SweepError(f"resume: chunk {index} ({path}) belongs to another sweep (digest "
                         f"{str(arrays.get('digest'))[:16]}, now {spec.digest()})")
    return arrays


def finished_chunks(directory: str, spec: SweepSpec) -> set[int]:
    """Indices of the chunk files present, intact (sha256) and of this spec.

    A chunk file that is present but damaged, unverifiable or foreign is reported with a
    ``RuntimeWarning`` and left out, so the sweep recomputes it.
    """
    done = set()
    for i in range(spec.n_chunks):
        if not os.path.lexists(chunk_path(directory, i)):
            continue
        try:
            read_chunk(directory, spec, i)
        except SweepError as exc:
            warnings.warn(safe_text(f"{str(exc).removeprefix('resume: ')}; recomputing it"), RuntimeWarning,
                          stacklevel=2)
            continue
        done.add(i)
    return done


def _log(directory: str, text: str) -> None:
    """Append a line to ``chunks.log`` (a record for people and tests; resumes read the chunk
    files and their checksums, which :func:`write_chunk` makes durable).  Written through to
    the OS, so a killed process keeps it; not fsynced: one ``fsync`` per chunk (5-20 ms here)
    on the main thread held the chunk pipeline for a diagnostic line."""
    with open(os.path.join(directory, "chunks.log"), "a", encoding="utf-8") as fh:
        fh.write(text + "\n")


# --------------------------------------------------------------------------- running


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
        chunk_size=spec.chunk_size,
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


def spec_from_dict(d: Mapping[str, Any]) -> SweepSpec:
    """The :class:`SweepSpec` of :meth:`SweepSpec.to_dict` (plain JSON data)."""
    d = dict(d)
    d["params"] = tuple(Range(str(a), float(b), float(c)) for a, b, c in d.get("params", ()))
    d["x0_ranges"] = tuple(Range(str(a), float(b), float(c)) for a, b, c in d.get("x0_ranges", ()))
    return SweepSpec(**d)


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


def load_results(directory: str, spec: SweepSpec) -> dict[str, np.ndarray]:
    """All chunk files concatenated in sample order; every chunk must be present and intact
    (:func:`read_chunk`), else a one-line :class:`SweepError`."""
    parts = []
    for i in range(spec.n_chunks):
        z = read_chunk(directory, spec, i)
        parts.append({k: v for k, v in z.items() if k not in ("index", "digest")})
    out = {k: np.concatenate([p_[k] for p_ in parts], axis=0) for k in parts[0]}
    for name, vals in spec.sample().items():
        out[f"swept_{name}"] = vals
    return out


# --------------------------------------------------------------------------- summary and plots


def _percentiles(values: np.ndarray) -> dict:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"count": 0}
    out = {"count": int(v.size), "mean": float(v.mean())}
    out.update({f"p{p}": float(np.percentile(v, p)) for p in PERCENTILES})
    return out


def summarize(results: Mapping[str, np.ndarray], spec: SweepSpec, ctx: SweepContext) -> dict:
    """Verdict tally (:mod:`idapbc.analysis.outcome`), success rates and percentiles (settling time,
    estimate error, final error, |u|max)."""
    from idapbc.sim.results import Status

    _CODES = list(Status)  # as idapbc.sim.runner._CODES, without importing JAX
    codes = results["codes"]
    N = int(codes.size)
    endpoint = results["metric_converged"].astype(bool)  # |q(t1) - q_e|, |p(t1)| <= tol only
    counts = {s.label: int(np.sum(codes == i)) for i, s in enumerate(_CODES) if np.any(codes == i)}
    extra: dict[str, Any] = {}
    # success: the verdict "converged" (within tol at t1, storage settled, error not grown 10-fold
    # from its start: idapbc.analysis.outcome), not the end-point test, which accepts a run that stays in
    # the tolerance while it grows; chunks written before the verdicts have only the end-point test
    converged, rule = endpoint, f"|q(t1) - q_e| <= {spec.tol:g} (angles modulo 2 pi) and |p(t1)| <= {spec.tol:g}"
    if "verdict" in results:  # chunks written before the verdicts (docs/outcomes.md) have none
        from idapbc.analysis.outcome import VERDICTS

        v = np.asarray(results["verdict"])
        extra["verdicts"] = {name: int(np.sum(v == i)) for i, name in enumerate(VERDICTS) if np.any(v == i)}
        converged = v == VERDICTS.index("converged")
        rule = f"verdict converged (docs/outcomes.md; tol {spec.tol:g})"
        extra["endpoint_within_tol_rate"] = float(endpoint.mean())
    from idapbc.control.estimation.summary import sweep_summary

    est = sweep_summary(ctx.controller, results, ctx.x0.size)
    if est is not None:
        extra["estimation"] = est
    return {
        "scenario": spec.scenario, "system": spec.system, "controller": spec.controller, "samples": N, "seed": spec.seed, "grid": spec.grid,
        "swept": spec.swept_names, **extra, "status_counts": counts,
        "success_rate": float(converged.mean()),
        "integration_success_rate": float(np.mean(codes == 0)),
        "convergence": rule,
        "convergence_tol": spec.tol, "settling_band": spec.band,
        "settling_time": _percentiles(results["metric_settling_time"]),
        "estimate_error": _percentiles(results["metric_estimate_error"]),
        "final_error": _percentiles(results["metric_final_error"]),
        "max_abs_u": _percentiles(results["metric_max_abs_u"]),
    }


def format_summary(summary: Mapping) -> str:
    """Human-readable lines of :func:`summarize`'s dict."""
    lines = [f"sweep {summary['system']} / {summary['controller']}: {summary['samples']} samples "
             f"({'grid' if summary['grid'] else 'seed ' + str(summary['seed'])}; swept: "
             f"{', '.join(summary['swept']) or 'nothing'})",
             *(["  verdicts: " + ", ".join(f"{k} {v} ({100 * v / max(summary['samples'], 1):.1f}%)"
                                            for k, v in summary["verdicts"].items())
                + " (docs/outcomes.md)"] if "verdicts" in summary else []),
             f"  success rate {100 * summary['success_rate']:.1f}% (converged: {summary['convergence']})",
             f"  integration success {100 * summary['integration_success_rate']:.1f}%; statuses "
             + ", ".join(f"{k} {v}" for k, v in summary["status_counts"].items())]
    for key, label in (("settling_time", f"settling time [s] (band {summary['settling_band']:g})"),
                       ("estimate_error", "estimate error |theta_hat - theta|"), ("final_error", "final error"),
                       ("max_abs_u", "max |u|")):
        st = summary[key]
        if st.get("count"):
            lines.append(f"  {label}: " + ", ".join(f"p{p} {st[f'p{p}']:.4g}" for p in PERCENTILES)
                         + f" (n = {st['count']})")
    if "estimation" in summary:
        from idapbc.control.estimation.summary import format_lines

        lines += format_lines(summary["estimation"])
    if "wall_time_s" in summary:
        lines.append(f"  {summary.get('computed_chunks', 0)} chunk(s) computed, {summary.get('resumed_chunks', 0)} "
                     f"reused, {summary['wall_time_s']:.1f} s"
                     + (f" (engine {summary['engine']})" if "engine" in summary else ""))
    for f in summary.get("files", []):
        lines.append(f"  wrote {f}")
    return "\n".join(lines)


def _axis_label(name: str, ctx: SweepContext | None) -> str:
    """A swept quantity's axis label with its unit (plant parameters carry units; states are q or p)."""
    from idapbc.analysis.plotting import plain_label

    unit = None
    plant = getattr(ctx, "plant", None)
    for prm in getattr(plant, "parameters", ()) or ():
        if prm.name == name:
            unit = prm.unit
    label = plain_label(name) if not name.startswith("friction") else name.replace("_", " ")
    return f"{label} [{unit}]" if unit and unit != "1" else label


def plot_sweep(directory: str, results: Mapping[str, np.ndarray], spec: SweepSpec, ctx: SweepContext) -> list[str]:
    """Final error and settling time against each swept quantity, coloured by outcome verdict;
    a basin map over the first two swept initial states."""
    from idapbc.analysis.plotting import plot_map

    files = []
    success = results["metric_converged"].astype(bool)
    title = f"{spec.system} / {spec.controller}"
    for name in spec.swept_names:
        path = os.path.join(directory, f"outcome_vs_{name}.png")
        files.append(plot_outcome_vs(results[f"swept_{name}"], results, path, xlabel=_axis_label(name, ctx),
                                     title=f"{title}: outcome against {name}", tol=spec.tol, band=spec.band))
    x0_swept = [r.name for r in spec.x0_ranges if r.swept]
    if len(x0_swept) >= 2:
        a, b = x0_swept[:2]
        path = os.path.join(directory, f"basin_{a}_{b}.png")
        if "verdict" in results:
            files.append(plot_verdict_map(results[f"swept_{a}"], results[f"swept_{b}"], results["verdict"], path,
                                          xlabel=_axis_label(a, ctx) + "(0)", ylabel=_axis_label(b, ctx) + "(0)",
                                          title=f"{title}: basin of attraction (outcome verdicts)"))
        else:
            files.append(plot_map(results[f"swept_{a}"], results[f"swept_{b}"], success.astype(float), path,
                                  xlabel=f"{a}(0)", ylabel=f"{b}(0)", title=f"{title}: basin of attraction",
                                  cbar="converged"))
    return files


def plot_outcome_vs(x, results: Mapping[str, np.ndarray], path: str, *, xlabel: str, title: str, tol: float,
                    band: float) -> str:
    """Two panels against a swept quantity: final error |q(t1) - q_e| (log scale, the convergence
    tolerance drawn) and settling time (band on |q - q_e|), each sample coloured by its verdict.

    Up to :data:`idapbc.analysis.plotting.DENSITY_MIN` samples one marker each; above, an image whose
    cells mix the verdict colours of their samples (opacity: how many), so the figure's cost
    does not grow with N (the per-sample values are in results.npz)."""
    from idapbc.analysis.outcome import VERDICTS
    from idapbc.analysis.plotting import draw_categories, fixed_figure, log_axis, save_fixed

    x = np.asarray(x, float)
    err = np.asarray(results.get("metric_final_error", np.full(x.shape, np.nan)), float)
    settle = np.asarray(results.get("metric_settling_time", np.full(x.shape, np.nan)), float)
    codes = np.asarray(results["verdict"], np.int64) if "verdict" in results else np.zeros(x.shape, np.int64)
    names = list(VERDICTS) if "verdict" in results else ["all"]
    colours = [VERDICT_COLOURS.get(nm, "black") for nm in names]
    err = np.maximum(err, 1e-16)
    fig = fixed_figure((6.5, 5.5), left=1.0, top=0.65)
    a1, a2 = fig.subplots(2, 1, sharex=True)
    fin = np.isfinite(err)
    lo = float(min(err[fin].min(), tol)) if fin.any() else tol / 10
    hi = float(max(err[fin].max(), tol)) if fin.any() else tol * 10
    pad = (hi / lo) ** 0.04 if hi > lo else 2.0
    handles = draw_categories(a1, x, err, codes, names, colours, yedges=np.geomspace(lo / pad, hi * pad, 121))
    draw_categories(a2, x, settle, codes, names, colours)
    log_axis(a1, lo / pad, hi * pad)
    a1.axhline(tol, color="gray", ls=":", lw=1.0)
    from matplotlib.lines import Line2D

    handles.append(Line2D([], [], color="gray", ls=":", lw=1.0, label=f"tolerance {tol:g}"))
    a1.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=4, fontsize=7, frameon=False,
              borderaxespad=0.2, handlelength=1.2, columnspacing=1.0)
    fig.suptitle(title, fontsize=10, y=1 - 0.12 / 5.5)
    a1.set_ylabel("final error |q(t\u2081) \u2212 q\u2091| [rad or m]")  # Unicode: no mathtext parser
    a2.set_ylabel(f"settling time [s] (band {band:g})")
    a2.set_xlabel(xlabel)
    for ax, v in ((a1, err), (a2, settle)):
        ax.grid(True, alpha=0.3)
        missing = int(np.sum(~np.isfinite(v)))
        if missing:
            ax.text(0.99, 0.02, f"{missing} sample(s) without a finite value: not drawn", transform=ax.transAxes,
                    ha="right", va="bottom", fontsize=7)
    return save_fixed(fig, path)


#: Colour of each verdict in the basin maps.
VERDICT_COLOURS = {"converged": "tab:green", "settled_elsewhere": "tab:orange", "diverging": "tab:red",
                   "oscillating": "tab:purple", "not_settled": "tab:olive", "failed": "black"}


def plot_verdict_map(x, y, codes, path: str, *, xlabel: str, ylabel: str, title: str) -> str:
    """Map of the outcome verdicts (codes into :data:`idapbc.analysis.outcome.VERDICTS`) over two swept
    quantities: one marker per sample, or above :data:`idapbc.analysis.plotting.DENSITY_MIN` samples an
    image (a grid: one cell per grid point, exact)."""
    from idapbc.analysis.outcome import VERDICTS
    from idapbc.analysis.plotting import draw_categories, fixed_figure, save_fixed

    x, y, codes = np.asarray(x, float), np.asarray(y, float), np.asarray(codes, np.int64)
    fig = fixed_figure((5.5, 5.0), left=0.9, top=0.65)
    ax = fig.subplots()
    handles = draw_categories(ax, x, y, codes, list(VERDICTS), [VERDICT_COLOURS[nm] for nm in VERDICTS],
                              marker_size=12)
    ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=3, fontsize=7, frameon=False,
              borderaxespad=0.2, handlelength=1.2, columnspacing=1.0)
    fig.suptitle(title, fontsize=10, y=1 - 0.12 / 5.0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    return save_fixed(fig, path)
