"""Step-wise controllers: the laws as a fast function of one state, and a sampled-data stepper.

:func:`numeric_controller` (``Controller.numeric()``) gives ``(q, p, xi) -> (u, xi_dot)`` for
one state, compiled from the C of :mod:`idapbc.native.codegen` (or a flat Python function of
scalar ``math`` calls where no C compiler exists).  :class:`DiscreteController`
(``Controller.discrete(dt)``) runs the controller the way a digital controller does: at
each sample it reads (q, qdot), forms p = M(q) qdot with the model's M, holds
u = alpha(q, p, xi) over the period (zero-order hold) and integrates xi' = beta(q, p, xi)
over the period with (q, p) held at the sample (RK4 substeps).
"""

from __future__ import annotations

import ctypes
import threading
import weakref

import numpy as np

from idapbc.control.compiled_law import c_source, law_code, python_source
from idapbc.errors import SimulationInputError
from idapbc.native.codegen import CodegenError, c_compiler, compile_extension, compile_shared

_lock = threading.Lock()
_cache: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_BACKENDS = ("auto", "c", "python")


class NumericController:
    """``u, xi_dot = f(q, p, xi)`` for one state (1-D arrays in, new 1-D arrays out).

    ``u`` has shape (m,), ``xi_dot`` shape (n_states,); ``xi`` may be omitted for static
    feedback.  :meth:`momentum` gives ``p = M(q) qdot`` with the model's M.  ``binding`` says
    how the C is called (``extension`` or ``ctypes``); the ctypes binding reuses internal
    buffers, so use one instance per thread there.
    """

    def __init__(self, controller, backend: str = "auto"):
        if backend not in _BACKENDS:
            raise SimulationInputError(f"backend must be one of {', '.join(_BACKENDS)}, got {backend!r}")
        code = law_code(controller)
        self.n, self.m, self.k = code.n, code.m, code.k
        self.controller_key = controller.key
        if backend == "auto":
            backend = "c" if c_compiler() is not None else "python"
        self.backend = backend
        if backend == "c":
            h, c = c_source(code)
            self._source = (h, c)
            try:  # a CPython extension: no ctypes marshalling, ~1 us per call
                mod = compile_extension(h, c)
                mod.set_error(SimulationInputError)
                self.library, self.binding = mod.__file__, "extension"
                self._control, self._momentum = mod.control, mod.momentum
            except CodegenError:  # no Python headers: the same C through ctypes
                self.library, self.binding = compile_shared(h, c), "ctypes"
                self._bind_c(self.library)
        else:
            self.library, self.binding = None, "python"
            ns: dict = {}
            exec(compile(python_source(code), f"<idapbc {controller.key} laws>", "exec"), ns)  # generated code
            self._bind_python(ns["control"], ns["momentum"])

    def _check(self, name, arr, size):
        if len(arr) != size:
            raise SimulationInputError(f"{name} must have {size} entries, got {len(arr)}")

    def _bind_c(self, path):
        lib = ctypes.CDLL(path)
        ctrl, mom = lib.idapbc_control, lib.idapbc_momentum
        ctrl.restype = mom.restype = None
        ctrl.argtypes = [ctypes.c_void_p] * 5
        mom.argtypes = [ctypes.c_void_p] * 3
        n, m, k = self.n, self.m, self.k
        # Exact-size buffers (C reads them); a controller without states gets a dummy xi.
        qb, pb, ub, vb, mb = (np.zeros(s) for s in (n, n, m, n, n))
        xb, xdb = np.zeros(max(k, 1)), np.zeros(max(k, 1))
        self._keep = (lib, qb, pb, xb, ub, xdb, vb, mb)
        aq, ap, ax, au, axd, av, am = (ctypes.c_void_p(b.ctypes.data) for b in (qb, pb, xb, ub, xdb, vb, mb))
        check = self._check
        empty = np.zeros(0)
        empty.flags.writeable = False

        if k:
            def control(q, p, xi=()):
                if len(q) != n or len(p) != n or len(xi) != k:
                    check("q", q, n), check("p", p, n), check("xi", xi, k)
                qb[:] = q
                pb[:] = p
                xb[:] = xi
                ctrl(aq, ap, ax, au, axd)
                return ub.copy(), xdb.copy()
        else:
            def control(q, p, xi=()):
                if len(q) != n or len(p) != n or len(xi):
                    check("q", q, n), check("p", p, n), check("xi", xi, k)
                qb[:] = q
                pb[:] = p
                ctrl(aq, ap, ax, au, axd)
                return ub.copy(), empty

        def momentum(q, qdot):
            if len(q) != n or len(qdot) != n:
                check("q", q, n), check("qdot", qdot, n)
            qb[:] = q
            vb[:] = qdot
            mom(aq, av, am)
            return mb.copy()

        self._control, self._momentum = control, momentum

    def _bind_python(self, fn, mom):
        n, k = self.n, self.k
        check = self._check
        empty = np.zeros(0)

        def control(q, p, xi=()):
            if len(q) != n or len(p) != n or len(xi) != k:
                check("q", q, n), check("p", p, n), check("xi", xi, k)
            u, xd = fn([float(v) for v in q], [float(v) for v in p], [float(v) for v in xi])
            return np.array(u), (np.array(xd) if k else empty.copy())

        def momentum(q, qdot):
            if len(q) != n or len(qdot) != n:
                check("q", q, n), check("qdot", qdot, n)
            return np.array(mom([float(v) for v in q], [float(v) for v in qdot]))

        self._control, self._momentum = control, momentum

    def __call__(self, q, p, xi=()):
        return self._control(q, p, xi)

    def bind_ctypes(self) -> None:
        """Call the same generated C through ctypes instead of the extension (for benchmarks)."""
        if self.backend != "c":
            raise CodegenError("only the C backend has a ctypes binding")
        self.library, self.binding = compile_shared(*self._source), "ctypes"
        self._bind_c(self.library)

    def momentum(self, q, qdot) -> np.ndarray:
        """``p = M(q) qdot`` with the model's M at the values the controller believes."""
        return self._momentum(q, qdot)

    def __repr__(self):
        return f"NumericController({self.controller_key}, backend={self.backend!r}, binding={self.binding!r})"


def numeric_controller(controller, backend: str = "auto") -> NumericController:
    """The (cached) :class:`NumericController` of ``controller``."""
    with _lock:
        per = _cache.get(controller)
        hit = per.get(backend) if per else None
    if hit is not None:
        return hit
    try:
        out = NumericController(controller, backend)
    except CodegenError:
        if backend != "auto":
            raise
        out = NumericController(controller, "python")
    with _lock:
        _cache.setdefault(controller, {})[backend] = out
    return out


class DiscreteController:
    """Sampled-data (zero-order hold) form of a controller with period ``dt``.

    ``step(q, qdot)`` reads the measured state, converts it to ``p = M(q) qdot``,
    computes ``u = alpha(q, p, xi)``, which the caller holds over the period, and advances
    the controller state ``xi`` over one period by ``substeps`` RK4 steps (default one) of
    ``xi' = beta(q, p, xi)`` with (q, p) held at the sample.  ``step_momentum(q, p)`` does
    the same from a measured momentum.  ``reset(xi0)`` restarts; ``xi`` is the state now,
    ``u`` the input held now, ``t`` the time of the next sample.
    """

    def __init__(self, controller, dt: float, *, xi0=None, substeps: int = 1, backend: str = "auto"):
        try:
            dt = float(dt)
        except (TypeError, ValueError):
            raise SimulationInputError(f"dt must be a number, got {dt!r}") from None
        if not np.isfinite(dt) or dt <= 0:
            raise SimulationInputError(f"dt must be a finite period > 0, got {dt}")
        if not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise SimulationInputError(f"substeps must be an integer >= 1, got {substeps!r}")
        self.controller = controller
        self.dt = dt
        self.substeps = int(substeps)
        self.law = numeric_controller(controller, backend)
        self._default_xi0 = np.asarray(controller.default_xi0(), dtype=float)
        self.reset(xi0)

    def reset(self, xi0=None) -> None:
        """Restart at ``xi0`` (default: the controller's ``default_xi0()``) and t = 0."""
        xi = self._default_xi0 if xi0 is None else np.asarray(xi0, dtype=float).ravel()
        if xi.size != self.law.k or not np.all(np.isfinite(xi)):
            raise SimulationInputError(f"xi0 must be {self.law.k} finite numbers, got {xi0!r}")
        self._xi = xi.copy()
        self.u = np.zeros(self.law.m)
        self.t = 0.0
        self.samples = 0

    @property
    def xi(self) -> np.ndarray:
        return self._xi.copy()

    def step(self, q, qdot) -> np.ndarray:
        """Input to hold over the next period, from the measured (q, qdot)."""
        q = np.asarray(q, dtype=float).ravel()
        return self.step_momentum(q, self.law.momentum(q, np.asarray(qdot, dtype=float).ravel()))

    def step_momentum(self, q, p) -> np.ndarray:
        """As :meth:`step`, from a measured momentum p."""
        law = self.law
        q = np.asarray(q, dtype=float).ravel()
        p = np.asarray(p, dtype=float).ravel()
        u, xd = law(q, p, self._xi)
        if law.k:
            h = self.dt / self.substeps
            xi = self._xi
            for i in range(self.substeps):
                k1 = xd if i == 0 else law(q, p, xi)[1]
                k2 = law(q, p, xi + 0.5 * h * k1)[1]
                k3 = law(q, p, xi + 0.5 * h * k2)[1]
                k4 = law(q, p, xi + h * k3)[1]
                xi = xi + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            self._xi = xi
        self.u = u
        self.t += self.dt
        self.samples += 1
        return u.copy()

    def __repr__(self):
        return f"DiscreteController({self.controller.key}, dt={self.dt:g}, xi={self._xi.tolist()})"
