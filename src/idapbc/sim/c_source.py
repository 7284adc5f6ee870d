"""The C text of a closed loop: the SymPy field printed with ``cse`` + ``ccode``, the Runge-Kutta
tableau as data (:mod:`idapbc.sim._butcher`), and the SIMD form of the field (see
:mod:`idapbc.sim.engine_c`).
"""

from __future__ import annotations

import os

import numpy as np

from idapbc.core import _ctext
from idapbc.errors import CEngineUnavailable, SimulationInputError

#: Bumped when the C interface or the generated layout changes (printed in every source: part of every key).
ABI = 4

def _tableau_header(solver: str) -> list[str]:
    """The tableau and dense-output weights (:mod:`idapbc.sim._butcher`, data checked against diffrax's)."""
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
    from idapbc.sim._butcher import STEP_CONTROL as ctl
    from idapbc.sim._butcher import tableau

    exponent = ctl["icoeff"] / tableau(solver).error_order
    return [f"#define SAFETY {_num(ctl['safety'])}", f"#define FACMIN {_num(ctl['factormin'])}",
            f"#define FACMAX {_num(ctl['factormax'])}", f"#define EXPONENT {_num(exponent)}"]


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


def loop_source(plant, controller, solver: str = "tsit5", varying=()) -> dict:
    """The C source of the closed loop of ``controller`` on ``plant`` (plant values folded in,
    except ``varying``) and its sizes: ``source``, ``dim``, ``dz``, ``ntheta``, ``varying``,
    ``simd_tail``, ``simd_reason``."""
    import sympy as sp

    from idapbc.native.codegen import _cse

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
    return {"source": source, "dim": dim, "dz": ex["dz"], "ntheta": len(ex["post"]) - plant.system.m - 2,
            "varying": varying, "simd_tail": simd_tail, "simd_reason": simd_reason}
