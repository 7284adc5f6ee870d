"""MuJoCo plants: a planar MJCF chain as a :class:`MechanicalSystem` (MuJoCo in the loop: :mod:`.mujoco_sim`).

:func:`load_mjcf` reads an MJCF (or a compiled ``mujoco.MjModel``) whose joints are hinges
about one common axis n and slides in the plane normal to n, and builds the
port-Hamiltonian model (eqs. 1-2) symbolically:

* the kinematics from the compiled model at ``qpos0``: every body carries a planar rigid
  motion T_b(q) (rotation about n by the sum of its hinge angles, translations by its
  slides), composed joint by joint as MuJoCo's ``mj_kinematics`` does;
* ``M(q) = sum_b m_b J_b^T J_b + I_b J_phi,b^T J_phi,b + diag(armature)`` with J_b the
  Jacobian of the centre of mass and I_b the body's inertia about n, and
  ``V(q) = -sum_b m_b g . c_b(q)``; body masses, inertias about n, armatures and g are named
  parameters, the geometry enters as exact decimals of the compiled values;
* joint damping becomes the plant's joint friction (diagonal R_f, eq. 13), each ``motor``
  actuator a unit column of G (u is the joint torque gear * ctrl) and its torque limits
  ``ctrlrange * gear`` (intersected with ``forcerange``).

Anything this model cannot carry is refused, naming the element: ball and free joints,
hinge axes not parallel to the first hinge, slides out of the plane, joint stiffness,
friction loss, joint limits with constraints enabled, tendons, equality constraints,
gravity compensation and actuators other than direct motors on one joint.  After building,
M is compared with ``mj_fullM`` and grad H with ``qfrc_bias`` at random states (1e-9).

:func:`~idapbc.model.plants.mujoco_sim.simulate_mujoco` closes the loop with ``controller.discrete``:
MuJoCo steps the plant, the controller samples at the MuJoCo timestep or at its own period.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import sympy as sp

from idapbc.core.symbolic import Matrix
from idapbc.errors import ModelError
from idapbc.model.systems.mechanical import MechanicalSystem
from idapbc.model.systems.parameters import Parameter
from idapbc.model.systems.plant import Plant


def _mujoco():
    try:
        import mujoco
    except ImportError:  # pragma: no cover - depends on the extra
        raise ModelError("MuJoCo is not installed; install the extra: pip install 'idapbc[mujoco]'") from None
    return mujoco


def _full_M(mj, model, data, out) -> None:
    """Dense inertia matrix (MuJoCo >= 4: ``mj_fullM(m, d, dst)``; before: ``(m, dst, qM)``)."""
    try:
        mj.mj_fullM(model, data, out)
    except TypeError:  # pragma: no cover - MuJoCo 3
        mj.mj_fullM(model, out, data.qM)


def _exact(x: float) -> sp.Expr:
    """Exact decimal of a compiled geometric value (zero below 1e-12, rounding of quaternions)."""
    x = float(x)
    if abs(x) < 1e-12:
        return sp.S.Zero
    return sp.Rational(repr(round(x, 12)))


def _tidy(e: sp.Expr) -> sp.Expr:
    """Products of sines and cosines of the coordinates as sines/cosines of sums."""
    e = sp.expand(e)
    if e.has(sp.sin, sp.cos):
        e = sp.expand(sp.trigsimp(e))
    return e


def _ident(name: str, fallback: str) -> str:
    return name if name and name.isidentifier() else fallback


@dataclass(frozen=True, eq=False)
class MujocoModel:
    """A compiled MuJoCo model and its port-Hamiltonian twin.

    ``system``: the :class:`MechanicalSystem`; ``plant``: it with the model's values and
    joint damping as friction; ``gear``: per actuator (ctrl = u / gear); ``u_limits``:
    (m, 2) torque limits (+-inf where unlimited); ``qpos_index``/``dof_index`` map the
    coordinates to ``qpos``/``qvel``; ``check``: worst relative errors of M and grad H
    against ``mj_fullM``/``qfrc_bias`` at the verification states.
    """

    model: Any
    system: MechanicalSystem
    plant: Plant
    gear: np.ndarray
    u_limits: np.ndarray
    actuator_names: tuple
    check: dict = field(default_factory=dict)
    source: str = ""

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)


def _name(mj, model, objtype, i, fallback):
    nm = mj.mj_id2name(model, objtype, i)
    return nm if nm else fallback


def load_mjcf(source, *, name: str | None = None, verify_samples: int = 16, seed: int = 0) -> MujocoModel:
    """Build the :class:`MujocoModel` of an MJCF file path, XML string or ``mujoco.MjModel``.

    Raises :class:`ModelError` naming the element the planar PCH model cannot represent,
    or if M / grad H differ from MuJoCo's by more than 1e-9 (relative) at
    ``verify_samples`` random states.
    """
    mj = _mujoco()
    if isinstance(source, mj.MjModel):
        model, where = source, "<MjModel>"
    elif isinstance(source, (str, os.PathLike)) and os.path.exists(source):
        try:
            model = mj.MjModel.from_xml_path(os.fspath(source))
        except ValueError as exc:
            raise ModelError(f"{source}: MuJoCo cannot compile it: {str(exc).splitlines()[0]}") from None
        where = os.fspath(source)
    elif isinstance(source, str) and source.lstrip().startswith("<"):
        try:
            model = mj.MjModel.from_xml_string(source)
        except ValueError as exc:
            raise ModelError(f"MJCF string: MuJoCo cannot compile it: {str(exc).splitlines()[0]}") from None
        where = "<MJCF string>"
    else:
        raise ModelError(f"{source!r} is neither an MJCF file, an MJCF string nor a mujoco.MjModel")
    OBJ = mj.mjtObj
    jt = mj.mjtJoint
    if model.njnt == 0:
        raise ModelError(f"{where}: the model has no joints")
    joint_names = [_name(mj, model, OBJ.mjOBJ_JOINT, j, f"joint {j}") for j in range(model.njnt)]
    for j in range(model.njnt):
        t = int(model.jnt_type[j])
        if t not in (int(jt.mjJNT_HINGE), int(jt.mjJNT_SLIDE)):
            kind = {int(jt.mjJNT_BALL): "ball", int(jt.mjJNT_FREE): "free"}.get(t, str(t))
            raise ModelError(f"{where}: joint {joint_names[j]!r} is a {kind} joint; a planar chain needs hinge "
                             "and slide joints only")
        if model.jnt_stiffness[j] != 0:
            raise ModelError(f"{where}: joint {joint_names[j]!r} has stiffness {model.jnt_stiffness[j]}; springs "
                             "are not imported (remove it or model it in V)")
        dof = model.jnt_dofadr[j]
        if model.dof_frictionloss[dof] != 0:
            raise ModelError(f"{where}: joint {joint_names[j]!r} has frictionloss {model.dof_frictionloss[dof]} "
                             "(Coulomb friction), which the PCH plant cannot represent")
        constraints_on = not (model.opt.disableflags & int(mj.mjtDisableBit.mjDSBL_CONSTRAINT))
        if model.jnt_limited[j] and constraints_on:
            raise ModelError(f"{where}: joint {joint_names[j]!r} has a range limit (a constraint); remove it or "
                             "disable constraints (<flag constraint=\"disable\"/>)")
    if model.nq != model.nv:
        raise ModelError(f"{where}: nq = {model.nq} != nv = {model.nv}; only hinge and slide joints are supported")
    if model.ntendon:
        raise ModelError(f"{where}: tendons are not supported (the model has {model.ntendon})")
    if model.neq:
        raise ModelError(f"{where}: equality constraints are not supported (the model has {model.neq})")
    for b in range(model.nbody):
        if model.body_gravcomp[b] != 0:
            raise ModelError(f"{where}: body {_name(mj, model, OBJ.mjOBJ_BODY, b, str(b))!r} has gravcomp; "
                             "gravity compensation is not imported")

    data = mj.MjData(model)
    data.qpos[:] = model.qpos0
    mj.mj_kinematics(model, data)
    # Plane normal: the first hinge's world axis (else the normal of the slides' plane).
    hinges = [j for j in range(model.njnt) if model.jnt_type[j] == int(jt.mjJNT_HINGE)]
    if hinges:
        n = np.array(data.xaxis[hinges[0]], dtype=float)
    else:
        axes = [np.array(data.xaxis[j]) for j in range(model.njnt)]
        n = np.cross(axes[0], axes[1]) if len(axes) > 1 else np.cross(axes[0], [1.0, 0, 0])
        if np.linalg.norm(n) < 1e-9:
            n = np.cross(axes[0], [0, 1.0, 0])
    n = n / np.linalg.norm(n)
    n = np.where(np.abs(n) < 1e-12, 0.0, n)
    ref = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = ref - n * (ref @ n)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)

    def plane(v):
        return Matrix([_exact(v @ e1), _exact(v @ e2)])

    # Coordinates, one per joint (nq == nv == njnt here).
    names = []
    for j in range(model.njnt):
        nm = _ident(joint_names[j], f"q{j + 1}")
        names.append(nm if nm not in names else f"q{j + 1}")
    q = tuple(sp.Symbol(nm, real=True) for nm in names)
    qpos_of = {j: model.jnt_qposadr[j] for j in range(model.njnt)}
    if sorted(qpos_of.values()) != list(range(model.nq)):  # pragma: no cover - nq == njnt
        raise ModelError(f"{where}: unexpected qpos layout")

    params: list[Parameter] = []
    src = f"MuJoCo model {where}"
    gvec = np.array(model.opt.gravity, dtype=float)
    g_plane = gvec - n * (gvec @ n)
    gnorm = float(np.linalg.norm(g_plane))
    g_sym = None
    if gnorm > 0:
        gp = Parameter("g", gnorm, "m/s^2", "gravitational acceleration (in-plane part of opt.gravity)", src,
                       "positive")
        params.append(gp)
        g_sym = gp.symbol
        g_dir = plane(g_plane / gnorm)

    def rot(phi):
        c, s = sp.cos(phi), sp.sin(phi)
        return Matrix([[c, -s], [s, c]])

    # Planar rigid motion of every body: its rotation phi(q) and the current position O(q) of its
    # origin org; a point rigid to body b with qpos0 position P0 is at org + R(phi) (P0 - org0).
    xpos0 = {b: plane(np.array(data.xpos[b], dtype=float)) for b in range(model.nbody)}
    motion = {0: (sp.S.Zero, xpos0[0])}
    body_joints: dict[int, list[int]] = {}
    for j in range(model.njnt):
        body_joints.setdefault(int(model.jnt_bodyid[j]), []).append(j)
    body_names = [_name(mj, model, OBJ.mjOBJ_BODY, b, f"body{b}") for b in range(model.nbody)]
    M = sp.zeros(model.njnt, model.njnt)
    V = sp.S.Zero
    for b in range(1, model.nbody):
        par = int(model.body_parentid[b])
        phi, org_p = motion[par]
        org = Matrix(org_p + rot(phi) * (xpos0[b] - xpos0[par]))
        for j in body_joints.get(b, []):
            qj = q[j] - _exact(model.qpos0[qpos_of[j]])
            axis = np.array(data.xaxis[j], dtype=float)
            if model.jnt_type[j] == int(jt.mjJNT_HINGE):
                s = float(axis @ n)
                if abs(abs(s) - 1) > 1e-9:
                    raise ModelError(f"{where}: hinge {joint_names[j]!r} has world axis {np.round(axis, 6).tolist()}, "
                                     f"not parallel to the plane normal {np.round(n, 6).tolist()}: a non-planar joint")
                a0 = plane(np.array(data.xanchor[j], dtype=float))
                A = org + rot(phi) * (a0 - xpos0[b])
                phi = phi + int(round(s)) * qj
                org = Matrix(A + rot(phi) * (xpos0[b] - a0))
            else:
                if abs(axis @ n) > 1e-9:
                    raise ModelError(f"{where}: slide {joint_names[j]!r} has world axis {np.round(axis, 6).tolist()}, "
                                     f"out of the plane normal to {np.round(n, 6).tolist()}: a non-planar joint")
                org = Matrix(org + rot(phi) * plane(axis) * qj)
        motion[b] = (phi, org)
        mass = float(model.body_mass[b])
        if mass == 0:
            continue
        bn = _ident(body_names[b], f"body{b}")
        mp = Parameter(f"m_{bn}", mass, "kg", f"mass of body {body_names[b]!r}", src, "positive")
        ximat = np.array(data.ximat[b], dtype=float).reshape(3, 3)
        n_loc = ximat.T @ n
        I_nn = float(n_loc @ (np.array(model.body_inertia[b]) * n_loc))
        params.append(mp)
        c = Matrix(org + rot(phi) * (plane(np.array(data.xipos[b], dtype=float)) - xpos0[b]))
        Jc = Matrix(c.jacobian(q))
        Jphi = Matrix([[sp.diff(phi, qi) for qi in q]])
        M += mp.symbol * Jc.T * Jc
        if I_nn > 1e-15:
            Ip = Parameter(f"I_{bn}", I_nn, "kg m^2", f"inertia of body {body_names[b]!r} about the plane normal",
                           src, "positive")
            params.append(Ip)
            M += Ip.symbol * Jphi.T * Jphi
        if g_sym is not None:
            V += -mp.symbol * g_sym * (g_dir.T * c)[0, 0]
    M = sp.Matrix(M)
    for j in range(model.njnt):
        arm = float(model.dof_armature[model.jnt_dofadr[j]])
        if arm != 0:
            ap = Parameter(f"armature_{names[j]}", arm, "kg m^2" if model.jnt_type[j] == int(jt.mjJNT_HINGE) else "kg",
                           f"armature (rotor inertia) of joint {joint_names[j]!r}", src, "positive")
            params.append(ap)
            M[j, j] += ap.symbol
    M = Matrix(M.applyfunc(_tidy))
    V = _tidy(V)

    # Actuators: direct motors on one joint.
    if model.nu == 0:
        raise ModelError(f"{where}: the model has no actuator, so no input matrix G")
    G = sp.zeros(model.njnt, model.nu)
    gear = np.zeros(model.nu)
    limits = np.full((model.nu, 2), [-np.inf, np.inf])
    act_names = []
    for a in range(model.nu):
        an = _name(mj, model, OBJ.mjOBJ_ACTUATOR, a, f"actuator {a}")
        act_names.append(an)
        if model.actuator_trntype[a] != int(mj.mjtTrn.mjTRN_JOINT):
            raise ModelError(f"{where}: actuator {an!r} does not act on a joint directly; only joint motors map to G")
        if (model.actuator_dyntype[a] != int(mj.mjtDyn.mjDYN_NONE)
                or model.actuator_gaintype[a] != int(mj.mjtGain.mjGAIN_FIXED)
                or model.actuator_biastype[a] != int(mj.mjtBias.mjBIAS_NONE) or model.actuator_gainprm[a, 0] != 1):
            raise ModelError(f"{where}: actuator {an!r} is not a direct motor (position/velocity servos and "
                             "actuator dynamics add terms the input matrix G cannot carry); use <motor>")
        j = int(model.actuator_trnid[a, 0])
        gr = float(model.actuator_gear[a, 0])
        if gr == 0 or np.any(model.actuator_gear[a, 1:] != 0):
            raise ModelError(f"{where}: actuator {an!r} has gear {model.actuator_gear[a].tolist()}; need one non-zero "
                             "scalar gear")
        G[j, a] = 1
        gear[a] = gr
        lo, hi = -np.inf, np.inf
        if model.actuator_ctrllimited[a]:
            r = np.sort(np.array(model.actuator_ctrlrange[a]) * gr)
            lo, hi = r
        if model.actuator_forcelimited[a]:  # forcerange bounds the actuator force, before the gear
            f_lo, f_hi = np.sort(np.array(model.actuator_forcerange[a]) * gr)
            lo, hi = max(lo, f_lo), min(hi, f_hi)
        limits[a] = (lo, hi)
    angles = tuple(bool(model.jnt_type[j] == int(jt.mjJNT_HINGE)) for j in range(model.njnt))
    sysname = name or os.path.splitext(os.path.basename(where))[0].strip("<>").replace(" ", "-")
    system = MechanicalSystem(
        sysname, q, M, V, G, tuple(params), angles=angles,
        description=f"planar chain imported from {where}", source=src)
    damping = np.array([model.dof_damping[model.jnt_dofadr[j]] for j in range(model.njnt)], dtype=float)
    plant = Plant.of(system, joint_friction=damping)
    out = MujocoModel(model, system, plant, gear, limits, tuple(act_names), {}, where)
    if verify_samples:
        chk = compare_with_mujoco(out, samples=verify_samples, seed=seed)
        object.__setattr__(out, "check", chk)
        if max(chk["M"], chk["bias"]) > 1e-9:
            raise ModelError(f"{where}: the imported model differs from MuJoCo's (relative error of M "
                             f"{chk['M']:.2g}, of the bias forces {chk['bias']:.2g}); the MJCF uses a feature this "
                             "importer does not represent")
    return out


def compare_with_mujoco(mm: MujocoModel, *, samples: int = 16, seed: int = 0) -> dict:
    """Worst relative errors of M(q) against ``mj_fullM`` and of ``qdot^T dM/dq qdot``-based bias
    ``Mdot qdot + grad_q H`` against ``qfrc_bias`` at random (q, qdot)."""
    from idapbc.core.lambdify import numpy_function

    mj = _mujoco()
    s = mm.system
    model = mm.model
    data = mj.MjData(model)
    sub = s.nominal_subs()
    Mf = numpy_function([s.q], s.M.subs(sub))
    qd = tuple(sp.Symbol(f"_qd{i}", real=True) for i in range(s.n))
    qdv = Matrix(qd)
    Mdot = sum((sp.diff(s.M, qi) * qdv[i] for i, qi in enumerate(s.q)), sp.zeros(s.n, s.n))
    # p = M qdot: pdot = -grad_q H + tau = Mdot qdot + M qddot, MuJoCo: M qddot = tau - bias.
    gradH = s.grad_q_H.xreplace(dict(zip(s.p, list(s.M * qdv))))
    bias = numpy_function([s.q, qd], (Matrix(Mdot * qdv) + gradH).subs(sub))
    rng = np.random.default_rng(seed)
    worst_M = worst_b = 0.0
    for _ in range(samples):
        qv = rng.uniform(-np.pi, np.pi, s.n)
        vv = rng.uniform(-2, 2, s.n)
        data.qpos[:] = qv
        data.qvel[:] = vv
        mj.mj_forward(model, data)
        full = np.zeros((model.nv, model.nv))
        _full_M(mj, model, data, full)
        worst_M = max(worst_M, float(np.abs(full - Mf(qv)).max() / max(np.abs(full).max(), 1e-300)))
        b = np.asarray(bias(qv, vv)).ravel()
        worst_b = max(worst_b, float(np.abs(b - data.qfrc_bias).max() / max(np.abs(data.qfrc_bias).max(), 1.0)))
    return {"M": worst_M, "bias": worst_b, "samples": samples}


def as_acrobot(mm: MujocoModel, *, samples: int = 32, seed: int = 0) -> MujocoModel:
    """The imported two-link model in the paper's Acrobot form (eqs. 55-56, standard inertia):
    ``M = [[c1 + c2 + 2 c3 cos q2, c2 + c3 cos q2], [c2 + c3 cos q2, c2]]``,
    ``V = g (c4 cos q1 + c5 cos(q1 + q2))`` (up to a constant), with c1..c5 fitted from the
    imported M and V and checked at random states to 1e-10.

    This is the form the §6.1 design (:func:`idapbc.design.acrobot.acrobot_design`) is
    derived for.  Refused, naming the element: armature on the elbow (it makes M22 differ
    from the constant part of M12, which this M cannot carry), centres of mass off the link
    axes (sine terms in V), q = 0 not upright (c4 or c5 not positive), actuation not at the elbow.
    """
    from idapbc.core.lambdify import numpy_function

    s = mm.system
    where = mm.source
    if s.n != 2 or s.m != 1 or list(s.G) != [0, 1]:
        raise ModelError(f"{where}: the Acrobot form needs two joints with one actuator on the second (elbow); "
                         f"got n = {s.n}, G = {s.G.tolist()}")
    sub = s.nominal_subs()
    Mf = numpy_function([s.q], s.M.subs(sub))
    Vf = numpy_function([s.q], s.V.subs(sub))
    M0, Mpi = Mf(np.array([0.0, 0.0])), Mf(np.array([0.0, np.pi]))
    c2 = float(M0[1, 1])
    a12, c3 = float(M0[0, 1] + Mpi[0, 1]) / 2, float(M0[0, 1] - Mpi[0, 1]) / 2
    c1 = float(M0[0, 0] + Mpi[0, 0]) / 2 - c2
    elbow = s.q[1].name
    if abs(a12 - c2) > 1e-10 * max(abs(c2), 1.0):
        arm = s.values().get(f"armature_{elbow}")
        what = f"the armature {arm} on joint {elbow!r}" if arm else "the elbow inertia"
        raise ModelError(f"{where}: {what} makes M22 = {c2:.6g} differ from the constant part of M12 = {a12:.6g}; "
                         "the paper's Acrobot M (eq. 55) cannot carry it (remove the elbow armature)")
    rng = np.random.default_rng(seed)
    Q = rng.uniform(-np.pi, np.pi, (samples, 2))
    basis = np.column_stack([np.ones(samples), np.cos(Q[:, 0]), np.cos(Q.sum(1)), np.sin(Q[:, 0]), np.sin(Q.sum(1))])
    coef, *_ = np.linalg.lstsq(basis, Vf(Q), rcond=None)
    g = s.values().get("g", 9.81)
    c4, c5 = coef[1] / g, coef[2] / g
    if max(abs(coef[3]), abs(coef[4])) > 1e-10 * max(abs(coef[1]), abs(coef[2]), 1.0):
        raise ModelError(f"{where}: V has sine terms ({coef[3]:.3g} sin q1, {coef[4]:.3g} sin(q1 + q2)): a centre of "
                         "mass is off its link axis, which the Acrobot form cannot carry")
    if c4 <= 0 or c5 <= 0:
        raise ModelError(f"{where}: q = 0 is not the upright position (c4 = {c4:.4g}, c5 = {c5:.4g}); the Acrobot form "
                         "needs both links pointing up at qpos = 0")
    src = f"fitted to the MuJoCo model {where}"
    vals = {"g": g, "c1": c1, "c2": c2, "c3": c3, "c4": c4, "c5": c5}
    units = ("m/s^2", "kg m^2", "kg m^2", "kg m^2", "kg m", "kg m")
    texts = ("gravitational acceleration", "inertia constant c1", "inertia constant c2",
             "inertia coupling constant c3", "gravity constant c4 (first link)", "gravity constant c5 (second link)")
    params = tuple(Parameter(k, float(v), u, d, src, "positive") for (k, v), u, d in zip(vals.items(), units, texts))
    gs, c1s, c2s, c3s, c4s, c5s = (p.symbol for p in params)
    q1, q2 = s.q
    M = sp.Matrix([[c1s + c2s + 2 * c3s * sp.cos(q2), c2s + c3s * sp.cos(q2)], [c2s + c3s * sp.cos(q2), c2s]])
    V = gs * (c4s * sp.cos(q1) + c5s * sp.cos(q1 + q2))
    acro = MechanicalSystem(f"{s.name}-acrobot-form", s.q, M, V, s.G, params, angles=(True, True),
                            description=f"Acrobot form (eqs. 55-56) of {where}", source=src)
    Af = numpy_function([acro.q], acro.M.subs(acro.nominal_subs()))
    Avf = numpy_function([acro.q], acro.V.subs(acro.nominal_subs()))
    errM = float(np.abs(Af(Q) - Mf(Q)).max() / np.abs(Mf(Q)).max())
    dV = Avf(Q) - Vf(Q)
    errV = float(np.abs(dV - dV.mean()).max() / max(np.abs(Vf(Q)).max(), 1.0))
    if max(errM, errV) > 1e-10:
        raise ModelError(f"{where}: the model is not of the Acrobot form (relative misfit of M {errM:.2g}, of V "
                         f"{errV:.2g})")
    joint = [v for k, v in mm.plant.value_dict().items() if k.startswith("friction_")]
    plant = Plant.of(acro, joint_friction=joint)
    out = MujocoModel(mm.model, acro, plant, mm.gear, mm.u_limits, mm.actuator_names, {}, where)
    object.__setattr__(out, "check", compare_with_mujoco(out))
    return out
