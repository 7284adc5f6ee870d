"""The DFKI double pendulum (idapbc.model.systems.dfki), its flat-YAML reader and ``idapbc import dfki``.

Their equations are typed in again here, in NumPy and SymPy, from their docs/text/dynamics.rst and
src/python/double_pendulum/model/plant.py ("UnderactuatedLecture" formulas), in their coordinates
(q = 0 hanging); nothing below calls the module to get them.  The module's model is compared with
them through the angle mapping q1 = q1_dfki - pi, q2 = q2_dfki.
"""

import os
import stat

import numpy as np
import pytest
import sympy as sp
from scipy.integrate import solve_ivp

from idapbc import Plant, simulate
from idapbc.cli import main
from idapbc.core.flat_yaml import loads_flat_yaml, read_flat_yaml
from idapbc.design.modelfile import load_model
from idapbc.errors import DimensionError, ParameterError, ParameterFileError
from idapbc.model.systems import dfki

DATA = os.path.join(os.path.dirname(__file__), "data", "dfki_model_parameters.yml")
ROBOTS = ("acrobot", "pendubot")


def _file_values(**changes):
    vals = dict(read_flat_yaml(DATA))
    vals.update(changes)
    return vals


def _yaml(values) -> str:
    return "".join(f"{k}: {v!r}\n" for k, v in values.items())


# --------------------------------------------------------------------------- their equations (typed in)

def their_M(x, P):
    c2 = np.cos(x[1])
    h = P["m2"] * P["l1"] * P["r2"]
    m00 = P["I1"] + P["I2"] + P["m2"] * P["l1"] ** 2 + 2 * h * c2 + P["gr"] ** 2 * P["Ir"] + P["Ir"]
    m01 = P["I2"] + h * c2 - P["gr"] * P["Ir"]
    m11 = P["I2"] + P["gr"] ** 2 * P["Ir"]
    return np.array([[m00, m01], [m01, m11]])


def their_dM_dq2(x, P):
    h = P["m2"] * P["l1"] * P["r2"]
    return -h * np.sin(x[1]) * np.array([[2.0, 1.0], [1.0, 0.0]])


def their_C(x, P):
    h, s2 = P["m2"] * P["l1"] * P["r2"], np.sin(x[1])
    return np.array([[-2 * h * s2 * x[3], -h * s2 * x[3]], [h * s2 * x[2], 0.0]])


def their_G(x, P):
    s1, s12 = np.sin(x[0]), np.sin(x[0] + x[1])
    return np.array([-P["m1"] * P["g"] * P["r1"] * s1 - P["m2"] * P["g"] * (P["l1"] * s1 + P["r2"] * s12),
                     -P["m2"] * P["g"] * P["r2"] * s12])


def their_F(x, P):
    qd = x[2:]
    return np.array([P["b1"] * qd[0] + P["cf1"] * np.arctan(100 * qd[0]),
                     P["b2"] * qd[1] + P["cf2"] * np.arctan(100 * qd[1])])


def their_D(robot):
    return np.diag([0.0, 1.0]) if robot == "acrobot" else np.diag([1.0, 0.0])


def their_qdd(x, u, P, robot):
    """Their forward_dynamics: M^-1 (D u - C qd + G - F)."""
    force = their_D(robot) @ u - their_C(x, P) @ x[2:] + their_G(x, P) - their_F(x, P)
    return np.linalg.solve(their_M(x, P), force)


def their_Epot(x, P):
    c1, c12 = np.cos(x[0]), np.cos(x[0] + x[1])
    return -P["m1"] * P["g"] * P["r1"] * c1 - P["m2"] * P["g"] * (P["l1"] * c1 + P["r2"] * c12)


def _states(n, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-np.pi, np.pi, (n, 2)), rng.uniform(-4, 4, (n, 2))])


#: Parameter sets: the identified file, its model_1.1 variant (Ir = b = cf = 0, their leaderboard's
#: simulation) and a heavy rotor, so that the motor terms are not lost in rounding.
SETS = {"model_1.0": {}, "no_motor": {"Ir": 0.0, "b1": 0.0, "b2": 0.0, "cf1": 0.0, "cf2": 0.0},
        "heavy_rotor": {"Ir": 0.004, "gr": 3.0, "b1": 0.05, "cf2": 0.3}}


def _pendulum(robot, which="model_1.0"):
    return dfki.DoublePendulum.from_values(_file_values(**SETS[which]), robot, source=which)


def _numeric(dp):
    """Our M(q), grad V(q), V(q) and the plant's field (q, p, u) at the set's values."""
    s = dp.system
    sub = s.nominal_subs()
    M = sp.lambdify(s.q, s.M.subs(sub), "numpy")
    gV = sp.lambdify(s.q, s.grad_V.subs(sub), "numpy")
    V = sp.lambdify(s.q, s.V.subs(sub), "numpy")
    return (lambda q: np.array(M(*q), float).reshape(2, 2)), (lambda q: np.array(gV(*q), float).ravel()), \
        (lambda q: float(V(*q)))


def _field(plant):
    s = plant.system
    f = sp.lambdify([*s.q, *s.p, *plant.u_symbols, *plant.parameter_symbols], plant.field, "numpy")
    vals = plant.parameter_vector()
    return lambda y, u: np.array(f(*y, *np.atleast_1d(u), *vals), float).ravel()


# --------------------------------------------------------------------------- the file and the reader

def test_the_copied_file_is_their_design_c1_model_1_0():
    vals = dfki.read_parameters(DATA)
    assert vals == dfki.NOMINAL
    assert list(vals) == [k for k, *_ in dfki.KEYS]
    with open(DATA) as fh:
        head = fh.read(600)
    assert "design_C.1/model_1.0/model_parameters.yml" in head and "252bfbec3f8e" in head


def test_reader_reads_numbers_lists_and_comments():
    text = "# c\na: 1\nb: -2.5e-3  # trailing\nc: [1, 2.0, .5]\nd:\n- 3\n- .inf\n\ne: +4\n"
    assert loads_flat_yaml(text) == {"a": 1.0, "b": -0.0025, "c": (1.0, 2.0, 0.5), "d": (3.0, np.inf), "e": 4.0}


@pytest.mark.parametrize("text, words", [
    ("m1: abc\n", "not a number"),
    ("m1: 'abc'\n", "not a number"),
    ("m1:\n  x: 1\n", "nested mappings"),
    ("m1: 1\nm1: 2\n", "given twice"),
    ("m1: !!python/object:os.system 1\n", "tags"),
    ("m1: &a 1\n", "anchors"),
    ("m1: .nan\n", ".nan"),
    ("m1: 1e999\n", "out of range"),
    ("m1: [1, [2]]\n", "nested lists"),
    ("m1: [1,, 2]\n", "empty"),
    ("m1: {a: 1}\n", "mappings"),
    ("m1: |\n  1\n", "multi-line"),
    ("m1:\n", "has no value"),
    ("---\nm1: 1\n", "documents"),
    ("m1:1\n", "a space must follow"),
    ("m1: 1\n\tm2: 2\n", "tabs"),
    ("- 1\n", "no key above"),
    ("m\u00e9: 1\n", "ASCII"),
    ("", "no 'key: value' lines"),
    ("m1: " + "1" * 2000 + "\n", "at most 1000"),
])
def test_reader_refuses_malformed_text_in_one_line(text, words):
    with pytest.raises(ParameterFileError) as exc:
        loads_flat_yaml(text, source="f.yml")
    msg = str(exc.value)
    assert words in msg and "\n" not in msg and msg.startswith("f.yml")


@pytest.mark.parametrize("change, words", [
    ({"m1": None}, "missing key m1"),
    ({"mass": 1.0}, "unknown key 'mass'"),
    ({"m1": -0.5}, "must be > 0"),
    ({"Ir": -1e-5}, "must be >= 0"),
    ({"I2": (0.05, 0.06)}, "must be one number"),
    ({"tl2": -1.0}, "must be >= 0"),
])
def test_parameter_sets_are_validated(tmp_path, change, words):
    vals = _file_values()
    for k, v in change.items():
        if v is None:
            del vals[k]
        else:
            vals[k] = v
    path = tmp_path / "p.yml"
    path.write_text("".join(f"{k}: {list(v) if isinstance(v, tuple) else v!r}\n" for k, v in vals.items()))
    with pytest.raises(ParameterFileError) as exc:
        dfki.load(path, "acrobot")
    assert words in str(exc.value) and "\n" not in str(exc.value)


def test_reader_refuses_what_is_not_a_small_regular_file(tmp_path):
    with pytest.raises(ParameterFileError, match="not a regular file"):
        read_flat_yaml(tmp_path)
    fifo = tmp_path / "fifo.yml"
    os.mkfifo(fifo)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    with pytest.raises(ParameterFileError, match="not a regular file"):  # refused without waiting for a writer
        read_flat_yaml(fifo)
    big = tmp_path / "big.yml"
    big.write_text("# x\n" * 20000)
    with pytest.raises(ParameterFileError, match="at most 65536 bytes"):
        read_flat_yaml(big)
    with pytest.raises(ParameterFileError, match="cannot read"):
        read_flat_yaml(tmp_path / "missing.yml")
    binary = tmp_path / "bin.yml"
    binary.write_bytes(b"m1: \xff\n")
    with pytest.raises(ParameterFileError, match="not UTF-8"):
        read_flat_yaml(binary)


# --------------------------------------------------------------------------- the model against their equations

def test_energy_derivation_is_their_printed_mass_matrix_and_gravity():
    """Symbolic: our M, V in the physical parameters (derived from the energies) and in c1..c5 are
    their M (plant.py) and their G = -grad V at q1_dfki = q1 + pi."""
    q1, q2 = sp.symbols("q1 q2", real=True)
    P = {k: sp.Symbol(k, positive=True) for k in dfki.MODEL_KEYS}
    M, V = dfki.two_link_energy_model(q1, q2, P)
    h = P["m2"] * P["l1"] * P["r2"]
    Ir, gr = P["Ir"], P["gr"]
    theirs = sp.Matrix([
        [P["I1"] + P["I2"] + P["m2"] * P["l1"] ** 2 + 2 * h * sp.cos(q2) + gr ** 2 * Ir + Ir,
         P["I2"] + h * sp.cos(q2) - gr * Ir],
        [P["I2"] + h * sp.cos(q2) - gr * Ir, P["I2"] + gr ** 2 * Ir]])
    assert sp.simplify(M - theirs) == sp.zeros(2, 2)
    qt = q1 + sp.pi  # their shoulder angle
    G = sp.Matrix([-P["m1"] * P["g"] * P["r1"] * sp.sin(qt) - P["m2"] * P["g"] * (P["l1"] * sp.sin(qt)
                                                                                  + P["r2"] * sp.sin(qt + q2)),
                   -P["m2"] * P["g"] * P["r2"] * sp.sin(qt + q2)])
    assert sp.simplify(-sp.Matrix([sp.diff(V, q) for q in (q1, q2)]) - G) == sp.zeros(2, 1)
    c = dfki.dfki_constants(*(P[k] for k in ("m1", "m2", "l1", "r1", "r2", "I1", "I2")))
    Ml, Vl = dfki.lumped_model(q1, q2, {**c, "g": P["g"], "Ir": Ir, "gr": gr})
    assert sp.simplify(Ml - M) == sp.zeros(2, 2) and sp.simplify(Vl - V) == 0


def test_motor_inertia_is_the_two_rotors_kinetic_energy():
    gr, Ir = sp.symbols("gr Ir", positive=True)
    v1, v2 = sp.symbols("v1 v2", real=True)
    assert dfki.rotor_inertia(gr, Ir, v1, v2) == sp.Matrix([[Ir * gr ** 2 + Ir, -Ir * gr], [-Ir * gr, Ir * gr ** 2]])


@pytest.mark.parametrize("which", list(SETS))
@pytest.mark.parametrize("robot", ROBOTS)
def test_mass_matrix_gravity_and_potential_match_theirs(robot, which):
    dp = _pendulum(robot, which)
    P = dict(dp.values)
    M, gradV, V = _numeric(dp)
    for x in _states(50, seed=1):
        q = np.array([x[0] - np.pi, x[1]])  # the documented mapping
        np.testing.assert_allclose(M(q), their_M(x, P), rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(-gradV(q), their_G(x, P), rtol=1e-12, atol=1e-13)
        assert V(q) == pytest.approx(their_Epot(x, P), rel=1e-12, abs=1e-13)


def test_motor_terms_are_absent_when_ir_is_zero():
    with_motor, without = _pendulum("acrobot", "model_1.0").system, _pendulum("acrobot", "no_motor").system
    assert {"Ir", "gr"} <= set(with_motor.parameter_names)
    assert without.parameter_names == ("g", "c1", "c2", "c3", "c4", "c5")
    from idapbc.model.systems.acrobot import acrobot

    # with Ir = 0 the model is idapbc's Acrobot (the same M and V in g, c1..c5)
    assert without.M == acrobot().M and without.V == acrobot().V and without.G == acrobot().G


@pytest.mark.parametrize("which", ["model_1.0", "heavy_rotor"])
@pytest.mark.parametrize("robot", ROBOTS)
def test_plant_field_is_their_forward_dynamics(robot, which):
    """The whole plant (M, Coriolis, gravity, viscous and Coulomb friction, input) against their
    forward_dynamics: qdot = M^-1 p, and qdd = M^-1 (p' - dM/dt qdot) is theirs."""
    dp = _pendulum(robot, which)
    P = dict(dp.values)
    f = _field(dp.plant(u_max=None))
    rng = np.random.default_rng(2)
    for x in _states(40, seed=3):
        u = rng.uniform(-6, 6)
        y = dp.state_from_dfki(x)
        dy = f(y, u)
        np.testing.assert_allclose(dy[:2], x[2:], rtol=1e-12, atol=1e-12)
        Mdot = their_dM_dq2(x, P) * x[3]
        qdd = np.linalg.solve(their_M(x, P), dy[2:] - Mdot @ x[2:])
        uvec = np.array([0.0, u]) if robot == "acrobot" else np.array([u, 0.0])
        np.testing.assert_allclose(qdd, their_qdd(x, uvec, P, robot), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("robot", ROBOTS)
def test_friction_is_theirs(robot):
    dp = _pendulum(robot, "heavy_rotor")
    P = dict(dp.values)
    with_friction, without = _field(dp.plant()), _field(dp.plant(friction=False))
    for x in _states(40, seed=4):
        y = dp.state_from_dfki(x)
        np.testing.assert_allclose(with_friction(y, 0.0)[2:] - without(y, 0.0)[2:], -their_F(x, P),
                                   rtol=1e-10, atol=1e-12)


def test_angle_mapping():
    dp = _pendulum("acrobot")
    hanging, upright = dp.state_from_dfki([0, 0, 0, 0]), dp.state_from_dfki([np.pi, 0, 0, 0])
    np.testing.assert_allclose(hanging, [-np.pi, 0, 0, 0])
    np.testing.assert_allclose(upright, [0, 0, 0, 0], atol=1e-15)
    M, gradV, V = _numeric(dp)
    np.testing.assert_allclose(gradV(upright[:2]), 0, atol=1e-14)  # the upright is an equilibrium
    values = [V(q) for q in _states(200)[:, :2]]
    assert V(hanging[:2]) <= min(values) and V(upright[:2]) >= max(values)
    for x in _states(20, seed=5):
        np.testing.assert_allclose(dp.state_to_dfki(dp.state_from_dfki(x)), x, rtol=1e-12, atol=1e-12)
        y = dp.state_from_dfki(x)
        np.testing.assert_allclose(y[2:], their_M(x, dict(dp.values)) @ x[2:], rtol=1e-13)  # p = M qdot


def test_system_parameters_are_symbols_with_the_file_values():
    s = dfki.double_pendulum("pendubot")
    assert s.G == sp.Matrix([1, 0]) and dfki.double_pendulum("acrobot").G == sp.Matrix([0, 1])
    v = dfki.NOMINAL
    vals = s.values()
    assert vals["c1"] == pytest.approx(v["I1"] + v["m2"] * v["l1"] ** 2, rel=1e-15)
    assert vals["c5"] == pytest.approx(v["m2"] * v["r2"], rel=1e-15)
    assert vals["Ir"] == v["Ir"] and vals["gr"] == v["gr"] and vals["g"] == v["g"]
    assert all(isinstance(sym, sp.Symbol) for sym in s.parameter_symbols)
    assert "252bfbec3f8e" in s.parameter("c1").source


# --------------------------------------------------------------------------- torque limits

def test_torque_limit_is_the_benchmarks_six_newton_metres_for_an_identification_file():
    for robot in ROBOTS:
        dp = dfki.load(DATA, robot)
        assert dp.torque_limits == (10.0, 10.0) and dp.u_max == 6.0
        assert dp.plant().u_max == (6.0,)
        assert dp.plant(u_max=None).u_max is None


def test_torque_limit_of_a_benchmark_file(tmp_path):
    path = tmp_path / "acrobot.yml"
    path.write_text(_yaml(_file_values(tl1=0.0, tl2=5.0)))
    assert dfki.load(path, "acrobot").u_max == 5.0  # the file is for the acrobot: its limit holds
    with pytest.raises(ParameterFileError, match="tl1 = 0: joint 1 is passive .* the acrobot, not the pendubot"):
        dfki.load(path, "pendubot")
    low = tmp_path / "low.yml"
    low.write_text(_yaml(_file_values(tl1=3.0, tl2=3.0)))
    assert dfki.load(low, "pendubot").u_max == 3.0
    assert dfki.load(DATA, "acrobot", u_max=4.0).u_max == 4.0
    with pytest.raises(ParameterError, match="exceeds the limit tl2 = 10"):
        dfki.load(DATA, "acrobot", u_max=11.0)
    with pytest.raises(ParameterError, match="robot must be one of acrobot, pendubot"):
        dfki.load(DATA, "cartpole")


# --------------------------------------------------------------------------- the plant's Coulomb friction in simulation

def _constant_input_controller(robot):
    """A controller whose law is u = 0.3 N m (the zoo Acrobot's or Pendubot's, laws replaced): it
    drives any plant with coordinates q1, q2 and the same G."""
    from zoo_controllers import zoo_controller

    base = zoo_controller(robot, "ida-pbc")
    return base.with_laws(u=sp.Matrix([[0.3]]))


def test_jax_simulation_of_the_plant_with_coulomb_friction_matches_their_equations():
    dp = _pendulum("acrobot", "heavy_rotor")
    P = dict(dp.values)
    ctrl = _constant_input_controller("acrobot")
    x0 = np.array([0.4, -0.3, 0.0, 0.0])  # theirs: near hanging, at rest
    sol = simulate(dp.plant(), ctrl, dp.state_from_dfki(x0), 3.0, samples=31, rtol=1e-10, atol=1e-12)
    assert sol.success
    u = np.array([0.0, 0.3])
    ref = solve_ivp(lambda t, x: np.concatenate([x[2:], their_qdd(x, u, P, "acrobot")]), (0.0, 3.0), x0,
                    method="LSODA", rtol=1e-11, atol=1e-12, t_eval=sol.t)
    assert ref.success
    ours = np.array([dp.state_to_dfki(y) for y in sol.x[:, :4]])
    np.testing.assert_allclose(ours, ref.y.T, atol=1e-6, rtol=0)
    # the same loop without friction is another program (not the cached one): it conserves H - u q2
    free = simulate(dp.plant(friction=False), ctrl, dp.state_from_dfki(x0), 3.0, samples=31, rtol=1e-10,
                    atol=1e-12)
    storage = free.H - 0.3 * free.q[:, 1]
    assert np.abs(storage - storage[0]).max() < 1e-7
    lossy = sol.H - 0.3 * sol.q[:, 1]
    assert lossy[-1] < lossy[0] - 1e-3


def test_c_engine_runs_the_coulomb_plant_like_jax():
    from idapbc.native import toolchain

    if not toolchain.available():
        pytest.skip(f"no C compiler: {toolchain.compiler_problem()}")
    dp = _pendulum("acrobot", "heavy_rotor")
    ctrl = _constant_input_controller("acrobot")
    y0 = dp.state_from_dfki([0.5, 0.2, 0.0, 1.0])
    a = simulate(dp.plant(), ctrl, y0, 2.0, samples=11, engine="jax")  # the reference the C run is checked against
    b = simulate(dp.plant(), ctrl, y0, 2.0, samples=11, engine="c")
    np.testing.assert_allclose(b.x, a.x, rtol=1e-9, atol=1e-11)


def test_plant_coulomb_option_is_off_unless_asked_for():
    s = dfki.double_pendulum("acrobot")
    plain = Plant.of(s, joint_friction=[0.1, 0.2])
    assert not plain.coulomb and not any("coulomb" in n for n in plain.parameter_names)
    assert plain.field == s.vector_field(plain.u_symbols, plain.R_f)
    assert plain.coulomb_slope is None and list(plain.coulomb_friction) == [0.0, 0.0]
    c = Plant.of(s, coulomb_friction=[0.16, 0.12])
    assert c.parameter_names[-3:] == ("friction_coulomb_q1", "friction_coulomb_q2", "friction_coulomb_slope")
    assert c.coulomb_slope == 100.0 and list(c.coulomb_friction) == [0.16, 0.12]
    qdot = s.grad_p_H
    cf1, cf2 = (sp.Symbol(n, nonnegative=True) for n in c.parameter_names[-3:-1])
    slope = sp.Symbol("friction_coulomb_slope", positive=True)
    expected = sp.Matrix([cf1 * sp.atan(slope * qdot[0]), cf2 * sp.atan(slope * qdot[1])])
    assert c.coulomb_force == expected
    same_u = dict(zip(plain.u_symbols, c.u_symbols))  # each plant has its own input dummies
    assert c.field[:2, :] == plain.field[:2, :]
    assert (c.field[2:, :] - (plain.field[2:, :].xreplace(same_u) - expected)).applyfunc(sp.expand) == sp.zeros(2, 1)
    # kept by replace and with_u_max; switched on by its names in values
    assert c.replace(c1=0.06).coulomb and c.with_u_max(6.0).coulomb
    named = Plant.of(s, values={"friction_coulomb_q2": 0.5})
    assert named.coulomb and list(named.coulomb_friction) == [0.0, 0.5]
    with pytest.raises(DimensionError, match="coulomb_friction must have 2 entries"):
        Plant.of(s, coulomb_friction=[0.1])
    with pytest.raises(ParameterError, match="must be >= 0"):
        Plant.of(s, coulomb_friction=[-0.1, 0.0])


# --------------------------------------------------------------------------- idapbc import dfki

@pytest.mark.parametrize("robot", ROBOTS)
def test_imported_model_file_loads_with_the_same_model(tmp_path, capsys, robot):
    out = tmp_path / f"{robot}.toml"
    assert main(["import", "dfki", DATA, "--robot", robot, "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    bundle = load_model(out)
    ours = dfki.load(DATA, robot).system
    s = bundle.system
    assert s.name == f"dfki-{robot}" and s.G == ours.G and s.angles == (True, True)
    assert s.values() == pytest.approx(ours.values(), rel=1e-15)
    rename = {sym: ours.symbol(sym.name) for sym in s.parameter_symbols}
    rename.update(dict(zip(s.q, ours.q)))
    assert sp.simplify(s.M.xreplace(rename) - ours.M) == sp.zeros(2, 2)
    assert sp.simplify(s.V.xreplace(rename) - ours.V) == 0
    text = out.read_text()
    assert "q1 = q1_dfki - pi" in text and "u_max = 6.0 N m" in text and "cf = 0.16, 0.12" in text
    assert "--param friction_coulomb_q1=0.16" in text and "--joint-friction 0.001,0.001" in text


def test_import_without_out_prints_the_file(capsys):
    assert main(["import", "dfki", DATA, "--robot", "pendubot"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("# Written by `idapbc import dfki`") and 'name = "dfki-pendubot"' in out


@pytest.mark.parametrize("args, words", [
    (["import", "dfki", "missing.yml", "--robot", "acrobot"], "cannot read"),
    (["import", "dfki", DATA], "--robot"),
    (["import", "dfki", DATA, "--robot", "cartpole"], "invalid choice"),
    (["import", "dfki", DATA, "--robot", "acrobot", "--u-max", "12"], "exceeds the limit tl2 = 10"),
    (["import", "urdf", DATA], "invalid choice"),
])
def test_import_errors_are_one_line(capsys, args, words):
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("idapbc: error:") and words in err


def test_import_refuses_a_malformed_file_in_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.yml"
    bad.write_text(_yaml(_file_values()) + "extra:\n  nested: 1\n")
    assert main(["import", "dfki", str(bad), "--robot", "acrobot", "--out", str(tmp_path / "m.toml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "line 19: indented keys" in err
    assert not (tmp_path / "m.toml").exists()


# --------------------------------------------------------------------------- what idapbc design says

@pytest.mark.parametrize("which, robot, words", [
    # Ir > 0: det M does not cancel, the matching right-hand side has a q2-dependent denominator
    ("model_1.0", "acrobot", "denominator depends on q2"),
    # Ir = 0 (their leaderboard's model): the Acrobot family's condition fails for these values
    ("no_motor", "acrobot", "(sqrt c2 - sqrt c1)(c4 sqrt c2 - c5 sqrt c1) > 0; here the factors are -0.01301 and 0.01367"),
    # M depends on the unactuated q2: acosta2005, whose characteristics are curved here
    ("model_1.0", "pendubot", "are curved"),
])
def test_idapbc_design_ends_in_a_refusal(tmp_path, capsys, which, robot, words):
    params = tmp_path / "p.yml"
    params.write_text(_yaml(_file_values(**SETS[which])))
    model = tmp_path / "m.toml"
    assert main(["import", "dfki", str(params), "--robot", robot, "--out", str(model)]) == 0
    capsys.readouterr()
    assert main(["design", str(model)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"idapbc: error: no IDA-PBC for dfki-{robot} at q_e = (0, 0)") and words in err


def test_matching_refuses_to_integrate_a_term_with_a_coordinate_denominator():
    from idapbc.design.matching import _integrate_term
    from idapbc.errors import DesignError

    q1, q2 = sp.symbols("q1 q2", real=True)
    with pytest.raises(DesignError, match="denominator depends on q2"):
        _integrate_term(sp.sin(q1 - 2 * q2) / (2 + sp.cos(q2)), sp.Matrix([1, -2]), 0, (q1, q2))
    # a polynomial times a sine still integrates
    phi = _integrate_term(q1 * sp.sin(q2), sp.Matrix([1, 0]), 0, (q1, q2))
    assert sp.simplify(sp.diff(phi, q1) - q1 * sp.sin(q2)) == 0
