"""The double pendulum of DFKI's Underactuated Lab (RealAIGym) as an idapbc Acrobot or Pendubot.

The hardware is the open two-link pendulum of github.com/dfki-ric-underactuated-lab/double_pendulum
(read at commit 1e8544e67f3d); it runs as an *acrobot* (elbow actuated) or a *pendubot* (shoulder
actuated).  Its identified parameters are flat YAML files with the 17 keys
``m1 m2 l1 l2 r1 r2 b1 b2 cf1 cf2 g I1 I2 Ir gr tl1 tl2`` (their ``model_parameters.get_dict``),
e.g. ``data/system_identification/identified_parameters/design_C.1/model_1.0/model_parameters.yml``,
whose values are the nominal values here (:data:`NOMINAL`).  Their equations of motion are
``M qdd + C qd - G + F = D u`` (docs/text/dynamics.rst; ``DoublePendulumPlant`` in
src/python/double_pendulum/model/plant.py and ``SymbolicDoublePendulum`` in symbolic_plant.py, the
"UnderactuatedLecture" formulas).  M and V are derived below from the kinetic and potential energy
(SymPy, :func:`two_link_energy_model`, in the physical parameters) and written in the constants
g, c1..c5 of idapbc's two-link arms (:func:`dfki_constants`; the model of
:func:`idapbc.model.systems.acrobot.two_link_model`) plus the motors' Ir and gr; tests/test_dfki.py checks
that both forms agree symbolically, and types their M, G, C and F in again and compares on random
states.  The lumped constants keep the symbolic design tractable: ``idapbc design`` cancels
``det M`` against the direction row of the matching equation in c1..c5, not in m1, m2, l1, r1, r2,
I1, I2 (where the square roots of products of sums stay unsimplified).

Notes: the conventions, and what idapbc does with each
---------------------------------------------------------

1. **Angles.**  Theirs are "measured from the free hanging position" (dynamics.rst): the elbow of
   link 1 is at ``(l1 sin q1, -l1 cos q1)`` (``forward_kinematics``), and the leaderboard's goal is
   ``[pi, 0, 0, 0]`` (leaderboard/*/simulation_v2/sim_parameters.py).  idapbc's two-link arms
   (:mod:`idapbc.model.systems.acrobot`) measure q1 from the upright.  The mapping is
   ``q1 = q1_dfki - pi``, ``q2 = q2_dfki`` (the elbow angle relative to link 1 in both, same sense of
   rotation), velocities and torques unchanged, ``p = M(q) qdot``
   (:meth:`DoublePendulum.state_from_dfki`, :meth:`DoublePendulum.state_to_dfki`).
2. **Link inertias about the joints.**  Their M11 = I1 + I2 + m2 l1^2 + 2 m2 l1 r2 cos q2 and
   M22 = I2 (without motors) have no m1 r1^2 or m2 r2^2: I1 is link 1's inertia about the shoulder
   axis, I2 link 2's about the elbow axis (their comment in ``symbolic_mass_matrix``: "center at
   rotation point").  The URDF files beside the parameter files write the same numbers as inertias
   at the centres of mass; the equations, which their simulators integrate, are followed here.
3. **Motor inertia.**  Their M adds ``Ir [[gr^2 + 1, -gr], [-gr, gr^2]]`` (plant.py
   ``mass_matrix``): in M11 ``gr^2 Ir + Ir``, off the diagonal ``-gr Ir``, in M22 ``gr^2 Ir``, for
   both robots (both motors are mounted whichever is driven).  It is the kinetic energy of two
   rotors of inertia Ir, the shoulder's spinning at ``gr q1dot`` and the elbow's, carried by link 1,
   at ``q1dot - gr q2dot`` (:func:`rotor_inertia`).  Ir is the rotor's inertia before the gear.
   Their leaderboard simulations set Ir, b and cf to 0 (sim_parameters.py; the files of their
   "model_x.1" ids, e.g. design_C.1/model_1.1, are these simplified sets): with ``Ir = 0`` the model
   here has no motor term and no Ir, gr symbols, and is exactly idapbc's Acrobot or Pendubot
   model in c1..c5.  With ``Ir > 0``, ``M12 - M22 = -(gr^2 + gr) Ir`` is no longer zero, and the
   constant-Md matching equation of ``idapbc design`` has a right-hand side with a q2-dependent
   denominator (docs/systems/dfki-double-pendulum.md).
4. **Friction.**  ``F_i = b_i qdot_i + cf_i atan(100 qdot_i)`` on each joint (dynamics.rst, friction
   vector; ``coulomb_vector``), on the left of the manipulator equation, i.e. opposing the joint
   velocity.  In idapbc it is plant friction (:meth:`DoublePendulum.plant`): b the diagonal joint
   friction, cf the smoothed Coulomb friction of :class:`~idapbc.model.systems.plant.Plant` with slope 100.
   Note ``cf atan(100 qdot)`` tends to ``(pi/2) cf``, not cf.  On the unactuated joint both are
   unmatched; the controller's model carries neither.
5. **Torque limits.**  tl1, tl2 in an identification file (10 N m for design C.1, the motors' limit,
   also the URDF's ``effort``) are not the benchmark's: RealAIGym limits the driven joint to
   :data:`BENCHMARK_TORQUE_LIMIT` = 6 N m (``set_torque_limit([0.0, 6.0])`` for the acrobot,
   ``[6.0, 0.0]`` for the pendubot, leaderboard/*/simulation_v2/sim_parameters.py).  Their benchmark
   files mark the passive joint with tl = 0 (data/benchmarks/.../model_parameters.yml), and their
   plant takes a zero limit to mean "not actuated".  So :attr:`DoublePendulum.u_max` is the file's
   limit of the driven joint when the file is for that robot (the other joint's tl is 0), else
   min(6 N m, that limit); it is the plant's ``u_max``.
6. **Lumped constants.**  ``c1 = I1 + m2 l1^2``, ``c2 = I2``, ``c3 = m2 l1 r2``,
   ``c4 = m1 r1 + m2 l1``, ``c5 = m2 r2`` (:func:`dfki_constants`): Spong's constants of
   :func:`idapbc.model.systems.acrobot.two_link_constants` with the inertias about the centres of mass
   ``I1 - m1 r1^2`` and ``I2 - m2 r2^2``.
7. **Parameters not in M or V.**  l2 enters only the kinematics; b, cf and tl are plant properties.
   They are kept in :attr:`DoublePendulum.values`, not as symbols of the model.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cache, cached_property

import numpy as np
import sympy as sp

from idapbc.errors import ModelError, ParameterError, ParameterFileError
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter, check_value
from idapbc.model.systems.plant import Plant

__all__ = ["ROBOTS", "KEYS", "NOMINAL", "NOMINAL_SOURCE", "BENCHMARK_TORQUE_LIMIT", "DoublePendulum",
           "double_pendulum", "load", "loads", "read_parameters", "two_link_energy_model", "rotor_inertia",
           "dfki_constants", "lumped_model", "CONSTANTS", "MODEL_KEYS"]

#: The configurations and the joint each one drives (1: shoulder, 2: elbow).
ROBOTS = {"acrobot": 2, "pendubot": 1}

#: The keys of a DFKI parameter file: (key, unit, kind, description).  Kinds as in
#: :class:`~idapbc.model.systems.parameters.Parameter`; ``limit``: > 0 or .inf, or 0 for a passive joint.
KEYS = (
    ("m1", "kg", "positive", "mass of link 1"),
    ("m2", "kg", "positive", "mass of link 2"),
    ("l1", "m", "positive", "length of link 1 (shoulder to elbow)"),
    ("l2", "m", "positive", "length of link 2"),
    ("r1", "m", "positive", "shoulder to the centre of mass of link 1"),
    ("r2", "m", "positive", "elbow to the centre of mass of link 2"),
    ("b1", "N m s/rad", "nonnegative", "viscous friction of the shoulder"),
    ("b2", "N m s/rad", "nonnegative", "viscous friction of the elbow"),
    ("cf1", "N m", "nonnegative", "Coulomb friction of the shoulder (cf1 atan(100 q1dot))"),
    ("cf2", "N m", "nonnegative", "Coulomb friction of the elbow (cf2 atan(100 q2dot))"),
    ("g", "m/s^2", "positive", "gravitational acceleration"),
    ("I1", "kg m^2", "positive", "inertia of link 1 about the shoulder axis"),
    ("I2", "kg m^2", "positive", "inertia of link 2 about the elbow axis"),
    ("Ir", "kg m^2", "nonnegative", "rotor inertia of each motor, before the gear"),
    ("gr", "1", "positive", "gear ratio of each motor"),
    ("tl1", "N m", "limit", "torque limit of the shoulder motor (0: passive)"),
    ("tl2", "N m", "limit", "torque limit of the elbow motor (0: passive)"),
)
_KEY_NAMES = tuple(k for k, *_ in KEYS)
#: The physical parameters M and V depend on (:func:`two_link_energy_model`).
MODEL_KEYS = ("m1", "m2", "l1", "r1", "r2", "I1", "I2", "Ir", "gr", "g")
#: The lumped constants of the model, with their units and definitions (:func:`dfki_constants`).
CONSTANTS = (
    ("c1", "kg m^2", "I1 + m2 l1^2: shoulder inertia of link 1 with link 2's mass at the elbow"),
    ("c2", "kg m^2", "I2: inertia of link 2 about the elbow"),
    ("c3", "kg m^2", "m2 l1 r2: inertia coupling"),
    ("c4", "kg m", "m1 r1 + m2 l1: gravity constant of link 1"),
    ("c5", "kg m", "m2 r2: gravity constant of link 2"),
)

#: Where :data:`NOMINAL` comes from.
NOMINAL_SOURCE = ("DFKI double_pendulum data/system_identification/identified_parameters/design_C.1/"
                  "model_1.0/model_parameters.yml at commit 252bfbec3f8e")
#: The identified parameters of design C.1, model 1.0 (the file of :data:`NOMINAL_SOURCE`).
NOMINAL = {
    "m1": 0.5234602302310271, "m2": 0.6255677234174437, "l1": 0.2, "l2": 0.3, "r1": 0.2,
    "r2": 0.25569305436052964, "b1": 0.001, "b2": 0.001, "cf1": 0.16, "cf2": 0.12, "g": 9.81,
    "I1": 0.031887199591513114, "I2": 0.05086984812807257, "Ir": 6.287203962819607e-05, "gr": 6.0,
    "tl1": 10.0, "tl2": 10.0,
}
#: RealAIGym's limit on the driven joint, N m (leaderboard/{acrobot,pendubot}/simulation_v2/sim_parameters.py).
BENCHMARK_TORQUE_LIMIT = 6.0
#: Slope of their smoothed Coulomb friction ``cf atan(100 qdot)`` (dynamics.rst).
COULOMB_SLOPE = 100.0


def _check_robot(robot) -> str:
    if robot not in ROBOTS:
        raise ParameterError(f"robot must be one of {', '.join(ROBOTS)}, got {robot!r:.40}")
    return robot


def _validated(values: Mapping, where: str) -> dict[str, float]:
    """The 17 values of a parameter set, checked: every key present, no other, each of its kind."""
    if not isinstance(values, Mapping):
        raise ParameterFileError(f"{where}: expected a mapping key -> number, got {type(values).__name__}")
    unknown = [k for k in values if k not in _KEY_NAMES]
    if unknown:
        raise ParameterFileError(f"{where}: unknown key {unknown[0]!r:.40}; a DFKI parameter file has the keys "
                                 f"{', '.join(_KEY_NAMES)}")
    missing = [k for k in _KEY_NAMES if k not in values]
    if missing:
        raise ParameterFileError(f"{where}: missing key{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
                                 f"(a DFKI parameter file has all of {', '.join(_KEY_NAMES)})")
    out = {}
    for key, _unit, kind, _ in KEYS:
        value = values[key]
        if isinstance(value, tuple):
            raise ParameterFileError(f"{where}: {key} must be one number, got a list")
        try:
            if kind == "limit":
                value = float(value)
                if math.isnan(value) or value < 0 or value == -math.inf:
                    raise ParameterError(f"parameter {key}: must be >= 0 (0: passive joint, .inf: no limit), "
                                         f"got {value}")
            else:
                value = check_value(key, value, kind)
        except (ParameterError, TypeError, ValueError) as exc:
            raise ParameterFileError(f"{where}: {exc}") from None
        out[key] = value
    return out


def read_parameters(path: str | os.PathLike) -> dict[str, float]:
    """The 17 parameters of a DFKI ``model_parameters.yml``, validated (one-line
    :class:`~idapbc.errors.ParameterFileError` otherwise); read by :func:`idapbc.core.flat_yaml.read_flat_yaml`."""
    from idapbc.core.flat_yaml import read_flat_yaml

    values = read_flat_yaml(path)
    return _validated(values, os.fsdecode(os.fspath(path)))


def rotor_inertia(gr, Ir, v1: sp.Symbol, v2: sp.Symbol) -> sp.Matrix:
    """The motors' share of M: the Hessian in (v1, v2) = qdot of the rotors' kinetic energy
    ``Ir (gr v1)^2 / 2 + Ir (v1 - gr v2)^2 / 2``, i.e. ``Ir [[gr^2 + 1, -gr], [-gr, gr^2]]``, the terms
    their ``mass_matrix`` (plant.py, "UnderactuatedLecture") adds to M."""
    energy = Ir * (gr * v1) ** 2 / 2 + Ir * (v1 - gr * v2) ** 2 / 2
    return sp.hessian(energy, (v1, v2)).applyfunc(sp.expand)


def two_link_energy_model(q1: sp.Symbol, q2: sp.Symbol, sym: Mapping[str, sp.Expr]) -> tuple[sp.Matrix, sp.Expr]:
    """M(q) and V(q) of the DFKI double pendulum in idapbc's coordinates (q1 from the upright, q2 the
    elbow angle relative to link 1), derived from its energies.

    With ``e(a) = (-sin a, cos a)`` (the upright direction turned by a; their ``(sin, -cos)`` at
    ``a + pi``) the centre of mass of link 1 is at ``r1 e(q1)`` and that of link 2 at
    ``l1 e(q1) + r2 e(q1 + q2)``.  Link 1 turns about the shoulder (inertia I1 about it), link 2 is a
    mass m2 at its centre of mass with inertia ``I2 - m2 r2^2`` about it (I2 is about the elbow,
    note 2 of the module), and :func:`rotor_inertia` adds the motors.  Then ``M = d^2 T / d qdot^2``
    and ``V = g (m1 y1 + m2 y2)`` with y the heights; this is their M and ``G = -grad V`` at
    ``q1_dfki = q1 + pi`` (tests/test_dfki.py).
    """
    m1, m2, l1, r1, r2, I1, I2, Ir, gr, g = (sym[k] for k in MODEL_KEYS)
    v1, v2 = sp.Dummy("v1", real=True), sp.Dummy("v2", real=True)

    def e(a):
        return sp.Matrix([-sp.sin(a), sp.cos(a)])

    c2 = l1 * e(q1) + r2 * e(q1 + q2)
    vel2 = c2.jacobian([q1, q2]) * sp.Matrix([v1, v2])
    T = (I1 * v1 ** 2 + m2 * (vel2.T * vel2)[0, 0] + (I2 - m2 * r2 ** 2) * (v1 + v2) ** 2) / 2
    M_links = sp.hessian(T, (v1, v2)).applyfunc(lambda x: sp.expand(sp.trigsimp(sp.expand(x))))
    M = (M_links + rotor_inertia(gr, Ir, v1, v2)).applyfunc(sp.expand)
    V = sp.expand(g * (m1 * (r1 * e(q1))[1] + m2 * c2[1]))
    return M, V


def dfki_constants(m1, m2, l1, r1, r2, I1, I2) -> dict:
    """c1..c5 of the DFKI double pendulum (numbers or SymPy expressions; note 6 of the module):
    :func:`~idapbc.model.systems.acrobot.two_link_constants` with lc = r and the inertias about the
    centres of mass ``I1 - m1 r1^2``, ``I2 - m2 r2^2`` (theirs are about the joints)."""
    from idapbc.model.systems.acrobot import two_link_constants

    return two_link_constants(m1, m2, l1, r1, r2, I1 - m1 * r1 ** 2, I2 - m2 * r2 ** 2)


def lumped_model(q1: sp.Symbol, q2: sp.Symbol, sym: Mapping[str, sp.Expr]) -> tuple[sp.Matrix, sp.Expr]:
    """M(q) and V(q) in g, c1..c5 (:func:`idapbc.model.systems.acrobot.two_link_model`) plus, when ``sym``
    has ``Ir`` and ``gr``, the motors' :func:`rotor_inertia`."""
    from idapbc.model.systems.acrobot import two_link_model

    params = tuple(Parameter(k, 1.0) for k in ("g", "c1", "c2", "c3", "c4", "c5"))
    M, V = two_link_model(q1, q2, params)
    M, V = M.xreplace({p.symbol: sym[p.name] for p in params}), V.xreplace({p.symbol: sym[p.name] for p in params})
    if "Ir" in sym:
        M = (M + rotor_inertia(sym["gr"], sym["Ir"], sp.Dummy("v1"), sp.Dummy("v2"))).applyfunc(sp.expand)
    return M, V


@cache
def _system(robot: str, values: tuple, source: str) -> MechanicalSystem:
    vals = dict(values)
    q1, q2 = sp.symbols("q1 q2", real=True)
    consts = dfki_constants(*(vals[k] for k in ("m1", "m2", "l1", "r1", "r2", "I1", "I2")))
    units = {k: (u, kind, d) for k, u, kind, d in KEYS}
    derived = f"derived from {source} by dfki_constants"
    plist = [Parameter("g", vals["g"], units["g"][0], units["g"][2], f"{source}: g", "positive")]
    plist += [Parameter(name, consts[name], unit, text, derived, "positive") for name, unit, text in CONSTANTS]
    if vals["Ir"] != 0:  # Ir = 0 (their leaderboard's setting): no motor term, idapbc's two-link model exactly
        plist += [Parameter(k, vals[k], units[k][0], units[k][2], f"{source}: {k}", units[k][1]) for k in ("Ir", "gr")]
    params = tuple(plist)
    M, V = lumped_model(q1, q2, {p.name: p.symbol for p in params})
    joint = ROBOTS[robot]
    G = sp.Matrix([0, 1]) if joint == 2 else sp.Matrix([1, 0])
    where = "elbow" if joint == 2 else "shoulder"
    system = MechanicalSystem(
        f"dfki-{robot}", (q1, q2), M, V, G, params, angles=(True, True),
        description=(f"DFKI double pendulum as the {robot} ({where} actuated); q = 0 upright, "
                     "q1 = q1_dfki - pi, q2 = q2_dfki"),
        source=f"dfki-ric-underactuated-lab/double_pendulum plant equations; parameters {source}")
    system.check_inertia()
    return system


@dataclass(frozen=True)
class DoublePendulum:
    """One DFKI parameter set in one configuration: the model, the plant and the torque limit.

    Build it with :func:`load` (a file) or :meth:`from_values`.  ``values`` holds all 17 parameters
    (``(key, value)`` pairs in the order of :data:`KEYS`), ``source`` where they come from, and
    ``u_max`` the limit on the driven joint (note 5 of the module).
    """

    robot: str
    values: tuple
    source: str
    u_max: float

    @classmethod
    def from_values(cls, values: Mapping[str, float], robot: str, *, source: str = "user values",
                    u_max: float | None = None) -> DoublePendulum:
        """From a mapping of the 17 keys (:data:`KEYS`); ``u_max`` overrides the limit of note 5 (it
        must be > 0 and at most the file's limit of the driven joint)."""
        robot = _check_robot(robot)
        vals = _validated(values, source)
        joint = ROBOTS[robot]
        own, other = vals[f"tl{joint}"], vals[f"tl{3 - joint}"]
        if own == 0:
            other_robot = next(r for r, j in ROBOTS.items() if j != joint)
            raise ParameterFileError(f"{source}: tl{joint} = 0: joint {joint} is passive in this parameter set, "
                                     f"so it describes the {other_robot}, not the {robot}")
        default = own if other == 0 else min(BENCHMARK_TORQUE_LIMIT, own)
        if u_max is None:
            u_max = default
        else:
            u_max = check_value("u_max", u_max, "positive")
            if u_max > own:
                raise ParameterError(f"u_max = {u_max:g} N m exceeds the limit tl{joint} = {own:g} N m of {source}")
        out = cls(robot, tuple((k, vals[k]) for k in _KEY_NAMES), source, float(u_max))
        try:
            out.system  # noqa: B018 - built now, so that a set with an indefinite M is refused here
        except ModelError as exc:
            raise ParameterFileError(f"{source}: {exc}") from None
        return out

    def value(self, key: str) -> float:
        for k, v in self.values:
            if k == key:
                return v
        raise ParameterError(f"no DFKI parameter {key!r}; known: {', '.join(_KEY_NAMES)}")

    @property
    def actuated_joint(self) -> int:
        """1 (shoulder, pendubot) or 2 (elbow, acrobot)."""
        return ROBOTS[self.robot]

    @property
    def torque_limits(self) -> tuple[float, float]:
        """(tl1, tl2) as the parameter set gives them."""
        return self.value("tl1"), self.value("tl2")

    @cached_property
    def system(self) -> MechanicalSystem:
        """The model: M(q), V(q) in the symbols g, c1..c5 and, unless Ir = 0, Ir and gr (nominal values
        from this set, :func:`dfki_constants`), G the driven joint's column."""
        vals = tuple((k, self.value(k)) for k in MODEL_KEYS)
        return _system(self.robot, vals, self.source)

    def plant(self, *, friction: bool = True, u_max: float | None | bool = True) -> Plant:
        """The simulated plant: joint friction b1, b2 and Coulomb friction cf1, cf2 (slope 100) unless
        ``friction=False``; input limit :attr:`u_max` (``u_max=None``: unlimited, a number: that limit)."""
        limit = self.u_max if u_max is True else (None if u_max is None or u_max is False else u_max)
        if not friction:
            return Plant.of(self.system, u_max=limit)
        return Plant.of(self.system, joint_friction=[self.value("b1"), self.value("b2")],
                        coulomb_friction=[self.value("cf1"), self.value("cf2")], coulomb_slope=COULOMB_SLOPE,
                        u_max=limit)

    @cached_property
    def _mass(self):
        f = sp.lambdify(list(self.system.q), self.system.M.subs(self.system.nominal_subs()), "numpy")
        return lambda q: np.array(f(*q), dtype=float).reshape(2, 2)

    def state_from_dfki(self, x: Sequence[float]) -> np.ndarray:
        """idapbc's (q1, q2, p1, p2) of their state (q1, q2, q1dot, q2dot): ``q1 - pi``, q2 and ``M(q) qdot``."""
        xa = np.asarray(x, dtype=float).reshape(4)
        q = np.array([xa[0] - np.pi, xa[1]])
        return np.concatenate([q, self._mass(q) @ xa[2:]])

    def state_to_dfki(self, y: Sequence[float]) -> np.ndarray:
        """Their (q1, q2, q1dot, q2dot) of idapbc's (q1, q2, p1, p2): ``q1 + pi``, q2 and ``M(q)^-1 p``."""
        ya = np.asarray(y, dtype=float).reshape(4)
        return np.concatenate([[ya[0] + np.pi, ya[1]], np.linalg.solve(self._mass(ya[:2]), ya[2:])])


def load(path: str | os.PathLike, robot: str, *, u_max: float | None = None) -> DoublePendulum:
    """The :class:`DoublePendulum` of a DFKI ``model_parameters.yml`` in the configuration ``robot``."""
    from idapbc.core.flat_yaml import read_text

    robot = _check_robot(robot)
    return loads(read_text(path), robot, source=os.fsdecode(os.fspath(path)), u_max=u_max)


def loads(text: str, robot: str, *, source: str = "<string>", u_max: float | None = None) -> DoublePendulum:
    """:func:`load` of the text of a parameter file; ``source`` names it in messages and in the parameters."""
    from idapbc.core.fileio import safe_text
    from idapbc.core.flat_yaml import loads_flat_yaml

    robot = _check_robot(robot)
    source = safe_text(source).replace("\n", "\\n")  # it ends up in messages and in written files
    values = _validated(loads_flat_yaml(text, source=source), source)
    return DoublePendulum.from_values(values, robot, source=source, u_max=u_max)


@cache
def double_pendulum(robot: str = "acrobot") -> MechanicalSystem:
    """The model of DFKI's design C.1, model 1.0 (:data:`NOMINAL`) as the ``acrobot`` or ``pendubot``."""
    return DoublePendulum.from_values(NOMINAL, _check_robot(robot), source=NOMINAL_SOURCE).system
