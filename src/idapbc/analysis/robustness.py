"""Robustness margins: where does a plant parameter destroy the closed loop's stability?

The closed loop (plant field eq. 12 with the controller's laws) is linearised at its
equilibrium ``(q_e, 0, xi_e)`` with the exact Jacobian (``jax.jacfwd`` of the compiled field,
or SymPy's symbolic Jacobian, or central finite differences of an independent NumPy field,
for cross-checks).  ``xi_e`` is the true value of the estimated parameters (the designed
equilibrium of the adaptive controllers; any estimate at rest is an equilibrium there too, so
their linearisations have structural zero eigenvalues, which are excluded; see
:func:`idapbc.analysis.outcome_evidence.slowest_mode`).  :func:`robustness` scans a plant parameter over
[lo, hi], bisects on the largest real part of the non-structural eigenvalues for the first
value where it becomes positive (stability lost), and confirms with short simulations on each
side of it.  Paper §1: "friction can destroy the stability of IDA-PBC".
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import sympy as sp

from idapbc.core._memo import Memo
from idapbc.errors import ParameterError, SimulationInputError

#: Relative tolerance of the bisection on the parameter.
BISECTION_RTOL = 1e-7
#: An eigenvalue with |lambda| <= this * max|lambda| is a structural zero.
ZERO_EIG_RTOL = 1e-9


def _controller(design_or_controller):
    from idapbc.control.controllers.base import Controller
    from idapbc.control.controllers.classical import IDAPBC
    from idapbc.design.ida_pbc import IDAPBCDesign

    if isinstance(design_or_controller, Controller):
        return design_or_controller
    if isinstance(design_or_controller, IDAPBCDesign):
        return IDAPBC(design_or_controller)
    raise SimulationInputError(f"expected a Controller or an IDAPBCDesign, got {type(design_or_controller).__name__}")


def _plant(controller, plant):
    from idapbc.model.systems.mechanical import MechanicalSystem
    from idapbc.model.systems.plant import Plant

    if isinstance(plant, Plant):
        return plant
    if isinstance(plant, MechanicalSystem):
        return Plant.of(plant)
    if plant is None:
        return Plant.of(controller.system)
    raise SimulationInputError(f"plant must be a Plant or a MechanicalSystem, got {type(plant).__name__}")


_jac_cache = Memo()


def _jax_fns(loop):
    return _jac_cache.get(loop, "jac", lambda: _build_jax_fns(loop))


def _build_jax_fns(loop):
    import jax

    rhs = jax.jit(lambda y, prm: loop.rhs(0.0, y, prm))
    jac = jax.jit(jax.jacfwd(lambda y, prm: loop.rhs(0.0, y, prm)))
    theta = jax.jit(loop.theta)
    return rhs, jac, theta


def equilibrium(controller, plant=None, *, xi_e=None) -> dict:
    """The closed loop's equilibrium near ``(q_e, 0, xi_e)`` (``xi_e``: true estimated
    parameters) and the field's residual there; a Newton/LM solve if the design point is not
    an equilibrium of this plant (e.g. a parameter mismatch shifts it)."""
    from scipy.optimize import root

    from idapbc.control.compile import compile_loop

    controller = _controller(controller)
    plant = _plant(controller, plant)
    loop = compile_loop(plant, controller)
    rhs, jac, theta = _jax_fns(loop)
    prm = np.asarray(plant.parameter_vector())
    n, k = loop.n, loop.k
    th = np.asarray(theta(prm), dtype=float)
    if xi_e is None:
        xi_e = th if th.size == k else np.asarray(controller.default_xi0(), dtype=float)
    xi_e = np.asarray(xi_e, dtype=float).reshape(k)
    x_e = np.concatenate([np.asarray(controller.design.q_e, float), np.zeros(n), xi_e])
    res = float(np.abs(np.asarray(rhs(x_e, prm))).max())
    shifted = False
    if res > 1e-10:
        sol = root(lambda y: np.asarray(rhs(y, prm)), x_e, jac=lambda y: np.asarray(jac(y, prm)), method="lm")
        if np.all(np.isfinite(sol.x)) and float(np.abs(np.asarray(rhs(sol.x, prm))).max()) < res:
            x_e, shifted = np.asarray(sol.x, float), True
            res = float(np.abs(np.asarray(rhs(x_e, prm))).max())
    return {"x_e": x_e, "residual": res, "shifted": shifted, "state_names": loop.state_names, "loop": loop,
            "params": prm}


def _sympy_field(controller, plant):
    """Closed-loop field as SymPy expressions in (x, plant parameters), built here from the
    plant field and the controller's laws (independently of the compiled JAX loop)."""
    system = plant.system
    model = controller.system
    u_num, xi_num = controller.numeric_laws()
    rename = {ms: ps for ms, ps in zip(tuple(model.q) + tuple(model.p), tuple(system.q) + tuple(system.p))}
    u = [e.xreplace(rename) for e in u_num]
    xi_dot = [e.xreplace(rename) for e in xi_num]
    field = list(plant.field.xreplace(dict(zip(plant.u_symbols, u)))) + xi_dot
    x = list(system.q) + list(system.p) + list(controller.state_symbols)
    return x, list(plant.parameter_symbols), sp.Matrix(field)


def linearise(controller, plant=None, *, method: str = "jax", xi_e=None) -> dict:
    """Jacobian of the closed loop at its equilibrium and its eigenvalues.

    ``method``: ``jax`` (``jax.jacfwd`` of the compiled field, exact), ``sympy`` (symbolic
    Jacobian of an independently built field, exact) or ``fd`` (central finite differences
    of a NumPy field, step 1e-6; an independent approximate check).  ``xi_e`` linearises at
    another controller state (e.g. the estimate a run ended with) instead of the true values.
    """
    controller = _controller(controller)
    plant = _plant(controller, plant)
    eq = equilibrium(controller, plant, xi_e=xi_e)
    x_e, prm = eq["x_e"], eq["params"]
    if method == "jax":
        _rhs, jac, _th = _jax_fns(eq["loop"])
        A = np.asarray(jac(x_e, prm), dtype=float)
    elif method in ("sympy", "fd"):
        x, ps, F = _sympy_field(controller, plant)
        vals = dict(zip(ps, prm.tolist()))
        if method == "sympy":
            Jm = F.jacobian(x).xreplace(vals)
            A = np.array(sp.lambdify(x, Jm, "numpy")(*x_e), dtype=float)
        else:
            f = sp.lambdify(x, list(F.xreplace(vals)), "numpy")
            D = x_e.size
            A = np.zeros((D, D))
            for j in range(D):
                h = 1e-6 * max(1.0, abs(x_e[j]))
                xp, xm = x_e.copy(), x_e.copy()
                xp[j] += h
                xm[j] -= h
                A[:, j] = (np.asarray(f(*xp), float) - np.asarray(f(*xm), float)) / (2 * h)
    else:
        raise SimulationInputError(f"method must be 'jax', 'sympy' or 'fd', got {method!r}")
    eig = np.linalg.eigvals(A)
    return {"x_e": x_e, "A": A, "eigenvalues": eig, "residual": eq["residual"], "shifted": eq["shifted"],
            "state_names": eq["state_names"], "max_real_part": spectral_abscissa(eig)}


def spectral_abscissa(eig, zero_rtol: float = ZERO_EIG_RTOL) -> float:
    """Largest real part of the eigenvalues, structural zeros excluded."""
    ev = np.asarray(eig, dtype=complex)
    scale = max(float(np.abs(ev).max(initial=0.0)), 1e-300)
    keep = ev[np.abs(ev) > zero_rtol * scale]
    return float(keep.real.max()) if keep.size else 0.0


def _builder(controller, plant_builder, param: str) -> Callable[[float], Any]:
    from idapbc.model.systems.mechanical import MechanicalSystem
    from idapbc.model.systems.plant import Plant

    if callable(plant_builder) and not isinstance(plant_builder, (Plant, MechanicalSystem)):
        return plant_builder
    base = _plant(controller, plant_builder)
    if param not in base.parameter_names:
        raise ParameterError(f"plant of {base.system.name!r} has no parameter {param!r}; known: "
                             f"{', '.join(base.parameter_names)}")
    return lambda v: base.replace(**{param: float(v)})


def _confirm(controller, plant, x_e, rate: float, *, amplitude: float, t_max: float) -> dict:
    """Simulate from ``x_e`` perturbed by ``amplitude`` in q; ratio of final to initial deviation."""
    from idapbc.sim.runner import simulate

    n = controller.system.n
    x0 = x_e[:2 * n].copy()
    x0[:n] += amplitude
    horizon = t_max if rate == 0 else float(min(t_max, max(5.0, 4.0 / abs(rate))))
    sol = simulate(plant, controller, x0, horizon, xi0=x_e[2 * n:], samples=401)
    dev = np.linalg.norm(sol.x[:, :2 * n] - x_e[:2 * n], axis=1)
    d0 = float(dev[0])
    q4 = int(0.75 * dev.size)
    late = float(np.nanmax(dev[q4:])) if np.all(np.isfinite(dev)) else float("inf")
    return {"t1": horizon, "status": sol.status.label, "initial_deviation": d0, "late_max_deviation": late,
            "ratio": late / d0, "predicted_ratio": float(math.exp(rate * horizon)) if rate * horizon < 700 else
            float("inf"), "stable": bool(sol.success and late < d0)}


def robustness(design_or_controller, plant_builder, param: str, lo: float, hi: float, *, points: int = 41,
               method: str = "jax", confirm: bool = True, amplitude: float = 1e-3, t_max: float = 300.0,
               nominal: float | None = None) -> dict:
    """Critical values of the plant parameter ``param`` in [lo, hi] where the closed loop's
    equilibrium loses (linear) stability, on each side of ``nominal``.

    ``plant_builder``: a function ``value -> Plant``, or a Plant / MechanicalSystem whose
    ``param`` is replaced (then ``nominal`` defaults to its value, clipped to the range;
    otherwise to ``lo``).  Scans ``points`` values, and from the scan point nearest the nominal
    value bisects the first sign change of the spectral abscissa (largest real part,
    structural zeros excluded) above and below it to ``BISECTION_RTOL``; ``confirm`` simulates
    from a perturbed equilibrium on each side of the critical value nearest the nominal one.
    Returns a dict: ``critical`` (nearest crossing; None if stability is not lost in the
    range), ``critical_above`` / ``critical_below``, ``crossing`` (eigenvalue there and its
    kind), ``scan`` (values, spectral abscissae, eigenvalues), ``confirm``.
    """
    from idapbc.model.systems.mechanical import MechanicalSystem
    from idapbc.model.systems.plant import Plant

    ctrl = _controller(design_or_controller)
    build = _builder(ctrl, plant_builder, param)
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise SimulationInputError(f"range must be finite with hi > lo, got [{lo}, {hi}]")
    if nominal is None:
        nominal = lo
        if isinstance(plant_builder, (Plant, MechanicalSystem)):
            nominal = _plant(ctrl, plant_builder).value(param)
    nominal = float(min(max(nominal, lo), hi))
    vals = np.union1d(np.linspace(lo, hi, points), [nominal])

    def lin(v):
        return linearise(ctrl, build(v), method=method)

    scan = [lin(v) for v in vals]
    absc = np.array([s["max_real_part"] for s in scan])
    i0 = int(np.argmin(np.abs(vals - nominal)))
    out: dict[str, Any] = {
        "controller": ctrl.key, "system": ctrl.system.name, "param": param, "range": [lo, hi], "method": method,
        "nominal": nominal, "stable_at_nominal": bool(absc[i0] < 0),
        "scan": {"values": vals.tolist(), "max_real_part": absc.tolist(),
                 "eigenvalues": [[[float(e.real), float(e.imag)] for e in s["eigenvalues"]] for s in scan],
                 "equilibrium_shifted": [bool(s["shifted"]) for s in scan]},
        "critical": None, "critical_above": None, "critical_below": None, "crossing": None, "confirm": None,
    }
    if absc[i0] >= 0:
        out["note"] = (f"the closed loop is not asymptotically stable at {param} = {nominal:.6g} "
                       f"(spectral abscissa {absc[i0]:.4g})")
        return out

    def bisect(a: float, b: float) -> float:  # a stable, b unstable
        while abs(b - a) > BISECTION_RTOL * max(abs(a), abs(b), 1e-300):
            m = 0.5 * (a + b)
            if lin(m)["max_real_part"] > 0:
                b = m
            else:
                a = m
        return 0.5 * (a + b)

    up = [i for i in range(i0 + 1, vals.size) if absc[i] > 0]
    down = [i for i in range(i0 - 1, -1, -1) if absc[i] > 0]
    if up:
        out["critical_above"] = bisect(float(vals[up[0] - 1]), float(vals[up[0]]))
    if down:
        out["critical_below"] = bisect(float(vals[down[0] + 1]), float(vals[down[0]]))
    found = [c for c in (out["critical_above"], out["critical_below"]) if c is not None]
    if not found:
        out["note"] = (f"stable over the whole range: the largest real part stays below "
                       f"{absc.max():.4g} for {param} in [{lo}, {hi}]")
        return out
    crit = min(found, key=lambda c: abs(c - nominal))
    ev = lin(crit)["eigenvalues"]
    k = int(np.argmin(np.abs(ev.real)))
    out["critical"] = crit
    out["crossing"] = {"eigenvalue": [float(ev[k].real), float(ev[k].imag)],
                       "kind": "complex pair (Hopf)" if abs(ev[k].imag) > 1e-9 else "real (through zero)"}
    if confirm:
        side = 1.0 if crit > nominal else -1.0
        stable_v = crit - 0.5 * (crit - nominal) if crit != nominal else nominal
        unstable_v = crit + side * abs(crit - stable_v)
        unstable_v = min(max(unstable_v, lo), hi)
        res: dict[str, Any] = {}
        for name, v in (("stable_side", stable_v), ("unstable_side", unstable_v)):
            li = lin(v)
            res[name] = {"value": v, "max_real_part": li["max_real_part"],
                         **_confirm(ctrl, build(v), li["x_e"], li["max_real_part"], amplitude=amplitude,
                                    t_max=t_max)}
        res["agrees"] = bool(res["stable_side"]["stable"] and not res["unstable_side"]["stable"])
        out["confirm"] = res
    return out


def plot_eigenvalues(result: dict, *, ax=None):
    """Real parts of the eigenvalues against the parameter (Figure; nothing is shown)."""
    from matplotlib.figure import Figure

    fig = None
    if ax is None:
        fig = Figure(figsize=(7, 4))
        ax = fig.add_subplot(1, 1, 1)
    vals = np.asarray(result["scan"]["values"])
    eig = np.asarray(result["scan"]["eigenvalues"])  # (P, D, 2)
    for j in range(eig.shape[1]):
        ax.plot(vals, eig[:, j, 0], ".", ms=3, color="tab:blue")
    ax.axhline(0.0, color="gray", lw=0.8)
    if result.get("critical") is not None:
        ax.axvline(result["critical"], color="tab:red", ls="--", label=f"critical {result['param']} = "
                                                                       f"{result['critical']:.5g}")
        ax.legend(loc="best", fontsize=8)
    ax.set_xlabel(result["param"])
    ax.set_ylabel("Re(eigenvalue)")
    ax.set_title(f"{result['system']} / {result['controller']}: linearisation at the equilibrium")
    ax.grid(True, alpha=0.3)
    return fig if fig is not None else ax.figure


def format_robustness(result: dict) -> str:
    """Human-readable summary of :func:`robustness`, the verdict first."""
    p = result["param"]
    lo, hi = result["range"]
    head = f"{result['system']} / {result['controller']}, {p} in [{lo:.6g}, {hi:.6g}]"
    if result.get("critical") is None:
        return f"no loss of stability: {head}: {result.get('note', '')}"
    cr = result["crossing"]
    text = (f"stability lost at {p} = {result['critical']:.6g} (nominal {result['nominal']:.6g}): {head}; "
            f"{cr['kind']} crossing at {cr['eigenvalue'][0]:.3g} {cr['eigenvalue'][1]:+.4g}i")
    conf = result.get("confirm")
    if conf:
        text += (f"; simulations: deviation ratio {conf['stable_side']['ratio']:.3g} at {conf['stable_side']['value']:.4g}, "
                 f"{conf['unstable_side']['ratio']:.3g} at {conf['unstable_side']['value']:.4g} "
                 f"({'agrees' if conf['agrees'] else 'DISAGREES'} with the linearisation)")
    return text
