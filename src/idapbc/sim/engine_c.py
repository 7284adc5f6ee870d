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
import subprocess
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from idapbc.core import _ctext, cache
from idapbc.core._memo import Memo
from idapbc.errors import CEngineUnavailable, CEngineUnsupported, IDAPBCError, SimulationInputError  # noqa: F401

#: Solvers the C loop implements (the others need ``engine='jax'``).
C_SOLVERS = ("tsit5", "dopri5")
#: Bumped when the C interface or the generated layout changes (part of every key).
ABI = 4
_FLAGS = ("-std=c99", "-O3", "-fPIC", "-shared")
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


def _tableau_header(solver: str) -> list[str]:
    """The tableau and dense-output weights (:mod:`idapbc.sim._butcher`, as the lane engine uses them)."""
    from idapbc.sim._butcher import tableau

    tab = tableau(solver)
    lines = [f"#define TSIT5 {1 if solver == 'tsit5' else 0}"]
    rows = ", ".join("{" + ", ".join(_num(v) for v in row) + "}" for row in tab.a)
    lines.append(f"static const double A[6][7] = {{{rows}}};")
    lines.append("static const double E[7] = {" + ", ".join(_num(v) for v in tab.b_error) + "};")
    cmid = tab.c_mid if tab.c_mid is not None else np.zeros(7)
    lines.append("static const double CMID[7] = {" + ", ".join(_num(v) for v in cmid) + "};")

    def terms(coefs) -> str:  # the non-zero terms in stage order: the sums the loops over A, E, CMID form
        out = [f"{_num(c)} * k[{j}][i]" for j, c in enumerate(coefs) if c != 0.0]
        return " + ".join(out) if out else "0.0"

    lines += [f"#define STAGE_SUM_{r}(i) ({terms(row)})" for r, row in enumerate(tab.a)]
    lines.append(f"#define ERR_SUM(i) ({terms(tab.b_error)})")
    lines.append(f"#define MID_SUM(i) ({terms(cmid)})")
    return lines


#: libmvec's vector functions (glibc >= 2.35 has each in its AVX2 and AVX-512 forms): the
#: names sympy.ccode prints that rhs_v calls through their ``_ZGV...`` clones.
_VEC1 = ("sin", "cos", "tan", "exp", "log", "exp2", "exp10", "log2", "log10", "log1p", "expm1", "sinh", "cosh",
         "tanh", "asin", "acos", "atan", "asinh", "acosh", "atanh", "cbrt", "erf", "erfc")
_VEC2 = ("pow", "atan2", "hypot")
#: Functions the vectoriser turns into instructions (no call): fine in the lane loop.
_INLINE = ("sqrt", "fabs", "fmin", "fmax", "copysign", "floor", "ceil", "trunc")


def _simd_tail(solver: str, reps, reduced, outputs=None) -> tuple[str, str]:
    """``(tail, "")``: the lane-indexed stage sums, the vector function declarations, ``rhs_v``
    (the cse'd field in a ``#pragma omp simd`` loop over the W lanes) and ``_c/erk_simd.c``; or
    ``("", reason)`` when the field calls a function without a libmvec vector form.
    ``outputs``: ``{"post": (reps, reduced), "mon": ...}``, printed as ``post_v`` / ``mon_v`` for
    the row functions ``idapbc_post_v`` / ``idapbc_mon_v`` (scalar rows where one cannot be)."""
    import re

    from sympy.printing.c import C99CodePrinter

    from idapbc.sim._butcher import tableau

    class Printer(C99CodePrinter):
        def _print_Pow(self, expr):  # x**2 as x*x, as GCC folds the scalar pow(x, 2) (a call here)
            if expr.exp == 2:
                b = self.parenthesize(expr.base, 60)
                return f"({b} * {b})"
            return super()._print_Pow(expr)

    pr = Printer()

    def lane(t: str) -> str:
        t = re.sub(r"\by\[(\d+)\]", r"y[\1][l]", t)
        t = re.sub(r"\bprm\[(\d+)\]", r"prm[\1][l]", t)
        t = re.sub(r"\bf(max|min)\s*\(", r"idapbc_v\1(", t)
        return re.sub(r"\b(" + "|".join(_VEC1 + _VEC2) + r")\s*\(", r"idapbc_v_\1(", t)

    def vec_body(fname: str, reps_, reduced_, out: str):
        """(lines, vector functions it calls), or (None, the functions without a vector form)."""
        names = {"y", "prm"} | {str(s_) for s_, _ in reps_}
        texts = [(str(s_), _ctext.check_expression(pr.doprint(e), names)) for s_, e in reps_] \
            + [(None, _ctext.check_expression(pr.doprint(e), names)) for e in reduced_]
        called = {m for _, t in texts for m in re.findall(r"\b([A-Za-z_]\w*)\s*\(", t)}
        other = sorted(called - set(_VEC1 + _VEC2 + _INLINE))
        if other:
            return None, other
        body = [f"static void {fname}(const double (*restrict y)[W], const double (*restrict prm)[W], "
                f"double (*restrict {out})[W]) {{", "    (void)y; (void)prm;", "#pragma omp simd simdlen(W)",
                "    for (int l = 0; l < W; l++) {"]
        i = 0
        for name, t in texts:
            if name is not None:
                body.append(f"        const double {name} = {lane(t)};")
            else:
                body.append(f"        {out}[{i}][l] = {lane(t)};")
                i += 1
        return body + ["    }", "}"], called & set(_VEC1 + _VEC2)

    rhs_lines, used = vec_body("rhs_v", reps, reduced, "f")
    if rhs_lines is None:
        return "", f"the field calls {', '.join(used)}, which libmvec has no vector form of"
    rows = {}
    for name, (r_, red_) in (outputs or {}).items():
        body, fns = vec_body(f"{name}_v", r_, red_, "o")
        if body is not None:
            rows[name] = body
            used = used | fns

    tab = tableau(solver)

    def terms(coefs) -> str:
        out = [f"{_num(c)} * k[{j}][i][l]" for j, c in enumerate(coefs) if c != 0.0]
        return " + ".join(out) if out else "0.0"

    lines = ["/* SIMD across lanes (engine c-simdW): lane-indexed sums, vector functions, rhs_v */",
             "/* C99's fmax / fmin (a NaN argument gives the other; otherwise x86's maxsd / minsd choice)",
             " * without a call, which GCC does not vectorise; flat selects, which it if-converts */",
             "static inline double vmax(double a, double b) {",
             "    double r = a > b ? a : b;", "    r = isnan(b) ? a : r;", "    return isnan(a) ? b : r;", "}",
             "static inline double vmin(double a, double b) {",
             "    double r = a < b ? a : b;", "    r = isnan(b) ? a : r;", "    return isnan(a) ? b : r;", "}",
             "/* rhs_v's fmax / fmin: vector clones, not inlined (GCC does not if-convert a loop that has",
             " * both calls and selects, so the selects must stay out of rhs_v's loop) */"]
    for fn in ("max", "min"):
        lines += ["#pragma omp declare simd notinbranch simdlen(W)",
                  f"__attribute__((noinline)) static double idapbc_v{fn}(double a, double b) {{ return v{fn}(a, b); }}"]
    lines += [f"#define STAGE_SUM_V_{r}(i, l) ({terms(row)})" for r, row in enumerate(tab.a)]
    lines.append(f"#define ERR_SUM_V(i, l) ({terms(tab.b_error)})")
    cmid = tab.c_mid if tab.c_mid is not None else np.zeros(7)
    lines.append(f"#define MID_SUM_V(i, l) ({terms(cmid)})")
    for name in sorted(used):  # the scalar name's vector clones (_ZGVeN8v_sin...), under another C name
        args = "double, double" if name in _VEC2 else "double"
        lines += ["#pragma omp declare simd notinbranch simdlen(W)",
                  f'extern double idapbc_v_{name}({args}) __asm__("{name}");']
    lines += rhs_lines
    for name in ("post", "mon"):
        lines += rows.get(name, [])
        lines.append(f"#define HAVE_{name.upper()}_V {1 if name in rows else 0}")
    with open(os.path.join(os.path.dirname(__file__), "_c", "erk_simd.c")) as fh:
        lines.append(fh.read())
    return "\n".join(lines) + "\n", ""


def _num(v: float) -> str:
    text = repr(float(v))
    return text if any(c in text for c in ".en") else text + ".0"


def _step_header(solver: str) -> list[str]:
    """Step-control constants of a ``diffrax.PIDController`` (they do not depend on the tolerances)."""
    from idapbc.sim._lanes import StepControl, tableau

    ctl = StepControl.of(1e-8, 1e-10)
    exponent = ctl.icoeff / tableau(solver).error_order
    return [f"#define SAFETY {_num(ctl.safety)}", f"#define FACMIN {_num(ctl.factormin)}",
            f"#define FACMAX {_num(ctl.factormax)}", f"#define EXPONENT {_num(exponent)}"]


def expressions(plant, controller, varying=()) -> dict:
    """The SymPy expressions the C code prints, in the plant's state and parameter symbols.

    ``field``: the closed loop (the JAX engine's, :func:`idapbc.control.compile.closed_loop_expressions`);
    ``post``: u (the applied input), H (eq. 2), the storage (Hd, eq. 4, or H_z) at the true theta;
    ``mon``: dH/dt = grad_y storage . field, the claimed dissipation and R (``monitor``'s claim).
    """
    import sympy as sp

    from idapbc.control.compile import _uncertain_in_plant, closed_loop_expressions
    from idapbc.core.symbolic import Matrix

    system = plant.system
    model = controller.system
    args, fexprs = closed_loop_expressions(plant, controller)
    dim = 2 * system.n + controller.n_states
    ystate = args[:dim]
    rename = {ms: ps for ms, ps in zip(tuple(model.q) + tuple(model.p), tuple(system.q) + tuple(system.p))}
    u_num, _ = controller.numeric_laws()
    u = [sp.sympify(e).xreplace(rename) for e in plant.saturate(list(u_num))]
    theta = dict(zip(controller.uncertain_symbols, _uncertain_in_plant(plant, controller)))
    storage = sp.sympify(controller.numeric_storage()).xreplace(rename).xreplace(theta)
    H = sp.sympify(system.H)
    hdot = sp.Add(*[sp.diff(storage, y) * f for y, f in zip(ystate, fexprs)])
    pch = controller.closed_loop()
    sub = controller.subs()
    xmap = dict(zip(pch.x, ystate))
    tmap = {s: theta.get(s, s) for s in pch.theta}
    diss = sp.sympify(pch.dissipation.subs(sub)).xreplace(xmap).xreplace(tmap)
    R = Matrix(pch.R.subs(sub)).xreplace(xmap).xreplace(tmap)
    theta_list = [sp.sympify(theta[s_]) for s_ in controller.uncertain_symbols]
    # Vd with its gradient and Hessian in q at nominal values, as design.critical_points.vd_functions
    # (the outcome's check of a rest point away from q_e)
    from idapbc.core.symbolic import gradient, hessian

    design = controller.design
    vd = sp.sympify(design.numeric(design.Vd))
    qd = list(design.system.q)
    vd_list = [vd] + list(gradient(vd, qd)) + list(hessian(vd, qd))
    return {"vd": vd_list, "vd_q": qd,
            "state": list(ystate), "field": list(fexprs), "post": u + [H, storage] + theta_list,
            "mon": [hdot, diss] + list(R), "dz": int(R.shape[0]), "pch": pch}


def generate(plant, controller, solver: str = "tsit5", varying=()) -> CLoop:
    """The C source of the closed loop of ``controller`` on ``plant`` (plant values folded in,
    except ``varying``), as a :class:`CLoop` (not compiled yet)."""
    import sympy as sp

    from idapbc.native.codegen import _cse

    reason = supported(controller, solver=solver)
    if reason:
        raise CEngineUnsupported(reason)
    names = plant.parameter_names
    unknown = set(varying) - set(names)
    if unknown:
        raise SimulationInputError(f"varying: the plant has no parameter(s) {sorted(unknown)}")
    varying = tuple(v for v in names if v in set(varying))
    ex = expressions(plant, controller, varying)
    dim = len(ex["state"])
    yb, pb = sp.IndexedBase("y", shape=(dim,)), sp.IndexedBase("prm", shape=(max(len(varying), 1),))
    by_name = dict(zip(names, plant.parameter_symbols))
    repl = {s: yb[i] for i, s in enumerate(ex["state"])}
    repl.update({by_name[v]: pb[j] for j, v in enumerate(varying)})
    repl.update({by_name[nm]: sp.Float(float(v)) for nm, v in plant.values if nm not in varying})
    vd_repl = {s: yb[i] for i, s in enumerate(ex["vd_q"])}

    def body(fname: str, exprs, out: str, mapping=None) -> list[str]:
        exprs = [_ctext.numeric_atoms(sp.sympify(e).xreplace(mapping or repl)) for e in exprs]
        free = set().union(*(e.free_symbols for e in exprs)) - {yb, pb} if exprs else set()
        free = {s for s in free if not isinstance(s, sp.Indexed) and s not in (yb.label, pb.label)}
        if free:
            raise CEngineUnavailable(f"the closed loop uses {sorted(map(str, free))}, which have no value")
        reps, reduced = _cse(exprs, "t")
        printed[fname] = (reps, reduced)
        # restrict: the outputs never alias the inputs, so the states need not be reloaded after each store
        lines = [f"static void {fname}(const double *restrict y, const double *restrict prm, double *restrict {out}) {{",
                 "    (void)y; (void)prm;"]
        names = {"y", "prm"} | {str(s) for s, _ in reps}
        lines += [f"    const double {s} = {_ctext.expression(e, names)};" for s, e in reps]
        lines += [f"    {out}[{i}] = {_ctext.expression(e, names)};" for i, e in enumerate(reduced)]
        return lines + ["}"]

    printed: dict = {}

    head = [f"/* idapbc C engine (ABI {ABI}): {_ctext.comment_line(plant.system.name)} / "
            f"{_ctext.comment_line(controller.key)}, solver {_ctext.comment_line(solver)};",
            " * generated from the SymPy closed loop (sympy.cse + sympy.ccode). Do not edit. */",
            f"#define DIM {dim}", f"#define NP {max(len(varying), 1)}", f"#define NPOST {len(ex['post'])}",
            f"#define NMON {2 + ex['dz'] ** 2}", f"#define NQ {len(ex['vd_q'])}", f"#define NVD {len(ex['vd'])}",
            "#include <math.h>", *_ctext.math_constant_lines()]
    head += _tableau_header(solver) + _step_header(solver=solver)
    try:
        code = body("rhs", ex["field"], "f") + body("post", ex["post"], "o") + body("mon", ex["mon"], "o") \
            + body("vdf", ex["vd"], "o", vd_repl)
    except (TypeError, ValueError, NotImplementedError) as exc:  # e.g. a function ccode cannot print
        raise CEngineUnavailable(f"the closed loop cannot be printed as C ({exc})") from None
    with open(os.path.join(os.path.dirname(__file__), "_c", "erk.c")) as fh:
        integrator = fh.read()
    source = "\n".join(head + code) + "\n" + integrator
    rhs_reps, rhs_reduced = printed["rhs"]
    simd_tail, simd_reason = _simd_tail(solver, rhs_reps, rhs_reduced, {k: printed[k] for k in ("post", "mon")})
    loop = CLoop(source, dim, plant.system.n, plant.system.m, controller.n_states, varying, ex["dz"], solver,
                 len(ex["post"]) - plant.system.m - 2, simd_tail=simd_tail, simd_reason=simd_reason)
    loop.key = hashlib.sha256(source.encode()).hexdigest()[:24]
    return loop


# --------------------------------------------------------------------------- compilation and loading

_LIBS: dict[str, Any] = {}
_OPENMP: dict[str, bool] = {}


def compiler() -> str | None:
    """``$CC``, else ``cc``, ``gcc`` or ``clang`` on the PATH; :func:`idapbc.native.codegen.c_compiler`
    calls this (codegen imports SymPy, this module does not)."""
    import shutil

    env = os.environ.get("CC")
    if env:  # the user's choice: used when it is an executable, never silently replaced by another
        return shutil.which(env)
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _openmp_works(cc: str) -> bool:
    if cc not in _OPENMP:
        with tempfile.TemporaryDirectory() as tmp:
            src = os.path.join(tmp, "t.c")
            with open(src, "w") as fh:
                fh.write("#include <omp.h>\nint f(void) { return omp_get_max_threads(); }\n")
            res = subprocess.run([cc, *_FLAGS, "-fopenmp", "-o", os.path.join(tmp, "t.so"), src],
                                 capture_output=True, text=True)
            _OPENMP[cc] = res.returncode == 0
    return _OPENMP[cc]


def library_key(source: str, cc: str, flags) -> str:
    return hashlib.sha256("\0".join((source, cc, *flags, str(ABI))).encode()).hexdigest()


def _private_cache() -> bool:
    """Whether the artefact cache is on and its directory private to this user (libraries are kept
    there only then)."""
    if not cache.enabled():
        return False
    try:
        cache.private_dir(cache.artefact_dir())
    except OSError:
        return False
    return True


#: Prefix of the private temporary build directories (removed once their library is loaded).
_TMP_PREFIX = "idapbc-c-"


def _build_dir() -> str:
    """The artefact cache when private (:func:`_private_cache`), else a fresh private temporary
    directory that :func:`load_library` removes once the library is loaded."""
    return cache.artefact_dir() if _private_cache() else tempfile.mkdtemp(prefix=_TMP_PREFIX)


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


def index_key(source: str, target=()) -> str:
    """The artefact-cache key of the index entry of ``source``'s library built for ``target``
    (the ISA flags of a SIMD build: a cache shared by machines of different CPUs keeps one
    library per target, and a machine only loads a target its CPU has)."""
    text = hashlib.sha256(source.encode()).hexdigest()
    if target:
        text += "\0" + " ".join(target)
    return cache.key_of("clib-index", text)


def load_library(source: str, target=()):
    """The compiled library of ``source`` (from the artefact cache when intact, else built);
    ``target``: extra ISA flags (a SIMD build, :func:`simd_choice`)."""
    hit = _LIBS.get(source)
    if hit is not None:
        return hit
    index = cache.load("clib-index", index_key(source, target))
    if index[0] and isinstance(index[1], dict):  # the warm path: no compiler call at all
        path, digest = index[1].get("path"), index[1].get("sha256")
        try:
            # loaded only when the file is ours, regular, and its digest is the one recorded at build time
            if isinstance(path, str) and isinstance(digest, str) and cache.trusted_file(path, digest):
                lib = _declare(ctypes.CDLL(path))
                _LIBS[source] = lib
                return lib
        except (OSError, CEngineUnavailable):
            pass
    path = build(source, target)
    try:
        lib = _declare(ctypes.CDLL(path))
    finally:
        if os.path.basename(os.path.dirname(path)).startswith(_TMP_PREFIX):  # a temporary build: no file needed
            import shutil

            shutil.rmtree(os.path.dirname(path), ignore_errors=True)
    _LIBS[source] = lib
    return lib


def build(source: str, target=()) -> str:
    """Compile ``source`` into the artefact cache; returns the library's path (records its checksum).
    ``target``: the ISA flags of a SIMD build (linked with libmvec)."""
    cc = compiler()
    if cc is None:
        raise CEngineUnavailable(compiler_problem())
    omp = _openmp_works(cc)
    flags = _FLAGS + (("-fopenmp",) if omp else ())
    libs = ["-lm"]
    if target:
        flags += tuple(target) + (() if omp else ("-fopenmp-simd",))
        libs = ["-lmvec", "-lm"]
    key = library_key(source, cc, flags)
    directory = _build_dir()
    path = os.path.join(directory, f"clib-{key[:32]}.so")
    fd, tmp_src = tempfile.mkstemp(dir=directory, prefix=".tmp-", suffix=".c")
    tmp_lib = tmp_src[:-2] + ".so"
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(source)
        res = subprocess.run([cc, *flags, "-o", tmp_lib, tmp_src, *libs], capture_output=True, text=True)
        if res.returncode != 0:
            raise CEngineUnavailable(f"{cc} failed on the generated closed loop: {res.stderr.strip()[:300]}")
        os.replace(tmp_lib, path)  # a new inode: a process that loaded the old file keeps its copy
    finally:
        for p in (tmp_src, tmp_lib):
            if os.path.exists(p):
                os.unlink(p)
    if _private_cache():
        cache.store("clib-index", index_key(source, target),
                    {"path": path, "sha256": cache.file_sha256(path), "flags": flags, "cc": cc})
    return path


#: ISA flags of the SIMD builds, by lanes W, and the CPU features each needs.  Explicit flags, not
#: -march=native: the library needs exactly these features (checked before loading), and the
#: flags are part of its cache keys.  -fno-math-errno lets sqrt vectorise (no -ffast-math: the
#: NaN/inf handling of the error norm and of the divergence event must stay IEEE).
_SIMD_TARGETS = {8: (("-mavx512f", "-mavx512vl", "-mavx512dq", "-mavx2", "-mfma", "-mprefer-vector-width=512",
                      "-fno-math-errno"), ("avx512f", "avx512vl", "avx512dq", "avx2", "fma"), "_ZGVeN8{}_{}"),
                 4: (("-mavx2", "-mfma", "-fno-math-errno"), ("avx2", "fma"), "_ZGVdN4{}_{}")}
_CPU: dict = {}


def _cpu_flags() -> frozenset | None:
    """This CPU's feature flags (Linux /proc/cpuinfo), or None where unknown."""
    if "flags" not in _CPU:
        flags = None
        try:
            with open("/proc/cpuinfo") as fh:
                for line in fh:
                    if line.startswith("flags"):
                        flags = frozenset(line.split(":", 1)[1].split())
                        break
        except OSError:
            pass
        _CPU["flags"] = flags
    return _CPU["flags"]


def _libmvec():
    if "mvec" not in _CPU:
        try:
            _CPU["mvec"] = ctypes.CDLL("libmvec.so.1")
        except OSError:
            _CPU["mvec"] = None
    return _CPU["mvec"]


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


def _load_variant(loop: CLoop) -> tuple[Any, int, str]:
    """``(library, W, note)``: the SIMD library when :func:`simd_choice` allows it and it builds,
    else the scalar one (``note`` says why)."""
    w, flags, note = simd_choice(loop.simd_tail or "", loop._want)
    if not loop.simd_tail and loop.simd_reason:
        note = loop.simd_reason
    if w and loop.simd_tail:
        try:
            return load_library(f"{loop.source}\n#define W {w}\n{loop.simd_tail}", flags), w, ""
        except (CEngineUnavailable, OSError) as exc:  # e.g. an old compiler or a libmvec without a symbol
            note = f"the SIMD build failed ({exc})"
    return load_library(loop.source), 0, note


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
                    options=opts, plant_values=meta["plant_values"], u_max=meta["u_max"], engine=loop.engine_label)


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


def available() -> bool:
    """Whether a C compiler is on the PATH (the engine may still fail on odd expressions)."""
    return compiler() is not None


def compiler_problem() -> str:
    """Why :func:`compiler` found none, in one line with what to do."""
    env = os.environ.get("CC")
    if env:
        more = " (CC must name one program, without flags)" if " " in env.strip() else ""
        return f"CC={env!r} is not an executable on the PATH{more}; set CC to a C compiler or unset it"
    return "no C compiler found (set CC or install cc/gcc)"


# --------------------------------------------------------------------------- the warm CLI path

@dataclass
class Plan:
    """Everything a warm ``idapbc simulate --engine c`` needs, without SymPy or JAX."""

    loop: CLoop
    scenario: dict  # the realised scenario (every default filled in)
    start: np.ndarray
    t1: float
    options: dict
    meta: dict
    q_e: tuple
    angles: tuple
    eigs: Any  # linearisation eigenvalues (classical controllers), or None
    monitor: dict  # equation, blocks, notes, controller key
    plant_info: dict = field(default_factory=dict)  # names, values, kinds, units (the sweep's parameters)
    uncertain_names: tuple = ()


def _plan_from(realised, varying=()) -> Plan:
    from idapbc.analysis.monitor import _notes
    from idapbc.sim.solution import solver_options

    opts_d = dict(realised.options)
    reason = supported(realised.controller, solver=opts_d.get("solver", "tsit5"),
                       sample_period=opts_d.get("sample_period"), noise=opts_d.get("noise"))
    if reason:
        raise CEngineUnsupported(reason)
    loop = generate(realised.plant, realised.controller, opts_d.get("solver", "tsit5"), varying)
    loop.library()
    plant = realised.plant
    ctrl = realised.controller
    design = ctrl.design
    eigs = None
    if ctrl.n_states == 0:  # the equilibrium does not depend on the run: linearise once, here
        try:
            from idapbc.analysis.robustness import linearise

            eigs = np.asarray(linearise(ctrl, realised.plant)["eigenvalues"])
        except Exception:  # noqa: BLE001 - as outcome_for: no equilibrium, no time constant
            eigs = None
    pch = ctrl.closed_loop()
    solver_options(0.0, realised.t1, **{k: opts_d[k] for k in ("solver", "rtol", "atol", "max_steps", "divergence",
                                                                "samples")})
    return Plan(loop, realised.scenario.to_dict(), np.concatenate([np.ravel(realised.x0), np.ravel(realised.xi0)]),
                float(realised.t1), opts_d, solution_meta(realised.plant, ctrl, 0.0, realised.t1),
                tuple(float(v) for v in design.q_e), tuple(bool(a) for a in design.system.angles), eigs,
                {"controller": ctrl.key, "equation": pch.equation,
                 "blocks": tuple((str(nm), tuple(int(i) for i in idx), bool(c)) for nm, idx, c in pch.blocks),
                 "notes": _notes(ctrl, realised.plant)},
                {"names": tuple(plant.parameter_names), "base": np.asarray(plant.parameter_vector(), dtype=float),
                 "parameters": tuple((p.name, p.kind, p.unit) for p in plant.parameters),
                 "system_parameter_names": tuple(plant.system.parameter_names), "u_max": plant.u_max,
                 "system": plant.system.name},
                tuple(ctrl.uncertain_names))


def cli_plan(scenario, varying=()) -> Plan:
    """The :class:`Plan` of a (not yet realised) scenario: from the artefact cache when warm.
    ``varying``: plant parameters that stay per-trajectory arguments (a sweep's ``--param``)."""
    from idapbc.runs.scenario import Scenario

    reason = supported(None, solver=scenario.solver, sample_period=scenario.sample_period,
                       noise=scenario.noise_std > 0)
    if reason is None and scenario.estimator is not None:
        reason = f"estimator: {_SUPPORTS}; use --engine jax"
    if reason:
        raise CEngineUnsupported(reason)
    from idapbc.core import defaults as D

    # The plan does not depend on the initial state, horizon or tolerances: one plan serves every
    # run of a closed loop (a new --x0 must not pay SymPy printing and a linearisation again).
    generic = scenario.replace(x0=None, xi0=None, t1=None, rtol=D.RTOL, atol=D.ATOL, max_steps=D.MAX_STEPS,
                               samples=D.SAMPLES, divergence=D.DIVERGENCE)
    parts = {"scenario": generic.to_dict(), "abi": ABI, "varying": sorted(varying)}

    def build_plan():
        from idapbc import configure

        configure(x64=True)
        return _plan_from(Scenario.from_dict(generic.to_dict()).realise(), tuple(varying))

    return specialise(cache.cached("cplan", parts, build_plan), scenario)


def specialise(plan: Plan, scenario) -> Plan:
    """The plan of a generic scenario with this run's x0, xi0, t1 and solver options, checked and
    filled in as :meth:`idapbc.runs.scenario.Scenario.realise` does."""
    import dataclasses

    from idapbc.runs.scenario import Scenario

    n2, k = 2 * plan.loop.n, plan.loop.k
    x0 = tuple(float(v) for v in scenario.x0) if scenario.x0 is not None else tuple(plan.start[:n2].tolist())
    if len(x0) != n2:
        raise SimulationInputError(f"x0: needs {n2} numbers (q then p), got {len(x0)}")
    xi0 = tuple(float(v) for v in scenario.xi0) if scenario.xi0 is not None else tuple(plan.start[n2:].tolist())
    if len(xi0) != k:
        raise SimulationInputError(f"xi0: needs {k} numbers (the controller states "
                                   f"{', '.join(plan.meta['state_names']) or 'none'}), got {len(xi0)}")
    t1 = float(scenario.t1) if scenario.t1 is not None else plan.t1
    run = {name: getattr(scenario, name) for name in ("samples", "solver", "rtol", "atol", "max_steps", "divergence")}
    full = Scenario.from_dict(plan.scenario).replace(x0=x0, xi0=xi0, t1=t1, **run)
    return dataclasses.replace(plan, scenario=full.to_dict(), start=np.asarray(x0 + xi0, dtype=float), t1=t1,
                               options=dict(plan.options, **run), meta=dict(plan.meta, t1=t1))


class LazyDesign:
    """A cached plan's design: ``q_e`` from the plan; any other attribute realises the scenario
    (SymPy) once, through ``realise(plan)``.  The JAX engine's warm path uses it as it is."""

    def __init__(self, plan, realise: Callable):
        self._plan = plan
        self._realise_plan = realise
        self._design = None
        self.q_e = plan.q_e

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        if self._design is None:
            self._design = self._realise_plan(self._plan).controller.design
        return getattr(self._design, name)


class _LazyDesign(LazyDesign):
    """The scenario's design for the outcome's rest-point check: Vd, its gradient and Hessian
    from the generated C (nominal values); anything else realises the design (SymPy)."""

    def __init__(self, plan: Plan):
        super().__init__(plan, _realise)

    def critical_functions(self, vd_values=None):
        """``(Vd, grad Vd, Hessian)`` functions of q, as :func:`idapbc.design.critical_points.vd_functions`."""
        if vd_values:
            from idapbc.design.critical_points import vd_functions

            return vd_functions(_realise(self._plan).controller.design, vd_values)[:3]
        loop = self._plan.loop
        return (lambda q: loop.vd(q)[0], lambda q: loop.vd(q)[1], lambda q: loop.vd(q)[2])


_REALISED: dict = {}
_DESIGNS: dict = {}


def _lazy_design(plan: Plan) -> _LazyDesign:
    """One lazy design per plan (the outcome module caches Vd's functions per design object)."""
    hit = _DESIGNS.get(id(plan))
    if hit is None or hit._plan is not plan:
        hit = _DESIGNS[id(plan)] = _LazyDesign(plan)
    return hit


def _realise(plan: Plan):
    key = id(plan)
    if key not in _REALISED:
        from idapbc import configure
        from idapbc.runs.scenario import Scenario

        configure(x64=True)
        _REALISED[key] = Scenario.from_dict(plan.scenario).realise()
    return _REALISED[key]


def run_plan(plan: Plan):
    """``(Solution, summary)`` of a plan: the run, its outcome verdict and certificate monitor,
    as :func:`idapbc.analysis.outcome.run_summary` computes them for the JAX engine."""
    from idapbc.sim.solution import solver_options

    o = plan.options
    opts = solver_options(0.0, plan.t1, solver=o["solver"], rtol=o["rtol"], atol=o["atol"],
                          max_steps=o["max_steps"], divergence=o["divergence"], samples=o["samples"])
    if np.abs(plan.start).max(initial=0.0) > opts.divergence:  # as simulate()
        names = plan.meta["state_names_full"]
        j = int(np.argmax(np.abs(plan.start)))
        raise SimulationInputError(
            f"the initial {names[j]} = {plan.start[j]:g} is already beyond divergence = {opts.divergence:g}; "
            "pass a larger divergence bound")
    out = plan.loop.run(plan.start[None, :], None, 0.0, plan.t1, opts, threads=1)
    sol = solution_from(plan.loop, out, opts, plan.meta)
    return sol, summary(plan, sol)


def summary(plan: Plan, sol) -> dict:
    from idapbc.analysis.monitor import report
    from idapbc.analysis.outcome import classify

    design = _lazy_design(plan)
    out = classify(sol.t, sol.x, sol.Hd, plan.q_e, plan.angles, status=sol.status, design=design)
    if out.verdict in ("not_settled", "oscillating"):
        eigs = plan.eigs
        if plan.loop.k:  # adaptive: linearised at the estimate the run ended with (outcome_for)
            try:
                from idapbc.analysis.robustness import linearise

                r = _realise(plan)
                eigs = linearise(r.controller, r.plant, xi_e=sol.xi[-1])["eigenvalues"]
            except Exception:  # noqa: BLE001 - as outcome_for
                eigs = None
        out = classify(sol.t, sol.x, sol.Hd, plan.q_e, plan.angles, status=sol.status, design=design,
                       jacobian_eigs=eigs)
    try:
        x = np.asarray(sol.x, dtype=float)
        fin = np.all(np.isfinite(x), axis=1)
        mo = plan.loop.monitor(np.where(fin[:, None], x, 0.0))
        dz = plan.loop.dz
        cert = report(plan.monitor["controller"], plan.monitor["equation"], plan.monitor["blocks"],
                      list(plan.monitor["notes"]), sol.t, fin, np.where(fin, sol.Hd, np.nan),
                      np.where(fin, mo[:, 0], np.nan), np.where(fin, mo[:, 1], np.nan),
                      mo[:, 2:].reshape(-1, dz, dz), series=False)
    except Exception as exc:  # noqa: BLE001 - as run_summary
        cert = {"certificate_holds": None, "message": f"monitor unavailable: {exc}"}
    return {"outcome": out.to_dict(), "certificate": cert, "text": out.format()}


def note_fallback(exc: BaseException) -> None:
    """The one-line note printed when the C engine cannot run and JAX takes over."""
    import sys

    print(f"idapbc: note: C engine unavailable ({exc}); using the JAX engine", file=sys.stderr)


# --------------------------------------------------------------------------- sweeps without JAX

class _PlantInfo:
    """What a sweep asks of its plant (names, values, kinds, units), from a plan; the real plant
    (SymPy) is built only to check the inertia of swept system parameters."""

    def __init__(self, plan: Plan):
        from types import SimpleNamespace

        info = plan.plant_info
        self._plan = plan
        self.parameter_names = tuple(info["names"])
        self.parameters = tuple(SimpleNamespace(name=n, kind=k, unit=u) for n, k, u in info["parameters"])
        self.u_max = info["u_max"]
        self._base = np.asarray(info["base"], dtype=float)

    def parameter_vector(self) -> np.ndarray:
        return self._base.copy()

    @property
    def system(self):
        return _SystemInfo(self._plan)


class _SystemInfo:
    def __init__(self, plan: Plan):
        self._plan = plan
        self.parameter_names = tuple(plan.plant_info["system_parameter_names"])
        self.name = plan.plant_info["system"]

    def __getattr__(self, name):  # M, q, parameter_symbols...: the realised system (SymPy)
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(_realise(self._plan).plant.system, name)


def sweep_context(plan: Plan):
    """A :class:`idapbc.runs.sweep.SweepContext` from a plan (no SymPy, no JAX)."""
    from idapbc.runs.sweep import SweepContext

    n2 = 2 * plan.loop.n
    names = tuple(plan.meta["state_names_full"])
    return SweepContext(_PlantInfo(plan), None, plan.start[:n2].copy(), plan.start[n2:].copy(), names, plan.q_e)


#: Rows per integration call in :func:`iterate_chunks`' pipeline: a chunk of more rows is
#: integrated in blocks of at most this many, each block's outputs computed on the main thread
#: while the next block integrates, so that only the last block's work follows the last
#: integration (the rows are independent: the chunk's arrays are the same).
PIPELINE_ROWS = 1000


def _chunk_rows(spec, index: int) -> tuple[int, int]:
    lo = index * spec.chunk_size
    return lo, min(spec.total, lo + spec.chunk_size)


def _integrate(plan: Plan, spec, ctx, index: int, x0s, xi0s, params, rows: tuple[int, int] | None = None) -> tuple:
    """The C integration of chunk ``index`` (releases the GIL), or of its samples ``rows``
    ``(lo, hi)``: what :func:`_finish` needs."""
    from idapbc.sim.solution import batch_parameters, solver_options

    lo, hi = _chunk_rows(spec, index) if rows is None else rows
    sl = slice(lo, hi)
    opts = solver_options(0.0, spec.t1, solver=spec.solver, rtol=spec.rtol, atol=spec.atol,
                          max_steps=spec.max_steps, divergence=spec.divergence, samples=spec.samples)
    X0, XI = np.ascontiguousarray(x0s[sl]), np.ascontiguousarray(xi0s[sl])
    P = batch_parameters(ctx.plant, {k: v[sl] for k, v in params.items()}, hi - lo)
    names = ctx.plant.parameter_names
    pv = np.ascontiguousarray(P[:, [names.index(v) for v in plan.loop.varying]])
    out = plan.loop.run(np.concatenate([X0, XI], axis=1), pv, 0.0, spec.t1, opts)
    return index, lo, hi, opts, X0, XI, P, pv, out


def _finish(plan: Plan, spec, integrated: tuple) -> dict:
    """Outputs (u, H, Hd), metrics and verdicts of an integrated chunk: its arrays."""
    from idapbc.analysis.outcome import VERDICTS, verdicts_batch
    from idapbc.sim.solution import BatchSolution

    index, lo, hi, opts, X0, XI, P, pv, out = integrated
    N = hi - lo
    loop = plan.loop
    arr = batch_arrays(loop, out, pv)
    meta = plan.meta
    sol = BatchSolution(
        t=np.linspace(0.0, spec.t1, opts.samples), y=arr["y"], u=arr["u"], H=arr["H"], Hd=arr["Hd"],
        codes=arr["codes"], t_final=out["t_end"].copy(), steps=out["steps"].astype(np.int64),
        y_end=out["y_end"].copy(), x0=X0, xi0=XI, params=P,
        theta=arr["theta"] if plan.uncertain_names else np.zeros((N, 0)), parameter_names=plan.plant_info["names"],
        uncertain_names=plan.uncertain_names, coordinate_names=meta["coordinate_names"],
        momentum_names=meta["momentum_names"], state_names=meta["state_names"], q_e=plan.q_e, angles=plan.angles,
        system=meta["system"], controller=meta["controller"], options=opts, engine=loop.engine_label, u_max=meta["u_max"])
    # |q - q_e| at every sample, once, in C (the metrics' and the verdicts' costliest NumPy pass)
    err = loop.error_norm(sol.y, plan.q_e, plan.angles)
    m = sol.metrics(tol=spec.tol, band=spec.band, error_norm=err)
    from idapbc.sim.results import Status

    labels = [_LABELS[c] if 0 <= c < len(_LABELS) else Status(c).label for c in sol.codes.tolist()]
    verdicts = verdicts_batch(sol.t, sol.y, sol.Hd, plan.q_e, plan.angles, statuses=labels,
                              design=_lazy_design(plan), tol=spec.tol, error_norm=err)
    code_of = {v: i for i, v in enumerate(VERDICTS)}
    res: dict[str, Any] = {"verdict": np.fromiter((code_of[v] for v in verdicts), dtype=np.int64, count=N),
                           "index": np.int64(index), "digest": np.str_(spec.digest()), "sample": np.arange(lo, hi),
                           "codes": sol.codes.astype(np.int64), "t_final": sol.t_final, "steps": sol.steps,
                           "y_end": sol.y_end, "y_t1": sol.y[:, -1], "x0": np.concatenate([sol.x0, sol.xi0], axis=1),
                           "params": sol.params, "theta": sol.theta}
    res.update({f"metric_{k}": np.asarray(v) for k, v in m.items()})
    return res


def _status_labels() -> tuple[str, ...]:
    from idapbc.sim.results import Status

    return tuple(Status(i).label for i in range(len(Status)))


#: Status labels by code (``Status(code).label``), for a chunk's rows without an enum call each.
_LABELS = _status_labels()


def _join(parts: list[dict]) -> dict:
    """One chunk's arrays from its blocks' (:func:`_finish` of consecutive rows): the per-row
    arrays concatenated in row order, ``index`` and ``digest`` as they are."""
    if len(parts) == 1:
        return parts[0]
    return {k: v if k in ("index", "digest") else np.concatenate([p[k] for p in parts], axis=0)
            for k, v in parts[0].items()}


def compute_chunk(plan: Plan, spec, ctx, index: int, x0s, xi0s, params) -> dict:
    """:func:`idapbc.runs.sweep.compute_chunk` on the C engine: the same arrays, from the plan's loop."""
    return _finish(plan, spec, _integrate(plan, spec, ctx, index, x0s, xi0s, params))


def iterate_chunks(plan: Plan, spec, ctx, todo, x0s, xi0s, params, block_rows: int | None = None):
    """``(index, arrays)`` of each chunk in ``todo``, as :func:`compute_chunk` gives them, with
    the next block of rows integrating in a thread while this one's outputs, metrics and
    verdicts (single-threaded NumPy) are computed and the chunk written: the C call releases
    the GIL, so the second core is not left idle.  A chunk is integrated in blocks of at most
    ``block_rows`` rows (default :data:`PIPELINE_ROWS`), so that after the last integration only
    one block's work is left.  Each chunk's arrays are the same as alone."""
    from concurrent.futures import ThreadPoolExecutor

    per = max(1, int(block_rows or PIPELINE_ROWS))
    blocks = []
    for i in todo:
        lo, hi = _chunk_rows(spec, i)
        blocks += [(i, (a, min(hi, a + per))) for a in range(lo, hi, per)]
    if not blocks:
        return
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="idapbc-c-chunk")
    try:
        pending = pool.submit(_integrate, plan, spec, ctx, blocks[0][0], x0s, xi0s, params, blocks[0][1])
        parts: list[dict] = []
        for k, (i, _rows) in enumerate(blocks):
            integrated = pending.result()
            if k + 1 < len(blocks):
                j, rows = blocks[k + 1]
                pending = pool.submit(_integrate, plan, spec, ctx, j, x0s, xi0s, params, rows)
            parts.append(_finish(plan, spec, integrated))
            if k + 1 == len(blocks) or blocks[k + 1][0] != i:
                yield i, _join(parts)
                parts = []
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


class ChunkEngine:
    """The C engine's ``compute`` for :func:`idapbc.runs.sweep.run_sweep`: callable as
    :func:`compute_chunk`, and :meth:`iterate` pipelines the chunks (:func:`iterate_chunks`)."""

    def __init__(self, plan: Plan):
        self.plan = plan

    @property
    def engine(self) -> str:
        """``c`` or ``c-simdW`` (:attr:`CLoop.engine_label`): the spec's engine, in its digest."""
        return self.plan.loop.engine_label

    def __call__(self, spec, ctx, index, x0s, xi0s, params) -> dict:
        return compute_chunk(self.plan, spec, ctx, index, x0s, xi0s, params)

    def iterate(self, spec, ctx, todo, x0s, xi0s, params):
        return iterate_chunks(self.plan, spec, ctx, todo, x0s, xi0s, params)

    def task(self) -> tuple:
        """``(function, extra arguments)`` of one chunk as a Dask task (:func:`compute_chunk_task`)."""
        return compute_chunk_task, (self.plan,)


#: Per worker process: (plan key, spec digest) -> (spec, context, x0s, xi0s, params).
_WORKER_MEMO: dict = {}


def compute_chunk_task(index: int, spec_dict, plan: Plan) -> dict:
    """One chunk of a C sweep as a Dask task: the plan travels with the task (picklable: the
    generated source, not the library), the worker loads or compiles the library (artefact
    cache) and calls the same :func:`compute_chunk` as an in-process sweep, so the arrays are
    bit-identical.  No JAX, no SymPy."""
    from idapbc.runs.sweep import sample_inputs, spec_from_dict

    spec = spec_from_dict(spec_dict)
    plan.loop.use(spec.engine)  # the variant the sweep records (refused where this worker cannot run it)
    key = (plan.loop.key, spec.digest())
    entry = _WORKER_MEMO.get(key)
    if entry is None:
        ctx = sweep_context(plan)
        entry = (plan, ctx, *sample_inputs(spec, ctx))
        _WORKER_MEMO.clear()  # one sweep at a time per worker
        _WORKER_MEMO[key] = entry
    plan, ctx, x0s, xi0s, params = entry
    return compute_chunk(plan, spec, ctx, int(index), x0s, xi0s, params)
