"""The one compile path from a plant and a controller to JAX functions of the closed loop.

:func:`closed_loop_expressions` substitutes the controller's law into the plant's field
(eq. 12) and appends the controller's update law; :func:`fused_field` CSEs that one list of
SymPy expressions and prints it once, with the plant parameters that do not vary folded in as
numbers.  :func:`compile_loop` adds what post-processing needs (u, H, Hd, theta) and its
``rhs`` is the same fused field with every parameter an argument, so :func:`idapbc.sim.runner`
and :func:`idapbc.simulate_batch` integrate the same expressions.  Everything is memoised per
controller and plant structure (:class:`idapbc.core._memo.Memo`).
"""

from __future__ import annotations

import functools
import hashlib
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np
import sympy as sp
from jax import lax

from idapbc.control.controllers.base import Controller
from idapbc.core._ctext import numeric_atoms
from idapbc.core._memo import Memo
from idapbc.core.lambdify import jax_function
from idapbc.core.symbolic import Matrix
from idapbc.errors import ParameterError, SimulationInputError
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.plant import Plant

_loops = Memo()
_fields = Memo()


def _as_plant(plant) -> Plant:
    if isinstance(plant, Plant):
        return plant
    if isinstance(plant, MechanicalSystem):
        return Plant.of(plant)
    raise SimulationInputError(f"plant must be a Plant or a MechanicalSystem, got {type(plant).__name__}")


def _check_compatible(system: MechanicalSystem, controller: Controller) -> None:
    model = controller.system
    if [s.name for s in model.q] != [s.name for s in system.q]:
        raise SimulationInputError(
            f"controller designed for coordinates {[s.name for s in model.q]} of {model.name!r} cannot "
            f"drive a plant with coordinates {[s.name for s in system.q]} ({system.name!r})")
    if model.m != system.m or model.G != system.G:
        raise SimulationInputError(
            f"input matrix of the plant {system.G.tolist()} differs from the controller's model "
            f"{model.G.tolist()}")


def closed_loop_expressions(plant: Plant, controller: Controller) -> tuple[list, list]:
    """(state symbols + parameter symbols, closed-loop field expressions) of the loop.

    The plant field (eq. 12) with ``u`` replaced by the controller's law (nominal model
    values), followed by the controller's update law; the controller's q, p symbols are
    mapped to the plant's by name.
    """
    system = plant.system
    _check_compatible(system, controller)
    model = controller.system
    u_num, xi_num = controller.numeric_laws()
    rename = {ms: ps for ms, ps in zip(tuple(model.q) + tuple(model.p), tuple(system.q) + tuple(system.p))}
    u = plant.saturate([e.xreplace(rename) for e in u_num])  # actuator limits act on the plant only
    xi_dot = [e.xreplace(rename) for e in xi_num]
    field_ = plant.field.xreplace(dict(zip(plant.u_symbols, u)))
    args = list(system.q) + list(system.p) + list(controller.state_symbols) + list(plant.parameter_symbols)
    return args, list(field_) + xi_dot


def _transcendental_leaves(exprs: Sequence[sp.Expr]) -> list:
    """Outermost non-rational sub-expressions (function applications, fractional powers)."""
    leaves: dict = {}

    def visit(e):
        if isinstance(e, sp.Function) or (isinstance(e, sp.Pow) and not e.exp.is_Integer):
            leaves.setdefault(e, None)
            return
        for a in e.args:
            visit(a)

    for e in exprs:
        visit(e)
    return list(leaves)


@dataclass(frozen=True, eq=False)
class FusedField:
    """The closed loop ``y' = f(y, params)`` (y = q, p, xi) as one CSE'd expression list.

    ``columns(ys, ps, barrier)`` takes one array per state component and one per *varying*
    plant parameter (``varying``, all arrays of one shape, e.g. ``(lanes,)``) and returns the
    ``dim`` derivative arrays; the other plant parameters are numbers folded into the
    expressions (``fixed``).  ``barrier`` (a traced ``True`` or ``None``) puts the
    transcendental leaves (sin, cos, exp, sqrt...) behind a ``lax.cond``: XLA's CPU fusion
    otherwise recomputes a shared ``cos(q2)`` in every output that uses it (measured: 11
    instead of 6 transcendental evaluations per Acrobot field, 67 ns against 37 ns a lane).
    ``key`` identifies the expressions (state and parameter layout included).
    """

    dim: int
    parameter_names: tuple
    varying: tuple
    fixed: tuple
    columns: Callable
    key: str
    n_transcendental: int

    @property
    def n_params(self) -> int:
        return len(self.varying)

    def parameter_columns(self, params: np.ndarray) -> np.ndarray:
        """The varying columns of a full ``(N, P)`` plant parameter matrix."""
        names = self.parameter_names
        return np.ascontiguousarray(params[..., [names.index(v) for v in self.varying]])

    def rhs(self, t, y, args):
        """diffrax-style field ``(t, y, varying parameter vector) -> y'`` of one state."""
        del t
        return jnp.stack(self.columns([y[i] for i in range(self.dim)], [args[j] for j in range(self.n_params)]))


def fused_field(plant: Plant | MechanicalSystem, controller: Controller,
                varying: Sequence[str] | None = None) -> FusedField:
    """The fused closed-loop field of ``controller`` on ``plant`` (memoised).

    ``varying`` names the plant parameters that stay arguments (default: all of them); the
    others are replaced by ``plant``'s values, which XLA then constant-folds.
    """
    plant = _as_plant(plant)
    system = plant.system
    names = plant.parameter_names
    unknown = set(varying or ()) - set(names)
    if unknown:
        raise ParameterError(f"plant of {system.name!r} has no parameter(s) {sorted(unknown)}")
    varying = tuple(names) if varying is None else tuple(v for v in names if v in set(varying))
    fixed = tuple((nm, float(v)) for nm, v in plant.values if nm not in varying)
    return _fields.get(controller, (system, varying, fixed, plant.u_max),
                       lambda: _build_field(plant, controller, varying, fixed))


def _build_field(plant: Plant, controller: Controller, varying: tuple, fixed: tuple) -> FusedField:
    system = plant.system
    names = plant.parameter_names
    args, exprs = closed_loop_expressions(plant, controller)
    dim = 2 * system.n + controller.n_states
    by_name = dict(zip(names, plant.parameter_symbols))
    exprs = [e.xreplace({by_name[nm]: sp.Float(v) for nm, v in fixed}) for e in exprs]
    args = args[:dim] + [by_name[v] for v in varying]
    # Dummies avoid clashes between user symbol names and the printer's CSE names.
    dummies = [sp.Dummy(f"a{i}") for i in range(len(args))]
    exprs = [numeric_atoms(sp.sympify(e).xreplace(dict(zip(args, dummies)))) for e in exprs]
    leaves = _transcendental_leaves(exprs)
    tsyms = [sp.Dummy(f"t{i}") for i in range(len(leaves))]
    phase1 = sp.lambdify(dummies, leaves, modules="jax", cse=True) if leaves else None
    phase2 = sp.lambdify(dummies + tsyms, [e.xreplace(dict(zip(leaves, tsyms))) for e in exprs],
                         modules="jax", cse=True)

    def columns(ys, ps, barrier=None):
        shape = jnp.shape(ys[0])
        cols = list(ys) + list(ps)
        if phase1 is None:
            T = []
        elif barrier is None:
            T = list(phase1(*cols))
        else:
            def leaves_fn(c):
                return jnp.stack([jnp.broadcast_to(jnp.asarray(v, dtype=jnp.float64), shape) for v in phase1(*c)])

            stacked = lax.cond(barrier, leaves_fn, lambda c: jnp.zeros((len(leaves),) + shape), cols)
            T = [stacked[i] for i in range(len(leaves))]
        out = phase2(*cols, *T)
        return [jnp.broadcast_to(jnp.asarray(o, dtype=jnp.float64), shape) for o in out]

    canon = [e.xreplace({d: sp.Symbol(f"_a{i}") for i, d in enumerate(dummies)}) for e in exprs]
    key = hashlib.sha256((sp.srepr(canon) + repr((dim, varying))).encode()).hexdigest()[:24]
    return FusedField(dim, tuple(names), varying, fixed, columns, key, len(leaves))


@dataclass(frozen=True, eq=False)
class CompiledLoop:
    """Closed loop of a plant structure and a controller, as traceable JAX functions.

    The state vector is ``y = (q, p, xi)``; ``params`` is the plant parameter vector in the
    order of :attr:`parameter_names`.  ``rhs`` is ``field().rhs``: the fused field with every
    plant parameter an argument, built on first use (a batch that folds parameters never
    needs it).
    """

    n: int
    m: int
    k: int
    parameter_names: tuple
    state_names: tuple
    field: Callable[[], FusedField]
    rhs: Callable  # (t, y, params) -> y'
    control: Callable  # (y) -> u
    storage: Callable  # (y, params) -> H_d or H_z
    energy: Callable  # (y, params) -> H
    theta: Callable  # (params) -> true uncertain parameters


def _uncertain_in_plant(plant: Plant, controller: Controller) -> list[sp.Expr]:
    """Expressions, in the plant's parameter symbols, of the controller's uncertain parameters."""
    by_name = dict(zip(plant.parameter_names, plant.parameter_symbols))
    derived = dict(controller.system.derived)
    out = []
    for name in controller.uncertain_names:
        if name in by_name:
            out.append(by_name[name])
        elif name in derived and {s.name for s in derived[name].free_symbols} <= set(by_name):
            expr = derived[name].xreplace({s: by_name[s.name] for s in derived[name].free_symbols})
            out.append(expr)
        else:
            raise ParameterError(
                f"the {controller.key} controller needs the true value of {name!r} from the plant, but the "
                f"plant of {plant.system.name!r} has no such parameter (known: {', '.join(plant.parameter_names)})")
    return out


def compile_loop(plant: Plant | MechanicalSystem, controller: Controller) -> CompiledLoop:
    """Compile (memoised) the closed loop of ``controller`` on ``plant``'s structure."""
    plant = _as_plant(plant)
    _check_compatible(plant.system, controller)
    # the parameter names tell a plant with Coulomb friction from one without (same system and limits)
    return _loops.get(controller, (plant.system, plant.u_max, plant.parameter_names),
                      lambda: _build_loop(plant, controller))


def _build_loop(plant: Plant, controller: Controller) -> CompiledLoop:
    system = plant.system
    n, m, k = system.n, system.m, controller.n_states
    model = controller.system
    xi = controller.state_symbols
    controller_ref = weakref.ref(controller)  # the memo holds the controller weakly: so does this

    @functools.cache
    def field() -> FusedField:
        ctrl = controller_ref()
        if ctrl is None:  # pragma: no cover - a loop kept after its controller was dropped
            raise SimulationInputError("the controller of this compiled loop no longer exists; call compile_loop again")
        return fused_field(plant, ctrl, None)

    def rhs(t, y, params):
        return field().rhs(t, y, params)

    u_num, _ = controller.numeric_laws()
    # The controller's expressions use the model's q, p symbols; the plant shares names.
    # ``control`` is the applied (saturated) input, as in the field.
    u_fn = jax_function([model.q, model.p, xi], Matrix(plant.saturate(list(u_num))))
    energy_fn = jax_function([system.q, system.p, plant.parameter_symbols], system.H)
    theta_syms = controller.uncertain_symbols
    storage_fn = jax_function([model.q, model.p, xi, theta_syms], controller.numeric_storage())
    theta_exprs = _uncertain_in_plant(plant, controller)
    theta_fn = jax_function([plant.parameter_symbols], Matrix(theta_exprs)) if theta_exprs else None

    def split(y):
        return y[:n], y[n:2 * n], y[2 * n:]

    def control(y):
        q, p, x = split(y)
        return u_fn(q, p, x).reshape(m)

    def theta(params):
        return theta_fn(params).reshape(-1) if theta_fn is not None else jnp.zeros((0,))

    def storage(y, params):
        q, p, x = split(y)
        return storage_fn(q, p, x, theta(params))

    def energy(y, params):
        q, p, _ = split(y)
        return energy_fn(q, p, params)

    names = tuple(s.name for s in system.x) + controller.state_names
    return CompiledLoop(n, m, k, plant.parameter_names, names, field, rhs, control, storage, energy, theta)
