"""The C engine: the closed loop printed as C, integrated by a C Runge-Kutta loop (no JAX).

Why: a warm ``idapbc simulate`` or ``sweep`` through JAX pays the JAX import and tracing
(seconds) for milliseconds of integration (benchmarks/README.md).  This engine
prints the *same* SymPy expressions the JAX engine integrates (:func:`idapbc.control.compile.
closed_loop_expressions`: the plant field of eq. 12 with the control law substituted, plus
the update law; the plant energy H of eq. 2; the controller's storage Hd of eq. 4 or H_z;
for the certificate monitor dH/dt = grad H . f, the claimed dissipation -grad H^T R grad H
and R of the claimed PCH form) with ``sympy.cse`` + ``sympy.ccode``, the plant parameters
that do not vary folded in as constants, appends the integrator ``_c/erk.c`` (Tsit5 or
Dopri5 with diffrax's step control: same steps, agreement to rounding), compiles it with the
system C compiler (``-O3``, ``-fopenmp`` when it works) and calls it through ctypes.

SIMD across lanes: where the CPU has AVX-512 (or AVX2) and glibc's libmvec has the field's
functions, the library also holds ``_c/erk_simd.c``, the same algorithm on W = 8 (4) trajectories
per work item with a generated vector field ``rhs_v`` (libmvec's sin, cos, pow...), bit-identical
whatever a trajectory's lane, thread or batch, and equal to the scalar engine to the tolerance
(libmvec's last bits); :attr:`CLoop.engine_label` (``c`` or ``c-simdW``) is what runs,
``IDAPBC_C_SIMD=0`` forces the scalar integrator (:func:`simd_choice`).

The shared library lives in the artefact cache (``$IDAPBC_CACHE_DIR/artefacts/clib-KEY.so``),
KEY a SHA-256 of the generated source, the compiler and its flags; a checksummed cache entry
holds the library's SHA-256, so a damaged or foreign file is rebuilt, never loaded.

:func:`cli_plan` serves the warm CLI: everything a ``simulate`` prints besides the
integration (names, the realised scenario, the outcome's equilibrium and linearisation, the
monitor's claim) is stored with the generated source, keyed by the scenario, so a warm run
imports neither JAX nor SymPy.

Scope: continuous-time closed loops (classical and adaptive controllers) with the tsit5 or
dopri5 solver; sampled-data, measurement noise, estimators and the MuJoCo plant are refused
with a one-line error (:class:`CEngineUnsupported`).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from idapbc.core._memo import Memo
from idapbc.errors import CEngineUnavailable, CEngineUnsupported, IDAPBCError, SimulationInputError  # noqa: F401
from idapbc.native.toolchain import _SIMD_TARGETS, _cpu_flags, _libmvec, available, compiler_problem, load_library
from idapbc.sim.c_source import _VEC2, ABI, loop_source

#: Solvers the C loop implements (the others need ``engine='jax'``).
C_SOLVERS = ("tsit5", "dopri5")
_SUPPORTS = ("--engine c supports continuous-time tsit5/dopri5 runs of the registered controllers "
             "(no sample period, noise, estimator or MuJoCo plant)")


# --------------------------------------------------------------------------- the compiled loop

@dataclass
class CLoop:
    """A closed loop as generated C (picklable: no SymPy objects).

    ``dim`` states ``(q, p, xi)``; ``varying`` plant parameters are per-trajectory arguments,
    the others are folded into ``source``.  ``npost = m + 2`` outputs (u, H, Hd) and
    ``nmon = 2 + dz^2`` monitor outputs (dH/dt, claimed dissipation, R row-major).
    """

    source: str
    dim: int
    n: int
    m: int
    k: int
    varying: tuple
    dz: int
    solver: str
    ntheta: int = 0
    key: str = ""
    simd_tail: str = ""  # the lane-vectorised integrator (appended for a vector target), or ""
    simd_reason: str = ""  # why there is no simd_tail
    _lib: Any = field(default=None, repr=False, compare=False)
    _lanes: int = field(default=0, repr=False, compare=False)  # W of the loaded library; 0: scalar
    _note: str = field(default="", repr=False, compare=False)  # why the scalar library was chosen
    _want: Any = field(default=None, repr=False, compare=False)  # a variant asked for (use())

    @property
    def npost(self) -> int:
        return self.m + 2 + self.ntheta

    @property
    def nmon(self) -> int:
        return 2 + self.dz * self.dz

    def __getstate__(self):
        d = dict(self.__dict__)
        d.update(_lib=None, _lanes=0, _note="", _want=None)  # resolved again where it is loaded
        return d

    def library(self):
        """The compiled library: the lane-vectorised one where this machine, its compiler and
        libmvec allow it (:func:`simd_choice`), else the scalar one."""
        if self._lib is None:
            self._lib, self._lanes, self._note = _load_variant(self)
        return self._lib

    @property
    def lanes(self) -> int:
        """W, the lanes per work item of the library in use (0: the scalar integrator)."""
        self.library()
        return self._lanes

    @property
    def engine_label(self) -> str:
        """``c`` (scalar integrator) or ``c-simdW``: recorded in the simulate JSON and the sweep
        manifest (part of a sweep's digest: a resume never mixes the two)."""
        return f"c-simd{self.lanes}" if self.lanes else "c"

    @property
    def simd_note(self) -> str:
        """Why the scalar integrator runs ('' when the SIMD one does)."""
        self.library()
        return self._note

    def use(self, label: str) -> None:
        """Run the variant ``label`` (``c`` or ``c-simdW``, e.g. a sweep's recorded engine); raises
        :class:`CEngineUnavailable` when this machine cannot."""
        want = 0 if label == "c" else int(label[len("c-simd"):]) if label.startswith("c-simd") else None
        if want is None:
            raise CEngineUnavailable(f"unknown C engine variant {label!r} (expected 'c' or 'c-simdW')")
        if self._lib is not None and self._lanes == want:
            return
        self._lib, self._want = None, want
        if self.lanes != want:
            raise CEngineUnavailable(f"this machine cannot run the C engine variant {label!r} ({self._note}); "
                                     "the results would mix two engines")

    # ------------------------------------------------------------------ calls

    def run(self, y0s, prm, t0: float, t1: float, opts, threads: int = 0) -> dict:
        """Integrate ``N`` trajectories; returns ``ys (N, S, dim)`` (inf after a failure, as
        diffrax), ``y_end``, ``t_end``, ``steps``, ``code`` (raw), ``rhs_end``.  With a SIMD library
        (:attr:`lanes` > 0) every call, a single trajectory included, runs the lane integrator, so
        a trajectory's values never depend on the batch it is in."""
        lib = self.library()
        y0s = np.ascontiguousarray(y0s, dtype=np.float64).reshape(-1, self.dim)
        N = y0s.shape[0]
        prm = np.ascontiguousarray(prm, dtype=np.float64).reshape(N, len(self.varying)) if self.varying \
            else np.zeros((N, 1))
        S = int(opts.samples)
        ys = np.empty((N, S, self.dim))
        fin = np.empty((N, self.dim + 3))
        fend = np.empty((N, self.dim))
        fn = lib.idapbc_run_simd if self._lanes else lib.idapbc_run
        fn(N, _ptr(y0s), _ptr(prm), float(t0), float(t1), S, float(opts.rtol), float(opts.atol),
                       int(opts.max_steps), float(opts.divergence), float(opts.dt0), int(threads), _ptr(ys),
                       _ptr(fin), _ptr(fend))
        return {"ys": ys, "y_end": fin[:, :self.dim], "t_end": fin[:, self.dim], "steps": fin[:, self.dim + 1],
                "code": fin[:, self.dim + 2].astype(np.int64), "rhs_end": fend}

    def _rows(self, name: str, width: int, ys, prm) -> np.ndarray:
        ys = np.asarray(ys, dtype=np.float64)
        lead = ys.shape[:-1]
        flat = np.ascontiguousarray(ys.reshape(-1, self.dim))
        R = flat.shape[0]
        if self.varying:
            P = np.ascontiguousarray(prm, dtype=np.float64).reshape(-1, len(self.varying))
            per = max(1, R // P.shape[0])
        else:
            P, per = np.zeros((1, 1)), max(R, 1)
        out = np.empty((R, width))
        lib = self.library()
        if self._lanes and name in ("idapbc_post", "idapbc_mon"):  # the lanes' outputs (libmvec), as the run's
            name += "_v"
        getattr(lib, name)(R, per, _ptr(flat), _ptr(P), _ptr(out))
        return out.reshape(*lead, width)

    def post(self, ys, prm=None) -> np.ndarray:
        """``(..., npost)``: u, H, Hd, theta at the states ``ys (..., dim)`` (NaN rows where not finite).
        With varying parameters ``prm`` is ``(B, P)`` for ``ys (B, ..., dim)``.  With a SIMD library
        W rows at a time through the vector functions (each row's values independent of the others)."""
        return self._rows("idapbc_post", self.npost, ys, prm)

    def monitor(self, ys, prm=None) -> np.ndarray:
        """``(..., 2 + dz^2)``: measured dH/dt, claimed dissipation, R (row-major)."""
        return self._rows("idapbc_mon", self.nmon, ys, prm)

    def rhs(self, ys, prm=None) -> np.ndarray:
        return self._rows("idapbc_rhs", self.dim, ys, prm)

    def rhs_lanes(self, ys, prm=None) -> np.ndarray:
        """The field as the SIMD integrator evaluates it (``rhs_v``, libmvec; serial); needs
        :attr:`lanes` > 0.  Non-finite rows are not masked."""
        if not self.lanes:
            raise CEngineUnavailable(f"the scalar C engine runs here ({self.simd_note})")
        return self._rows("idapbc_rhs_lanes", self.dim, ys, prm)

    def error_norm(self, ys, q_e, angles) -> np.ndarray:
        """:func:`idapbc.sim.metrics.error_norm` of the coordinates of ``ys (..., dim)``, shape ``(...)``:
        the same values (bit-identical), computed in C across rows in parallel."""
        if self.n > 4:  # the C sum's order is checked against NumPy's reduction up to n = 4
            from idapbc.sim.metrics import error_norm

            return error_norm(np.asarray(ys, dtype=float)[..., :self.n], q_e, angles)
        ys = np.ascontiguousarray(ys, dtype=np.float64)
        lead = ys.shape[:-1]
        flat = ys.reshape(-1, ys.shape[-1])
        qe = np.ascontiguousarray(q_e, dtype=np.float64).reshape(self.n)
        ang = np.ascontiguousarray(np.asarray(angles, dtype=bool), dtype=np.float64).reshape(self.n)
        out = np.empty(flat.shape[0])
        self.library().idapbc_qerr(flat.shape[0], flat.shape[1], self.n, _ptr(flat), _ptr(qe), _ptr(ang), _ptr(out))
        return out.reshape(lead)

    def vd(self, q) -> tuple[float, np.ndarray, np.ndarray]:
        """The design's Vd(q), grad Vd (n,) and Hessian (n, n) at nominal values (one point)."""
        q = np.ascontiguousarray(q, dtype=np.float64).reshape(self.n)
        out = np.empty(1 + self.n + self.n * self.n)
        self.library().idapbc_vd(1, _ptr(q), _ptr(out))
        return float(out[0]), out[1:1 + self.n].copy(), out[1 + self.n:].reshape(self.n, self.n)


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


# --------------------------------------------------------------------------- code generation

def supported(controller=None, *, solver: str = "tsit5", sample_period=None, noise=None) -> str | None:
    """None when the C engine can run this; otherwise the one-line reason."""
    if solver not in C_SOLVERS:
        return f"solver {solver!r}: {_SUPPORTS}; use --engine jax"
    if sample_period is not None or noise:
        return f"sample period / noise: {_SUPPORTS}; use --engine jax"
    if controller is not None and getattr(controller, "estimator", None) is not None:
        return f"estimator: {_SUPPORTS}; use --engine jax"
    return None


# --------------------------------------------------------------------------- compilation and loading


def _declare(lib) -> Any:
    D, L, Int, P = ctypes.c_double, ctypes.c_long, ctypes.c_int, ctypes.POINTER(ctypes.c_double)
    lib.idapbc_run.argtypes = [L, P, P, D, D, Int, D, D, L, D, D, Int, P, P, P]
    lib.idapbc_run.restype = None
    if hasattr(lib, "idapbc_run_simd"):
        lib.idapbc_run_simd.argtypes = lib.idapbc_run.argtypes
        lib.idapbc_run_simd.restype = None
        for name in ("idapbc_rhs_lanes", "idapbc_post_v", "idapbc_mon_v"):
            getattr(lib, name).argtypes = [L, L, P, P, P]
            getattr(lib, name).restype = None
    for name in ("idapbc_post", "idapbc_mon", "idapbc_rhs"):
        getattr(lib, name).argtypes = [L, L, P, P, P]
        getattr(lib, name).restype = None
    lib.idapbc_qerr.argtypes = [L, L, Int, P, P, P, P]
    lib.idapbc_qerr.restype = None
    lib.idapbc_vd.argtypes = [L, P, P]
    lib.idapbc_vd.restype = None
    if lib.idapbc_abi() != ABI:
        raise CEngineUnavailable("the cached C library has another ABI; it will be rebuilt")
    return lib


def simd_choice(tail: str, want=None) -> tuple[int, tuple, str]:
    """``(W, ISA flags, "")`` of the SIMD build for this machine, or ``(0, (), reason)``.

    ``IDAPBC_C_SIMD``: ``0`` forces the scalar integrator, ``4`` / ``8`` a width; unset (or
    anything else), the widest the CPU has (AVX-512F: 8 lanes, AVX2 + FMA: 4).  ``want`` (a
    width, 0 for scalar) overrides the variable.  Needs libmvec with every vector function the
    field calls (``tail``'s declarations)."""
    import re

    env = os.environ.get("IDAPBC_C_SIMD", "").strip()
    width = want if want is not None else 0 if env == "0" else int(env) if env in ("4", "8") else None
    if width == 0:
        return 0, (), "IDAPBC_C_SIMD=0" if want is None else "the scalar variant was asked for"
    if width not in (None, *_SIMD_TARGETS):
        return 0, (), f"no {width}-lane SIMD build (4 or 8 lanes)"
    if not tail:
        return 0, (), "no SIMD form of this closed loop"
    feats = _cpu_flags()
    if feats is None:
        return 0, (), "the CPU's features are unknown (no /proc/cpuinfo)"
    widths = [width] if width else [8, 4]
    for w in widths:
        flags, needs, symbol = _SIMD_TARGETS[w]
        if not set(needs) <= feats:
            continue
        mvec = _libmvec()
        if mvec is None:
            return 0, (), "no libmvec (glibc's vector math library)"
        missing = [name for name in re.findall(r'__asm__\("(\w+)"\)', tail)
                   if not hasattr(mvec, symbol.format("vv" if name in _VEC2 else "v", name))]
        if missing:
            return 0, (), f"libmvec lacks the {w}-lane form of {', '.join(missing)}"
        return w, flags, ""
    return 0, (), f"the CPU has no {'AVX-512F/VL/DQ' if widths == [8] else 'AVX2 + FMA'}"


def generate(plant, controller, solver: str = "tsit5", varying=()) -> CLoop:
    """The closed loop of ``controller`` on ``plant`` printed as C (:func:`idapbc.sim.c_source.loop_source`;
    plant values folded in, except ``varying``), as a :class:`CLoop` (not compiled yet)."""
    reason = supported(controller, solver=solver)
    if reason:
        raise CEngineUnsupported(reason)
    src = loop_source(plant, controller, solver, varying)
    loop = CLoop(src["source"], src["dim"], plant.system.n, plant.system.m, controller.n_states, src["varying"],
                 src["dz"], solver, src["ntheta"], simd_tail=src["simd_tail"], simd_reason=src["simd_reason"])
    loop.key = hashlib.sha256(src["source"].encode()).hexdigest()[:24]
    return loop


def _load_variant(loop: CLoop) -> tuple[Any, int, str]:
    """``(library, W, note)``: the SIMD library when :func:`simd_choice` allows it and it builds,
    else the scalar one (``note`` says why)."""
    w, flags, note = simd_choice(loop.simd_tail or "", loop._want)
    if not loop.simd_tail and loop.simd_reason:
        note = loop.simd_reason
    if w and loop.simd_tail:
        try:
            return load_library(f"{loop.source}\n#define W {w}\n{loop.simd_tail}", flags, _declare), w, ""
        except (CEngineUnavailable, OSError) as exc:  # e.g. an old compiler or a libmvec without a symbol
            note = f"the SIMD build failed ({exc})"
    return load_library(loop.source, (), _declare), 0, note


# --------------------------------------------------------------------------- in-process API

_loops = Memo()


def c_loop(plant, controller, solver: str = "tsit5", varying=(), variant: str | None = None) -> CLoop:
    """The :class:`CLoop` of ``controller`` on ``plant`` (memoised per controller and plant values);
    ``variant``: ``c`` or ``c-simdW`` (default: the widest this machine runs, :func:`simd_choice`)."""
    key = (plant.system.name, tuple(plant.values), plant.u_max, solver, tuple(varying), variant)

    def build():
        loop = generate(plant, controller, solver, varying)
        if variant is not None:
            loop.use(variant)
        loop.library()  # compile now: errors surface here
        return loop

    return _loops.get(controller, key, build)


def solution_from(loop: CLoop, out: dict, opts, meta: dict):
    """A :class:`idapbc.Solution` from one trajectory of :meth:`CLoop.run` (masking as the JAX engine)."""
    from idapbc.sim.results import Status, decode, worst_component
    from idapbc.sim.solution import Solution

    ys = out["ys"][0]
    finite = np.all(np.isfinite(ys), axis=1)
    safe = np.where(finite[:, None], ys, 0.0)
    po = loop.post(safe)
    nan = np.nan
    y = np.where(finite[:, None], ys, nan)
    u = np.where(finite[:, None], po[:, :loop.m], nan)
    H = np.where(finite, po[:, loop.m], nan)
    Hd = np.where(finite, po[:, loop.m + 1], nan)
    y_end = out["y_end"][0]
    status = Status(int(decode(int(out["code"][0]), y_end, out["rhs_end"][0])))
    worst = "" if status is Status.SUCCESS else worst_component(y_end, meta["state_names_full"])
    t_final = float(out["t_end"][0])
    t = np.linspace(meta["t0"], meta["t1"], opts.samples)
    return Solution(t=t, y=y, u=u.reshape(y.shape[0], -1), H=H, Hd=Hd, status=status,
                    message=status.advice(t_final, opts, worst), t_final=t_final, steps=int(out["steps"][0]),
                    coordinate_names=meta["coordinate_names"], momentum_names=meta["momentum_names"],
                    state_names=meta["state_names"], system=meta["system"], controller=meta["controller"],
                    options=opts, plant_values=meta["plant_values"], u_max=meta["u_max"], engine=loop.engine_label,
                    storage_name=meta["storage_name"])


def batch_arrays(loop: CLoop, out: dict, prm) -> dict:
    """y, u, H, Hd (NaN after a failure, as the JAX engines), Status codes and theta of a batch run."""
    from idapbc.sim.results import decode

    ys = out["ys"]
    m = loop.m
    codes = decode(out["code"], out["y_end"], out["rhs_end"])
    # the common case, no masking copies: a finite sum means every sample is finite (one cheap pass)
    with np.errstate(over="ignore", invalid="ignore"):
        total = np.sum(ys)
    if np.isfinite(total) or np.all(np.isfinite(ys)):
        po = loop.post(ys, prm)
        return {"y": ys, "u": po[..., :m], "H": po[..., m], "Hd": po[..., m + 1], "codes": codes,
                "theta": po[:, 0, m + 2:].copy()}
    finite = np.all(np.isfinite(ys), axis=-1)
    po = loop.post(np.where(finite[..., None], ys, 0.0), prm)
    mask = finite[..., None]
    return {"y": np.where(mask, ys, np.nan), "u": np.where(mask, po[..., :m], np.nan),
            "H": np.where(finite, po[..., m], np.nan), "Hd": np.where(finite, po[..., m + 1], np.nan),
            "codes": codes, "theta": po[:, 0, m + 2:].copy()}


def solution_meta(plant, controller, t0: float, t1: float) -> dict:
    s = plant.system
    return {"coordinate_names": tuple(v.name for v in s.q), "momentum_names": tuple(v.name for v in s.p),
            "state_names": tuple(controller.state_names), "system": s.name, "controller": controller.key,
            "storage_name": controller.storage_name,
            "plant_values": plant.value_dict(), "u_max": plant.u_max, "t0": float(t0), "t1": float(t1),
            "state_names_full": tuple(v.name for v in s.x) + tuple(controller.state_names)}


def simulate_c(plant, controller, start: np.ndarray, t0: float, t1: float, opts):
    """One trajectory with the C engine (``simulate(..., engine='c')`` after its checks)."""
    if not available():
        raise CEngineUnavailable(compiler_problem())
    reason = supported(controller, solver=opts.solver)
    if reason:
        raise CEngineUnsupported(reason)
    loop = c_loop(plant, controller, opts.solver, variant="c")  # one trajectory: lanes would idle (and cost a build)
    out = loop.run(start[None, :], None, t0, t1, opts, threads=1)
    return solution_from(loop, out, opts, solution_meta(plant, controller, t0, t1))


def note_fallback(exc: BaseException) -> None:
    """The one-line note printed when the C engine cannot run and JAX takes over."""
    import sys

    print(f"idapbc: note: C engine unavailable ({exc}); using the JAX engine", file=sys.stderr)
