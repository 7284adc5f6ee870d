"""A run never starts where M(q) is not positive definite: the model's own check covers a
coordinate box (linear coordinates on [-2, 2]), which need not contain x0.  A cart whose mass
17 - q1 is positive on the box but -3 at q1 = 20 is refused there by every path (simulate on
either engine, simulate_batch, the command line's warm plans) with the same one-line reason, and
runs from inside the box."""

import numpy as np
import pytest
import sympy as sp

import idapbc
from idapbc.errors import SimulationInputError
from idapbc.model.systems.definiteness import check_start, start_problem


@pytest.fixture(scope="module")
def cart():
    q1 = sp.Symbol("q1", real=True)
    s = idapbc.MechanicalSystem("shrinking-cart", (q1,), sp.Matrix([[17 - q1]]), sp.Integer(0), sp.Matrix([1]),
                                angles=(False,))
    d = idapbc.IDAPBCDesign(s, sp.Matrix([[1]]), q1 ** 2 / 2, sp.Matrix([[1]]))
    return s, idapbc.IDAPBC(d)


def test_start_problem_decides_with_the_stated_tolerance():
    assert start_problem(np.array([[[2.0]]]), [[0.0]], ["q1"]) is None
    assert "smallest eigenvalue -3" in start_problem(np.array([[[-3.0]]]), [[20.0]], ["q1"])
    # a smallest eigenvalue below PD_RTOL times the size is singular in double precision
    tiny = np.array([[[1.0, 0.0], [0.0, 6.25e-18]]])
    assert "not positive definite" in start_problem(tiny, [[0.0, 0.0]], ["q1", "q2"])
    assert "not finite" in start_problem(np.array([[[np.inf]]]), [[0.0]], ["q1"])


@pytest.mark.parametrize("engine", ["jax", "auto"])
def test_a_start_outside_the_box_is_refused_inside_it_runs(cart, engine):
    s, ctrl = cart
    with pytest.raises(SimulationInputError, match=r"x0: M\(q\) is not positive definite at the start q1 = 20 "
                                                   r"\(smallest eigenvalue -3\)"):
        idapbc.simulate(s, ctrl, [20.0, 0.0], 1.0, engine=engine)
    sol = idapbc.simulate(s, ctrl, [1.5, 0.0], 10.0, engine=engine, samples=11)
    assert sol.success and abs(sol.q[-1, 0]) < abs(sol.q[0, 0])
    with pytest.raises(SimulationInputError, match=r"at the start q1 = 20 .* \(and 1 more start\(s\)\)"):
        idapbc.simulate_batch(s, ctrl, [[1.0, 0.0], [20.0, 0.0], [30.0, 0.0]], 1.0, engine=engine)


def test_parameters_enter_the_start_check():
    m = idapbc.Parameter("m", 1.0, kind="positive")
    q1 = sp.Symbol("q1", real=True)
    s = idapbc.MechanicalSystem("cart", (q1,), sp.Matrix([[m.symbol - q1 ** 2]]), sp.Integer(0), sp.Matrix([1]),
                                (m,), angles=(False,))
    check_start(s, [[0.5]], [1.0])
    with pytest.raises(SimulationInputError, match="q1 = 0.5"):
        check_start(s, [[0.5]], [0.2])


CART_TOML = """version = 1

[system]
name = "shrinking-cart"
coordinates = ["q1"]
angles = [false]
inertia = [["17 - q1"]]
potential = "0"
input = [[1]]

[design]
Md = [["1"]]
Vd = "q1**2/2"
Kv = [["1"]]
q_e = [0]
"""


def test_the_command_line_refuses_the_start_cold_and_warm(tmp_path, capsys):
    from idapbc.cli import main

    path = tmp_path / "cart.toml"
    path.write_text(CART_TOML)
    for engine in ("c", "jax", "c", "jax"):  # the second round reads the stored plans
        code = main(["simulate", str(path), "--x0", "20,0", "--t1", "1", "--engine", engine, "--json"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and err == ("idapbc: error: --x0: M(q) is not positive definite at the start q1 = 20 "
                                     "(smallest eigenvalue -3); start where the inertia matrix is positive definite")
