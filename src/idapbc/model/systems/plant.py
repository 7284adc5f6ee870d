"""The simulated plant: a mechanical system with *true* parameter values and friction.

The plant is deliberately a separate object from the model a controller is designed on:
it may carry parameter values and friction that the controller does not know.

Friction enters the momentum equation as ``p' = -grad_q H - R_f M^-1 p - F_c(M^-1 p) + G u``:
``R_f`` is viscous (matched and diagonal joint friction, eq. 13); ``F_c`` is an optional smoothed
Coulomb friction, ``F_c,i = cf_i atan(s qdot_i)`` on each coordinate, present only when the plant
is built with it (:func:`coulomb_parameters`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
import sympy as sp

from idapbc.core.symbolic import Matrix
from idapbc.errors import DimensionError, ExpressionTypeError, ParameterError
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter, check_value


def friction_parameters(system: MechanicalSystem) -> tuple[tuple[Parameter, ...], tuple[Parameter, ...]]:
    """Parameters of the two friction models of a plant.

    * matched viscous friction ``R_f = G diag(r) G^T`` (eq. 13), named ``friction`` when m = 1
      (else ``friction_1..m``);
    * diagonal joint friction ``diag(d)`` on every coordinate, named ``friction_<q>``: on an
      unactuated coordinate it is unmatched, a case the paper does not cover.
    """
    m = system.m
    matched = tuple(
        Parameter("friction" if m == 1 else f"friction_{i + 1}", 0.0, "N m s/rad",
                  "viscous friction on the actuated direction (R_f = G K_f G^T, eq. 13)",
                  "plant property, unknown to the controller", "nonnegative")
        for i in range(m))
    joint = tuple(
        Parameter(f"friction_{q.name}", 0.0, "N m s/rad",
                  f"viscous joint friction on {q.name} (diagonal R_f)",
                  "plant property, unknown to the controller", "nonnegative")
        for q in system.q)
    return matched, joint


#: Default slope s of the smoothed Coulomb friction ``cf atan(s qdot)``: 100 s/rad, the value of
#: DFKI's double-pendulum model (their docs/text/dynamics.rst, friction vector F).  The term tends
#: to ``(pi/2) cf sign(qdot)``, not ``cf sign(qdot)``, and is within 1 % of that limit for
#: |qdot| >= 0.64 rad/s (atan x = pi/2 - 1/x + O(x^-3), and 1/x = 0.01 pi/2 at x = 63.7).
COULOMB_SLOPE = 100.0


def coulomb_parameters(system: MechanicalSystem) -> tuple[Parameter, ...]:
    """Parameters of the smoothed Coulomb friction of a plant, ``friction_coulomb_<q>`` for each
    coordinate and ``friction_coulomb_slope`` (the slope s of ``cf atan(s qdot)``).

    A plant has them only when it is built with Coulomb friction (``Plant.of(coulomb_friction=...)``
    or one of these names in ``values``); without, its parameters and field are those of eq. 12-13.
    """
    per_q = tuple(
        Parameter(f"friction_coulomb_{q.name}", 0.0, "N m",
                  f"Coulomb friction on {q.name}: the force cf atan(s qdot) opposing its velocity",
                  "plant property, unknown to the controller", "nonnegative")
        for q in system.q)
    slope = Parameter("friction_coulomb_slope", COULOMB_SLOPE, "s/rad",
                      "slope s of the smoothed Coulomb friction cf atan(s qdot)",
                      "DFKI double-pendulum model (atan(100 qdot))", "positive")
    return per_q + (slope,)


def _floats(value, what: str) -> np.ndarray:
    """A flat float array of ``value``; strings are refused, not parsed."""
    if isinstance(value, (str, bytes)):
        raise ParameterError(f"{what} must be a number or a list of numbers, got the string {value!r:.40}")
    try:
        arr = np.atleast_1d(np.asarray(value, dtype=float)).ravel()
        if any(isinstance(v, (str, bytes)) for v in np.ravel(np.asarray(value, dtype=object))):
            raise TypeError
    except (TypeError, ValueError, OverflowError):
        raise ParameterError(f"{what} must be a number or a list of numbers, got {value!r:.60}") from None
    return arr


def _limits(value, m: int) -> tuple:
    """Validated per-input torque limits (finite or inf, > 0), length ``m``."""
    arr = _floats(value, "u_max")
    if arr.size == 1 and m > 1:
        arr = np.repeat(arr, m)
    if arr.size != m:
        raise DimensionError(f"u_max must be one number or {m} (one per input), got {arr.size}")
    if np.any(np.isnan(arr)) or np.any(arr <= 0):
        raise ParameterError(f"u_max must be > 0 (inf: no limit), got {arr.tolist()}; pass None for no limit")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class Plant:
    """A :class:`MechanicalSystem` with true parameter values and friction (eq. 12-13).

    Build it with :meth:`Plant.of`.
    """

    system: MechanicalSystem
    values: tuple  # ((name, value), ...) for every plant parameter, in order
    u_max: Any = None  # per-input torque limit (a tuple after __post_init__); None: no saturation
    coulomb: bool = False  # whether the plant has the smoothed Coulomb friction (coulomb_parameters)

    def __post_init__(self):
        if self.u_max is not None:
            object.__setattr__(self, "u_max", _limits(self.u_max, self.system.m))
        object.__setattr__(self, "coulomb", bool(self.coulomb))

    @classmethod
    def of(cls, system: MechanicalSystem, *, values: Mapping[str, float] | None = None,
           friction: float | Sequence[float] = 0.0,
           joint_friction: Sequence[float] | np.ndarray | None = None,
           u_max: float | Sequence[float] | None = None,
           coulomb_friction: Sequence[float] | np.ndarray | None = None,
           coulomb_slope: float | None = None) -> Plant:
        """Plant of ``system`` with ``values`` overriding nominal parameters.

        ``u_max`` (a scalar for every input, or one value per input; ``None``: unlimited) is
        the actuator limit: the applied input is ``clip(u, -u_max, u_max)``.  Where the clip
        is active the closed loop is no longer eq. 4 and the design's certificate
        (Hd non-increasing) does not hold.

        ``friction`` is the matched friction r (scalar when m = 1) of eq. 13; ``joint_friction``
        gives the diagonal friction of each coordinate (length n).  Friction values can also
        be passed in ``values`` under their names (``friction``, ``friction_q1``...).

        ``coulomb_friction`` (length n) adds the smoothed Coulomb friction
        ``F_c,i = cf_i atan(s qdot_i)``, qdot = M^-1 p, to the momentum equation, with the slope
        ``coulomb_slope`` (default :data:`COULOMB_SLOPE`); so do the names ``friction_coulomb_<q>``
        or ``friction_coulomb_slope`` in ``values``.  Without them the plant has no such term
        and no such parameters.
        """
        if not isinstance(system, MechanicalSystem):
            hint = {"str": "; get one with idapbc.runs.zoo.get(name).model() or idapbc.design.modelfile.load_model(path)",
                    "IDAPBCDesign": "; pass design.system"}.get(type(system).__name__, "")
            shown = f" {system!r:.40}" if isinstance(system, str) else ""
            raise ExpressionTypeError(f"Plant.of needs a MechanicalSystem, got {type(system).__name__}{shown}{hint}")
        if values is not None and not isinstance(values, Mapping):
            raise ParameterError(f"Plant.of: values must be a mapping name -> number, got {type(values).__name__}")
        matched, joint = friction_parameters(system)
        values = dict(values or {})
        r = _floats(friction, "friction")
        if r.size == 1 and len(matched) > 1:  # one value for every input
            r = np.repeat(r, len(matched))
        if r.size != len(matched):
            raise DimensionError(f"friction must have {len(matched)} entries (one per input), got {r.size}")
        for prm, val in zip(matched, r):
            values.setdefault(prm.name, float(val))
        if joint_friction is not None:
            d = _floats(joint_friction, "joint_friction")
            if d.size != len(joint):
                raise DimensionError(f"joint_friction must have {len(joint)} entries, got {d.size}")
            for prm, val in zip(joint, d):
                values.setdefault(prm.name, float(val))
        coulomb = coulomb_friction is not None or coulomb_slope is not None or any(
            k in {p.name for p in coulomb_parameters(system)} for k in values)
        if coulomb:
            cparams = coulomb_parameters(system)
            if coulomb_friction is not None:
                c = _floats(coulomb_friction, "coulomb_friction")
                if c.size != system.n:
                    raise DimensionError(f"coulomb_friction must have {system.n} entries (one per coordinate), "
                                         f"got {c.size}")
                for prm, val in zip(cparams, c):
                    values.setdefault(prm.name, float(val))
            if coulomb_slope is not None:
                values.setdefault(cparams[-1].name, coulomb_slope)
        params = cls._all_parameters(system, coulomb)
        known = {p.name: p for p in params}
        for key in values:
            if key not in known:
                raise ParameterError(
                    f"plant of {system.name!r} has no parameter {key!r}; known: {', '.join(known)}")
        resolved = []
        for prm in params:
            val = values.get(prm.name, prm.value)
            resolved.append((prm.name, check_value(prm.name, val, prm.kind)))
        plant = cls(system, tuple(resolved), u_max, coulomb)
        if any(k in system.parameter_names for k in values):
            # True values may make M indefinite (e.g. c3^2 > c1 c2 for the Acrobot): refuse them.
            system.check_inertia(samples=32, values={k: v for k, v in values.items() if k in system.parameter_names})
        return plant

    @staticmethod
    def _all_parameters(system: MechanicalSystem, coulomb: bool = False) -> tuple[Parameter, ...]:
        matched, joint = friction_parameters(system)
        params = tuple(system.parameters) + matched + joint
        if coulomb:
            params += coulomb_parameters(system)
            names = [p.name for p in params]
            twice = sorted({nm for nm in names if names.count(nm) > 1})
            if twice:  # a coordinate named coulomb_q1 beside q1: its joint friction would be friction_coulomb_q1
                raise ParameterError(f"plant of {system.name!r}: the Coulomb friction parameters {twice} clash with "
                                     "the joint-friction names of its coordinates; rename the coordinates")
        return params

    # ------------------------------------------------------------------ parameters
    @cached_property
    def parameters(self) -> tuple[Parameter, ...]:
        return self._all_parameters(self.system, self.coulomb)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parameters)

    @cached_property
    def parameter_symbols(self) -> tuple[sp.Symbol, ...]:
        return tuple(p.symbol for p in self.parameters)

    def value(self, name: str) -> float:
        for key, val in self.values:
            if key == name:
                return val
        raise ParameterError(f"plant has no parameter {name!r}; known: {', '.join(self.parameter_names)}")

    def value_dict(self) -> dict[str, float]:
        return dict(self.values)

    def parameter_vector(self) -> np.ndarray:
        return np.array([v for _, v in self.values], dtype=float)

    def replace(self, **values: float) -> Plant:
        """Copy with some parameter values changed (friction included)."""
        current = self.value_dict()
        current.update(values)
        return Plant.of(self.system, values=current, u_max=self.u_max)  # Coulomb names keep Coulomb friction

    def with_u_max(self, u_max: float | Sequence[float] | None) -> Plant:
        """Copy with another torque limit (``None``: unlimited)."""
        return Plant(self.system, self.values, u_max, self.coulomb)

    @property
    def friction(self) -> np.ndarray:
        matched, _ = friction_parameters(self.system)
        return np.array([self.value(p.name) for p in matched])

    @property
    def joint_friction(self) -> np.ndarray:
        _, joint = friction_parameters(self.system)
        return np.array([self.value(p.name) for p in joint])

    @property
    def coulomb_friction(self) -> np.ndarray:
        """The Coulomb coefficients cf_i of each coordinate (zeros when the plant has no Coulomb friction)."""
        if not self.coulomb:
            return np.zeros(self.system.n)
        return np.array([self.value(p.name) for p in coulomb_parameters(self.system)[:-1]])

    @property
    def coulomb_slope(self) -> float | None:
        """The slope s of ``cf atan(s qdot)``, or None when the plant has no Coulomb friction."""
        return self.value("friction_coulomb_slope") if self.coulomb else None

    # ------------------------------------------------------------------ symbolic field
    @cached_property
    def R_f(self) -> Matrix:
        """Symbolic friction matrix ``G diag(r) G^T + diag(d)`` in the friction symbols."""
        matched, joint = friction_parameters(self.system)
        G = self.system.G
        K = sp.diag(*[p.symbol for p in matched])
        D = sp.diag(*[p.symbol for p in joint])
        return Matrix(G * K * G.T + D)

    @cached_property
    def u_symbols(self) -> tuple[sp.Symbol, ...]:
        # Dummies: never equal to a model symbol, whatever its name.
        return tuple(sp.Dummy(f"u{i + 1}", real=True) for i in range(self.system.m))

    @cached_property
    def coulomb_force(self) -> Matrix:
        """``F_c(qdot)``, ``F_c,i = cf_i atan(s qdot_i)`` with qdot = M^-1 p, in the plant symbols
        (a zero vector when the plant has no Coulomb friction)."""
        n = self.system.n
        if not self.coulomb:
            return Matrix.zeros(n, 1)
        cparams = coulomb_parameters(self.system)
        slope = cparams[-1].symbol
        qdot = self.system.grad_p_H
        return Matrix([cparams[i].symbol * sp.atan(slope * qdot[i]) for i in range(n)])

    @cached_property
    def field(self) -> Matrix:
        """Symbolic open-loop field (eq. 12) in x, u and the plant parameter symbols; with Coulomb
        friction, :attr:`coulomb_force` is subtracted from p' (a generalised force opposing qdot)."""
        f = self.system.vector_field(self.u_symbols, self.R_f)
        if not self.coulomb:
            return f
        n = self.system.n
        return Matrix.vstack(f[:n, :], f[n:, :] - self.coulomb_force)

    def saturate(self, u: Sequence[sp.Expr]) -> list:
        """``clip(u_i, -u_max_i, u_max_i)`` as SymPy expressions (``u`` unchanged without limits)."""
        if self.u_max is None:
            return list(u)
        # 17 digits: the printed limit is the float itself (15, SymPy's default, rounds it)
        return [e if not np.isfinite(U) else sp.Min(sp.Float(U, 17), sp.Max(sp.Float(-U, 17), e))
                for e, U in zip(u, self.u_max)]
