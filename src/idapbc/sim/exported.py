"""Serialised compiled programs (``jax.export``): a warm ``idapbc simulate`` without tracing.

The JAX engine's ``idapbc simulate`` spends most of a warm run deriving nothing: it loads the
design (SymPy), lambdifies the closed loop, traces the diffrax program and the monitor's
functions, and only then finds the compiled code in JAX's persistent compilation cache.  A
:class:`JaxPlan` holds what the run needs instead, as plain data in the artefact cache
(:mod:`idapbc.core.cache`, kind ``jplan``):

* the simulate program of :func:`idapbc.sim.runner.make_solver` and the monitor's storage,
  dH/dt and theta programs (:func:`idapbc.analysis.monitor._jax_parts`), each exported with
  ``jax.export`` from the very jitted functions the traced path calls, so XLA compiles the same
  StableHLO and the results are bit-identical;
* the monitor's claimed dissipation and R as the NumPy code SymPy generated for them
  (:class:`NumpyCode`), re-checked bit for bit against a fresh lambdification when stored;
* the scenario with every default filled in, the solution's names and values, q_e and the
  certificate's blocks.  A verdict that needs the design (a rest point away from q_e, or the
  linearisation of a run that did not settle) realises the scenario then (SymPy), as the traced
  path does; a classical controller's linearisation (at q_e, whatever the run) is then kept
  beside the plan (kind ``jlin``), so later runs do not need SymPy for it.

A warm run imports JAX but neither SymPy, diffrax nor equinox: it deserialises the programs and
calls them (XLA's executable still comes from JAX's persistent cache).

The entry's key covers the scenario without x0, xi0 and t1 (arguments of the programs), the
solver options and sample count (baked into the program), and the versions of idapbc (with its
source digest), jax, jaxlib, diffrax and equinox, the backend, x64 and ``EQX_ON_ERROR``.  A
damaged entry (checksum), a foreign one (key), one whose stored key parts or argument shapes
differ from this run's, or one whose programs do not deserialise is rebuilt with a warning,
never used.  Runs the plan does not cover (estimators, sampled-data loops, noise, MuJoCo) take
the traced path; ``IDAPBC_NO_EXPORT=1`` (or ``IDAPBC_NO_CACHE=1``) turns the plan off.

In process, :func:`idapbc.sim.runner` uses :func:`solver_program`: the integration program alone
(kind ``jsolve``), keyed by the expressions it is printed from (:func:`loop_digest`).  Nothing is
exported in Equinox's ``raise`` mode (host callbacks; :func:`exportable`).
"""

from __future__ import annotations

import builtins
import hashlib
import json
import os
import types
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from idapbc.core import cache
from idapbc.errors import ExportUnsupported, IDAPBCError  # noqa: F401  (ExportUnsupported re-exported)

#: Bumped when a :class:`JaxPlan`'s layout or meaning changes.
FORMAT = 3


def enabled() -> bool:
    return cache.enabled() and os.environ.get("IDAPBC_NO_EXPORT", "") not in ("1", "true", "yes")


# --------------------------------------------------------------------------- the Solution, from plain data

def solution_meta(plant, controller, loop) -> dict:
    """What :func:`solution_of` needs besides the program's output (names and values only)."""
    s = plant.system
    return {"coordinate_names": tuple(v.name for v in s.q), "momentum_names": tuple(v.name for v in s.p),
            "state_names": tuple(controller.state_names), "system": s.name, "controller": controller.key,
            "storage_name": controller.storage_name,
            "plant_values": plant.value_dict(), "u_max": plant.u_max, "state_names_full": tuple(loop.state_names)}


def inertia_code(plant) -> NumpyCode:
    """M(q) at the plant's parameter values as stored NumPy code of q (a warm plan checks x0 with it)."""
    s = plant.system
    vals = {k: v for k, v in plant.value_dict().items() if k in s.parameter_names}
    return NumpyCode.of([s.q], s.M.subs(s.nominal_subs(vals)))


def check_start_code(code, x0, names) -> None:
    """:func:`idapbc.model.systems.definiteness.check_start` with a plan's stored M(q) code."""
    from idapbc.core._pd import require_definite_start

    n = len(names)
    q0 = np.asarray(x0, dtype=float)[:n][None, :]
    with np.errstate(all="ignore"):
        mats = np.broadcast_to(code(q0), (1, n, n))
    require_definite_start(mats, q0, names)


def solution_of(out: dict, meta: dict, opts):
    """The :class:`idapbc.Solution` of one run of :func:`idapbc.sim.runner.make_solver`'s program
    (``out`` on the host); the traced and the exported path both build it here."""
    from idapbc.sim.results import Status, decode

    y = np.asarray(out["y"], dtype=float)
    y_end = np.asarray(out["y_end"], dtype=float)
    status = Status(int(decode(int(out["code"]), y_end, np.asarray(out["rhs_end"]))))
    return assemble(meta, opts, t=np.asarray(out["t"], dtype=float), y=y,
                    u=np.asarray(out["u"], dtype=float).reshape(y.shape[0], -1), H=np.asarray(out["H"], dtype=float),
                    Hd=np.asarray(out["Hd"], dtype=float), status=status, t_final=float(out["t_end"]),
                    steps=int(out["steps"]), y_end=y_end)


def assemble(meta: dict, opts, *, t, y, u, H, Hd, status, t_final: float, steps: int, y_end, engine: str = "jax"):
    """The :class:`idapbc.Solution` of a run's sampled arrays and end state, with the names and values
    of :func:`solution_meta` and the status's advice (naming the largest component of ``y_end``)."""
    from idapbc.sim.results import Status, worst_component
    from idapbc.sim.solution import Solution

    worst = "" if status is Status.SUCCESS else worst_component(y_end, meta["state_names_full"])
    return Solution(
        t=t, y=y, u=u, H=H, Hd=Hd, status=status, message=status.advice(t_final, opts, worst),
        t_final=t_final, steps=steps, coordinate_names=meta["coordinate_names"],
        momentum_names=meta["momentum_names"], state_names=meta["state_names"], system=meta["system"],
        controller=meta["controller"], options=opts, plant_values=meta["plant_values"], u_max=meta["u_max"],
        storage_name=meta["storage_name"], engine=engine)


# --------------------------------------------------------------------------- stored programs

class NumpyCode:
    """SymPy's generated NumPy code of one expression (:func:`idapbc.core.lambdify.numpy_function`),
    stored as its source and the globals it names, so that calling it needs no SymPy."""

    def __init__(self, source: str, name: str, names: dict, shape: tuple, nonempty: bool, sizes: list):
        self.source, self.name, self.names = source, name, names
        self.shape, self.nonempty, self.sizes = tuple(shape), bool(nonempty), list(sizes)
        self._call: Callable[..., np.ndarray] | None = None

    @classmethod
    def of(cls, args, expr) -> NumpyCode:
        import inspect

        from idapbc.core.lambdify import _lambdify

        fn, shape, nonempty, sizes = _lambdify(args, expr, "numpy")
        try:
            source = inspect.getsource(fn)
        except (OSError, TypeError) as exc:
            raise ExportUnsupported(f"no source for the generated code ({exc})") from None
        names = {}
        for nm in fn.__code__.co_names:
            if nm in fn.__globals__:
                names[nm] = _describe(fn.__globals__[nm])
            elif not hasattr(builtins, nm):
                raise ExportUnsupported(f"generated code names an unknown global {nm!r}")
        return cls(source, fn.__name__, names, shape, nonempty, sizes)

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "_call"}

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._call = None

    def __call__(self, *arrays) -> np.ndarray:
        if self._call is None:
            from idapbc.core._npcall import numpy_call

            ns: dict = {"__builtins__": builtins}
            ns.update({nm: _resolve(desc) for nm, desc in self.names.items()})
            exec(compile(self.source, f"<idapbc generated {self.name}>", "exec"), ns)  # noqa: S102 - our cached code
            self._call = numpy_call(ns[self.name], self.shape, self.nonempty, self.sizes)
        return self._call(*arrays)


def _describe(value) -> tuple:
    """A picklable, SymPy-free description of a global of generated NumPy code."""
    if isinstance(value, types.ModuleType):
        if value.__name__.split(".")[0] not in ("numpy", "math", "cmath", "builtins"):
            raise ExportUnsupported(f"generated code uses module {value.__name__}")
        return ("module", value.__name__)
    if isinstance(value, (int, float, complex)) and not isinstance(value, bool):
        return ("value", value)
    for mod in (np, __import__("math")):
        name = getattr(value, "__name__", None)
        if name is not None and getattr(mod, name, None) is value:
            return ("attr", mod.__name__, name)
    raise ExportUnsupported(f"generated code uses {value!r}, which cannot be stored")


def _resolve(desc: tuple):
    import importlib

    if desc[0] == "module":
        return importlib.import_module(desc[1])
    if desc[0] == "value":
        return desc[1]
    return getattr(importlib.import_module(desc[1]), desc[2])


@dataclass
class Program:
    """One ``jax.export``-ed program: its serialised bytes and the argument shapes it takes."""

    blob: bytes
    shapes: tuple  # ((shape, dtype name), ...) of the arguments
    lapack: bool  # whether the program calls LAPACK (custom calls jaxlib registers on demand)
    sha256: str  # of ``blob``, checked before it is deserialised
    _exported: Any = field(default=None, repr=False, compare=False)

    @classmethod
    def export(cls, jitted, *examples) -> Program:
        import jax
        from jax import export

        specs = tuple(jax.ShapeDtypeStruct(np.shape(a), np.asarray(a).dtype) for a in examples)
        exp = export.export(jitted)(*specs)
        blob = bytes(exp.serialize())
        return cls(blob, tuple((tuple(s.shape), str(s.dtype)) for s in specs), "lapack" in exp.mlir_module(),
                   hashlib.sha256(blob).hexdigest())

    def __getstate__(self):
        return {"blob": self.blob, "shapes": self.shapes, "lapack": self.lapack, "sha256": self.sha256}

    def __setstate__(self, state):
        self.blob, self.shapes, self.lapack, self.sha256 = state["blob"], state["shapes"], state["lapack"], state["sha256"]
        self._exported = None

    def load(self):
        """Deserialise (once); raises on a damaged program or one for other argument shapes."""
        if self._exported is None:
            from jax import export

            if hashlib.sha256(self.blob).hexdigest() != self.sha256:
                raise ValueError("a serialised program does not match its checksum")
            exp = export.deserialize(bytearray(self.blob))
            got = tuple((tuple(a.shape), str(a.dtype)) for a in exp.in_avals)
            if got != self.shapes:
                raise ValueError(f"program takes {got}, entry says {self.shapes}")
            self._exported = exp
        return self._exported

    def __call__(self, *args):
        for a, (shape, _dtype) in zip(args, self.shapes):
            if np.shape(a) != shape:
                raise ValueError(f"argument of shape {np.shape(a)} for a program of {shape}")
        return self.load().call(*args)


# --------------------------------------------------------------------------- key, build, load

def _normal(obj) -> str:
    return json.dumps(obj, sort_keys=True, default=repr)


def runtime_parts() -> dict:
    """The key parts every stored program depends on besides its own content: the versions of
    jax, jaxlib, diffrax and equinox, the backend, x64 and Equinox's error mode (idapbc's
    version and source digest are added by :func:`idapbc.core.cache.key_of`)."""
    from importlib.metadata import PackageNotFoundError, version

    import jax

    def ver(name: str) -> str:
        try:
            return version(name)
        except PackageNotFoundError:
            return "absent"

    return {"format": FORMAT, "jax": jax.__version__, "jaxlib": ver("jaxlib"), "diffrax": ver("diffrax"),
            "equinox": ver("equinox"), "backend": jax.default_backend(),
            "x64": bool(jax.config.jax_enable_x64),  # type: ignore[attr-defined]
            "eqx_on_error": eqx_on_error()}


def eqx_on_error() -> str:
    """Equinox's error mode in effect (``EQX_ON_ERROR``, read when equinox is imported): it changes
    what equinox puts into a traced program."""
    import sys

    errors = sys.modules.get("equinox._errors")
    return str(getattr(errors, "EQX_ON_ERROR", None) or os.environ.get("EQX_ON_ERROR", "raise"))


def exportable() -> bool:
    """Whether traced programs can be exported: Equinox's ``raise`` and ``breakpoint`` modes add
    host callbacks, which ``jax.export`` cannot serialise (nor JAX's persistent cache store; the
    CLI sets ``EQX_ON_ERROR=nan`` unless you set it)."""
    return eqx_on_error() in ("nan", "off")


# --------------------------------------------------------------------------- simulate() in process

SOLVER_KIND = "jsolve"


def loop_digest(plant, controller) -> str | None:
    """SHA-256 of every expression :func:`idapbc.sim.runner.make_solver`'s program is printed from
    (the closed-loop field, the applied input, H, the storage and theta, with their argument
    symbols) and the SymPy version that prints them; None when they contain dummy symbols, whose
    names differ from process to process."""
    import sympy as sp

    from idapbc.control.compile import _uncertain_in_plant, closed_loop_expressions

    system, model = plant.system, controller.system
    args, exprs = closed_loop_expressions(plant, controller)
    u_num, _ = controller.numeric_laws()
    parts = [args, exprs, list(model.q), list(model.p), list(controller.state_symbols),
             plant.saturate(list(u_num)), list(system.q), list(system.p), list(plant.parameter_symbols), system.H,
             list(controller.uncertain_symbols), controller.numeric_storage(), _uncertain_in_plant(plant, controller)]
    text = sp.srepr(parts)
    if "Dummy(" in text:
        return None
    head = repr((sp.__version__, system.n, system.m, controller.n_states, tuple(plant.parameter_names), plant.u_max))
    return __import__("hashlib").sha256((head + text).encode()).hexdigest()


def solver_program(plant, controller, loop, opts, jitted):
    """``jitted`` (the traced solver of ``loop`` and ``opts``) or, when the artefact cache is on,
    its exported program: loaded when an intact entry exists (no tracing), else exported from
    ``jitted`` and stored.  The results are bit-identical either way (the same StableHLO)."""
    if not enabled() or not exportable():
        return jitted
    try:
        digest = loop_digest(plant, controller)
    except Exception:  # noqa: BLE001 - an expression srepr cannot print: no stored program
        digest = None
    if digest is None:
        return jitted
    dim = 2 * plant.system.n + controller.n_states
    P = len(plant.parameter_names)
    parts = {"loop": digest, "options": repr(opts), "dim": dim, "params": P, **runtime_parts()}
    key = cache.key_of(SOLVER_KIND, parts)
    hit, prog = cache.load(SOLVER_KIND, key)
    if hit:
        try:
            if not isinstance(prog, Program) or prog.shapes != (((dim,), "float64"), ((), "float64"),
                                                                ((), "float64"), ((P,), "float64")):
                raise ValueError("not a program for these shapes")
            prog.load()
            return prog
        except Exception as exc:  # noqa: BLE001 - never trusted: rebuilt
            warnings.warn(f"idapbc cache: ignoring unusable exported program {cache._path(SOLVER_KIND, key)} "
                          f"({exc}); rebuilding it", RuntimeWarning, stacklevel=3)
    try:
        prog = Program.export(jitted, np.zeros(dim), np.float64(0.0), np.float64(1.0), np.zeros(P))
        prog.load()
    except Exception:  # noqa: BLE001 - e.g. host callbacks (EQX_ON_ERROR=raise): the traced program
        return jitted
    cache.store(SOLVER_KIND, key, prog)
    return prog


# --------------------------------------------------------------------------- the warm run


