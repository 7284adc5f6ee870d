"""MuJoCo plants (optional extra ``idapbc[mujoco]``): import of planar MJCF chains, checked
against MuJoCo's own M and bias forces, refusals, and the closed loop stepped by MuJoCo."""

import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest
import sympy as sp

mujoco = pytest.importorskip("mujoco")
dm_control = pytest.importorskip("dm_control")

import idapbc  # noqa: E402

if hasattr(idapbc, "configure"):
    idapbc.configure()

from idapbc.errors import ModelError  # noqa: E402
from idapbc.model.plants.mujoco import as_acrobot, compare_with_mujoco, load_mjcf  # noqa: E402
from idapbc.model.plants.mujoco_sim import simulate_mujoco  # noqa: E402

SUITE_ACROBOT = os.path.join(os.path.dirname(dm_control.__file__), "suite", "acrobot.xml")

CARTPOLE = """
<mujoco model="cartpole">
  <option timestep="0.002" integrator="RK4"><flag constraint="disable"/></option>
  <worldbody>
    <body name="cart" pos="0 0 1">
      <joint name="slider" type="slide" axis="1 0 0" damping="0.3" armature="0.2"/>
      <geom type="box" size="0.2 0.1 0.05" mass="2"/>
      <body name="pole" pos="0 0 0.05" euler="0 15 0">
        <joint name="hinge" type="hinge" axis="0 1 0" pos="0 0 0" damping="0.02"/>
        <geom type="capsule" fromto="0 0 0 0.1 0 0.8" size="0.03" mass="0.4"/>
      </body>
    </body>
  </worldbody>
  <actuator><motor name="push" joint="slider" gear="5" ctrlrange="-2 2" ctrllimited="true"/></actuator>
</mujoco>
"""


def edited_acrobot(timestep=None, **attrs) -> str:
    """suite/acrobot.xml with upper arm 4 kg and lower arm 4 m (the paper's c1..c5 up to the
    capsule inertias), the elbow torque limit lifted from 2 to 500 N m, and no assets."""
    root = ET.parse(SUITE_ACROBOT).getroot()
    for inc in root.findall("include"):
        root.remove(inc)
    for el in root.iter():
        el.attrib.pop("material", None)
    for g in root.iter("geom"):
        if g.get("name") == "upper_arm":
            g.set("mass", "4")
        if g.get("name") == "lower_arm":
            g.set("fromto", "0 0 0 0 0 4")
    for m in root.iter("motor"):
        m.set("ctrlrange", "-250 250")
    if timestep:
        root.find("option").set("timestep", str(timestep))
    for j in root.iter("joint"):
        for k, v in attrs.get(j.get("name"), {}).items():
            j.set(k, v)
    return ET.tostring(root, encoding="unicode")


def test_suite_acrobot_matches_mujoco_and_the_lagrangian():
    mm = load_mjcf(SUITE_ACROBOT)
    chk = compare_with_mujoco(mm, samples=40, seed=1)
    assert chk["M"] < 1e-9 and chk["bias"] < 1e-9, chk
    assert mm.gear.tolist() == [2.0] and mm.u_limits.tolist() == [[-2.0, 2.0]]
    assert mm.plant.value("friction_shoulder") == 0.05 and mm.plant.value("friction_elbow") == 0.05
    # Standard Acrobot constants from the link masses, lengths and inertias (l1 = 1, lc = 0.5).
    m1, m2 = mm.model.body_mass[1:3]
    I1, I2 = mm.model.body_inertia[1, 0], mm.model.body_inertia[2, 0]
    expect = {"c1": m1 * 0.25 + m2 + I1, "c2": m2 * 0.25 + I2, "c3": m2 * 0.5, "c4": m1 * 0.5 + m2, "c5": m2 * 0.5}
    acro = as_acrobot(mm)
    vals = acro.system.values()
    for k, v in expect.items():
        assert abs(vals[k] - v) < 1e-10, (k, vals[k], v)
    assert vals["c1"] > vals["c2"]  # the geometry the §6.1 constant-Md family cannot stabilise (issue 11)


def test_cartpole_matches_mujoco_and_open_loop_dynamics():
    from scipy.integrate import solve_ivp

    from idapbc.core.lambdify import numpy_function

    mm = load_mjcf(CARTPOLE)
    chk = compare_with_mujoco(mm, samples=40, seed=2)
    assert chk["M"] < 1e-9 and chk["bias"] < 1e-9, chk
    s = mm.system
    assert [v.name for v in s.q] == ["slider", "hinge"] and s.angles == (False, True)
    assert s.G.tolist() == [[1], [0]] and mm.u_limits.tolist() == [[-10.0, 10.0]]
    assert "armature_slider" in s.parameter_names
    # Free motion under a constant push: MuJoCo vs SciPy on the imported plant (damping, gear).
    plant = mm.plant
    u = sp.Symbol("u1", real=True)
    fld = plant.field.subs(dict(zip(plant.u_symbols, [u])))
    f = numpy_function([s.x, [u], plant.parameter_symbols], fld)
    params = plant.parameter_vector()
    d = mujoco.MjData(mm.model)
    d.qpos[:] = [0.1, 2.5]
    d.qvel[:] = [0.0, -1.0]
    mujoco.mj_forward(mm.model, d)
    Mq = np.zeros((2, 2))
    mujoco.mj_fullM(mm.model, d, Mq)
    x0 = np.concatenate([d.qpos, Mq @ d.qvel])
    tau = 3.0
    d.ctrl[:] = tau / mm.gear
    for _ in range(500):
        mujoco.mj_step(mm.model, d)
    ref = solve_ivp(lambda t, y: f(y, [tau], params).ravel(), (0, 500 * mm.timestep), x0, rtol=1e-11, atol=1e-12)
    print("cart-pole free motion, MuJoCo vs SciPy after 1 s:", np.abs(d.qpos - ref.y[:2, -1]).max())
    np.testing.assert_allclose(d.qpos, ref.y[:2, -1], rtol=0, atol=1e-9)


@pytest.mark.parametrize("xml,what", [
    (CARTPOLE.replace('type="hinge" axis="0 1 0"', 'type="ball"'), "'hinge' is a ball joint"),
    (None, "hinge 'elbow' has world axis .* non-planar joint"),
    (CARTPOLE.replace('axis="1 0 0" damping', 'axis="0 1 0" damping'), "slide 'slider' has world axis"),
    (CARTPOLE.replace('damping="0.02"', 'damping="0.02" stiffness="3"'), "'hinge' has stiffness"),
    (CARTPOLE.replace('damping="0.02"', 'damping="0.02" frictionloss="0.1"'), "'hinge' has frictionloss"),
    (CARTPOLE.replace('<motor name="push" joint="slider" gear="5"', '<position name="push" joint="slider" kp="5"'),
     "actuator 'push' is not a direct motor"),
    (CARTPOLE.replace('<flag constraint="disable"/>', '').replace('damping="0.02"', 'damping="0.02" range="-1 1"'),
     "'hinge' has a range limit"),
], ids=["ball", "hinge-off-axis", "slide-off-plane", "stiffness", "frictionloss", "servo", "limit"])
def test_refuses_what_it_cannot_represent(xml, what):
    if xml is None:
        xml = edited_acrobot(elbow={"axis": "0 1 0.2"})
    with pytest.raises(ModelError, match=what):
        load_mjcf(xml)


def test_acrobot_form_refuses_elbow_armature():
    mm = load_mjcf(edited_acrobot(elbow={"armature": "0.1"}))
    assert mm.check["M"] < 1e-9  # the general import carries it ...
    with pytest.raises(ModelError, match="armature 0.1 on joint 'elbow'"):
        as_acrobot(mm)  # ... the paper's M (eq. 55) cannot


def test_mujoco_acrobot_swings_up_and_agrees_with_simulate():
    """Done-when of issue 13: edited suite Acrobot (timestep 1 ms), library controller at the
    MuJoCo timestep: |q| < 1e-2 within 40 s and within 1% of simulate() over the first 5 s."""
    from idapbc.control.controllers import make_controller
    from idapbc.design.acrobot import acrobot_design

    mm = as_acrobot(load_mjcf(edited_acrobot(timestep=0.001)))
    assert mm.check["M"] < 1e-9 and mm.check["bias"] < 1e-9
    design = acrobot_design(mm.system)
    assert design.verify().passed
    ctrl = make_controller("ida-pbc", design)
    x0 = [np.pi, 0.0, 0.0, 0.0]
    ms = simulate_mujoco(mm, ctrl, x0, 40.0)
    assert ms.contacts == 0 and ms.saturated == 0.0
    far = np.nonzero(np.abs(ms.q).max(axis=1) >= 1e-2)[0]
    t_settle = ms.t[far[-1] + 1]
    assert t_settle < 40.0 and np.abs(ms.q[-1]).max() < 1e-2, t_settle
    sol = idapbc.simulate(mm.plant, ctrl, x0, 5.0, samples=501)
    i5 = ms.t <= 5.0 + 1e-9
    q_ref = np.column_stack([np.interp(ms.t[i5], sol.t, sol.q[:, j]) for j in range(2)])
    rel = np.abs(ms.q[i5] - q_ref).max() / np.abs(q_ref).max()
    print(f"MuJoCo acrobot: |q| < 1e-2 from t = {t_settle:.2f} s; max |q - q_simulate| / max |q| over 5 s = "
          f"{rel:.4f}; peak |u| = {np.abs(ms.u).max():.1f} N m")
    assert rel < 0.01, rel
    # The controller at its own, longer period (5 ms ZOH) is further from the continuous loop.
    ms5 = simulate_mujoco(mm, ctrl, x0, 5.0, dt=0.005)
    assert np.allclose(np.diff(ms5.t), 0.005)
    q5 = np.column_stack([np.interp(ms5.t, sol.t, sol.q[:, j]) for j in range(2)])
    rel5 = np.abs(ms5.q - q5).max() / np.abs(q5).max()
    assert rel < rel5 < 0.1, (rel, rel5)
