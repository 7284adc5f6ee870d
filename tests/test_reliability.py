"""Every bad input we know of, the error it gets, and the table of docs/reliability.md.

Run ``python tests/test_reliability.py`` to regenerate docs/reliability.md from these cases;
the test below fails when the document misses a case.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from idapbc import (  # noqa: E402
    CertificationError,
    DesignError,
    DimensionError,
    ExpressionTypeError,
    GainError,
    IDAPBCDesign,
    MatchingError,
    MechanicalSystem,
    ModelError,
    Parameter,
    ParameterError,
    ParametrisationError,
    Plant,
    SimulationInputError,
    Status,
    simulate,
)
from idapbc.control.controllers import IDAPBC, AdaptiveFriction, AdaptivePotential, make_controller  # noqa: E402
from idapbc.control.controllers.parametrisation import linear_parametrisation  # noqa: E402
from idapbc.design.acrobot import acrobot_design  # noqa: E402
from idapbc.design.disk_on_disk import disk_on_disk_design  # noqa: E402
from idapbc.design.matching import solve_potential_matching  # noqa: E402
from idapbc.model.systems.acrobot import acrobot  # noqa: E402

q1, q2 = sp.symbols("q1 q2", real=True)
A = Parameter("a", 2.0, "kg", kind="positive")
X0 = [np.pi, 0.0, 0.0, 0.0]


def toy(**kw):
    args = dict(M=sp.Matrix([[A.symbol, 0], [0, 1]]), V=sp.cos(q1), G=sp.Matrix([0, 1]), parameters=(A,))
    args.update(kw)
    return MechanicalSystem("toy", (q1, q2), args["M"], args["V"], args["G"], args["parameters"])


def acro():
    return acrobot_design()


def _design(**kw):
    d = acro()
    args = dict(Md=d.Md, Vd=d.Vd, Kv=d.Kv, q_e=None, parameters=d.parameters)
    args.update(kw)
    return IDAPBCDesign(d.system, args["Md"], args["Vd"], args["Kv"], q_e=args["q_e"], parameters=args["parameters"])


def _status(fn):
    """Run a simulation that must *not* raise and return its status and message as the 'error'."""
    sol = fn()
    return sol.status, sol.message


# (id, what the user did, callable, expected exception class or Status, message fragment)
CASES = [
    ("M-asymmetric", "inertia matrix not symmetric", lambda: toy(M=sp.Matrix([[1, q1], [0, 1]])),
     ModelError, "not symmetric"),
    ("M-indefinite", "inertia matrix not positive definite at sampled q",
     lambda: toy(M=sp.Matrix([[sp.cos(q1), 0], [0, 1]])).check_inertia(), ModelError, "not positive definite"),
    ("M-shape", "3x3 inertia matrix for 2 coordinates", lambda: toy(M=sp.eye(3)), DimensionError, "must be 2x2"),
    ("G-rank", "input matrix without full column rank", lambda: toy(G=sp.Matrix([[0, 0], [1, 1]])), ModelError,
     "full column rank"),
    ("G-state", "input matrix G(q) losing rank at some q", lambda: toy(G=sp.Matrix([0, q1])), ModelError,
     "must have rank 1"),
    ("V-undeclared", "potential uses an undeclared symbol", lambda: toy(V=sp.Symbol("b") * sp.cos(q1)), ModelError,
     "undeclared symbol 'b'"),
    ("V-string", "potential given as a string", lambda: toy(V="cos(q1)"), ExpressionTypeError, "string"),
    ("param-duplicate", "two parameters with one name", lambda: toy(parameters=(A, A)), ParameterError, "duplicate"),
    ("param-negative-mass", "negative mass", lambda: Parameter("m", -1.0, "kg", kind="positive"), ParameterError,
     "must be > 0"),
    ("param-nan", "NaN parameter value", lambda: Parameter("m", float("nan")), ParameterError, "not finite"),
    ("plant-unknown", "unknown plant parameter name", lambda: Plant.of(acrobot(), values={"c9": 1.0}),
     ParameterError, "no parameter 'c9'"),
    ("plant-friction-negative", "negative friction", lambda: Plant.of(acrobot(), friction=-1.0), ParameterError,
     "must be >= 0"),
    ("plant-indefinite-M", "true parameters making M indefinite (c3^2 > c1 c2)",
     lambda: Plant.of(acrobot(), values={"c3": 5.0}), ModelError, "not positive definite"),
    ("plant-friction-shape", "joint friction of the wrong length", lambda: Plant.of(acrobot(), joint_friction=[1.0]),
     DimensionError, "must have 2 entries"),
    ("design-Md", "Md not positive definite (controller refuses the design)",
     lambda: IDAPBC(IDAPBCDesign(toy(G=sp.eye(2)), sp.Matrix([[1, 2], [2, 1]]), q1 ** 2 + q2 ** 2,
                                 sp.eye(2))), DesignError, "Md positive definite"),
    ("design-Kv", "negative damping gain Kv", lambda: IDAPBC(_design(Kv=sp.Matrix([[-1.0]]))), DesignError,
     "Kv positive definite"),
    ("design-matching", "Vd that violates the PE matching equation",
     lambda: IDAPBC(_design(Vd=acro().Vd + q2 ** 2)), MatchingError, "potential-energy matching"),
    ("design-minimum", "Vd without a strict minimum at q_e",
     lambda: IDAPBC(_design(Vd=acro().Vd.subs(acro().parameters[2].symbol, 350))), DesignError,
     "Vd strict minimum"),
    ("design-equilibrium", "q_e that is not an equilibrium", lambda: IDAPBC(_design(q_e=(0.3, 0.0))), DesignError,
     "grad Vd(q_e) = 0"),
    ("design-undeclared", "design uses an undeclared symbol", lambda: _design(Vd=acro().Vd + sp.Symbol("zz")),
     DesignError, "undeclared symbols"),
    ("solver-scope", "PE matching solver on underactuation degree 2",
     lambda: solve_potential_matching(MechanicalSystem("three", sp.symbols("a1:4", real=True), sp.eye(3), 0,
                                                       sp.Matrix([0, 0, 1])), sp.eye(3)),
     DesignError, "underactuation degree one"),
    ("gain-gamma", "adaptation gain not positive definite", lambda: AdaptiveFriction(acro(), gamma=-1.0), GainError,
     "positive definite"),
    ("gain-gamma-nan", "NaN adaptation gain", lambda: AdaptiveFriction(acro(), gamma=float("nan")), GainError,
     "finite"),
    ("gain-psi1-negative", "negative K1 of Psi1", lambda: AdaptiveFriction(acro(), psi1_gain=-1.0), GainError,
     "semidefinite"),
    ("gain-psi1-matching", "Psi1 with G_perp Psi1 != 0", lambda: AdaptiveFriction(acro(), psi1=sp.eye(2)),
     GainError, "G_perp Psi1 = 0"),
    ("gain-psi1-indefinite", "Psi1 = G Xi with an indefinite M^-1 Psi1",
     lambda: AdaptiveFriction(acro(), psi1=sp.Matrix([0, 1]) * sp.Matrix([[1, 0]])), GainError,
     "positive semidefinite"),
    ("gain-unknown-controller", "unknown controller name", lambda: make_controller("pid", acro()), GainError,
     "unknown controller"),
    ("gain-unknown-option", "option the controller does not take",
     lambda: make_controller("ida-pbc", acro(), gamma=1.0), GainError, "does not take"),
    ("param-uncertain-in-M", "uncertain parameter that appears in M",
     lambda: linear_parametrisation(disk_on_disk_design(), ["m2"]), ParametrisationError, "inertia"),
    ("param-uncertain-unknown", "uncertain parameter that does not exist",
     lambda: AdaptivePotential(disk_on_disk_design(), uncertain=("mass",)), ParameterError, "no parameter 'mass'"),
    ("certify-wrong-law", "update law with a flipped sign",
     lambda: (lambda c: c.with_laws(xi_dot=-c.xi_dot).certify())(AdaptiveFriction(acro())), CertificationError,
     "not the PCH system"),
    ("sim-x0-nan", "non-finite initial state", lambda: simulate(acrobot(), IDAPBC(acro()), [np.nan, 0, 0, 0], 1.0),
     SimulationInputError, "x0 must be finite"),
    ("sim-x0-length", "initial state of the wrong length", lambda: simulate(acrobot(), IDAPBC(acro()), [0, 0], 1.0),
     SimulationInputError, "x0 must have 4 entries"),
    ("sim-t1", "t1 <= t0", lambda: simulate(acrobot(), IDAPBC(acro()), X0, -1.0), SimulationInputError,
     "t1 must be greater"),
    ("sim-samples", "fewer than 2 output samples", lambda: simulate(acrobot(), IDAPBC(acro()), X0, 1.0, samples=1),
     SimulationInputError, "samples must be an integer >= 2"),
    ("sim-x0-huge", "initial state beyond the divergence bound",
     lambda: simulate(acrobot(), IDAPBC(acro()), [0, 0, 1e9, 0], 1.0), SimulationInputError,
     "already beyond divergence"),
    ("sim-solver", "unknown solver", lambda: simulate(acrobot(), IDAPBC(acro()), X0, 1.0, solver="rk4"),
     SimulationInputError, "solver must be one of"),
    ("sim-rtol", "non-positive tolerance", lambda: simulate(acrobot(), IDAPBC(acro()), X0, 1.0, rtol=0.0),
     SimulationInputError, "rtol must be"),
    ("sim-xi0", "controller state of the wrong length",
     lambda: simulate(Plant.of(acrobot()), AdaptiveFriction(acro()), X0, 1.0, xi0=[0.0, 1.0]),
     SimulationInputError, "xi0 must have 1 entries"),
    ("sim-mismatch", "controller designed for another system",
     lambda: simulate(Plant.of(disk_on_disk_design().system), IDAPBC(acro()), X0, 1.0), SimulationInputError,
     "input matrix"),
    ("sim-max-steps", "step budget exhausted (status, not an exception)",
     lambda: _status(lambda: simulate(acrobot(), IDAPBC(acro()), X0, 20.0, max_steps=10)), Status.MAX_STEPS,
     "increase max_steps"),
    ("sim-diverged", "closed loop leaving the divergence bound (status)",
     lambda: _status(lambda: simulate(acrobot(), IDAPBC(acro()), X0, 20.0, divergence=5.0)), Status.DIVERGED,
     "exceeded 5"),
    ("sim-estimate-diverges", "an estimate that diverges (broken update law xi' = xi, arm at rest)",
     lambda: _status(lambda: (lambda c: simulate(Plant.of(acrobot(), friction=2.0),
                                                  c.with_laws(xi_dot=sp.Matrix([c.state_symbols[0]])),
                                                  [0.0, 0.0, 0.0, 0.0], 30.0, xi0=[1.0]))(AdaptiveFriction(acro()))),
     Status.DIVERGED, "|friction_hat| exceeded"),
]


def _outcome(fn):
    try:
        result = fn()
    except Exception as exc:  # noqa: BLE001 - we record what was raised
        return type(exc), str(exc)
    if isinstance(result, tuple) and isinstance(result[0], Status):
        return result
    return None, repr(result)


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gets_its_error(case):
    _id, _what, fn, expected, fragment = case
    got, message = _outcome(fn)
    if isinstance(expected, Status):
        assert got is expected, message
    else:
        assert got is not None and issubclass(got, expected), f"{got}: {message}"
        assert issubclass(got, (ValueError, TypeError))
    assert fragment in message, message


def test_reliability_doc_lists_every_case():
    doc = (ROOT / "docs" / "reliability.md").read_text()
    for case in CASES:
        assert f"`{case[0]}`" in doc, f"docs/reliability.md misses {case[0]}; run python tests/test_reliability.py"


def render() -> str:
    lines = ["# Reliability: bad inputs and the errors they get", "",
             "Generated by `python tests/test_reliability.py` from the cases that `tests/test_reliability.py` "
             "runs (each is a test). Every error is an `idapbc` exception that is also a `ValueError` or "
             "`TypeError`; solver failures are not exceptions but a `Status` with the time of failure and "
             "advice. On the command line each prints one line `idapbc: error: ...` and exits with status 2 "
             "(tracebacks only with `--debug`); see `tests/test_cli.py` for the CLI cases. Model files (TOML) "
             "have their own table in docs/model-files.md; property-based tests (`tests/test_properties.py`) "
             "throw random malformed values at simulate, Plant, Parameter and the gains.", "",
             "| case | input | error | message (start) |", "|---|---|---|---|"]
    for cid, what, fn, _expected, _frag in CASES:
        got, message = _outcome(fn)
        name = got.value if isinstance(got, Status) else (got.__name__ if got else "none")
        if isinstance(got, Status):
            name = f"Status.{got.name}"
        msg = " ".join(message.split())
        msg = (msg[:157] + "...") if len(msg) > 160 else msg
        lines.append(f"| `{cid}` | {what} | `{name}` | {msg.replace('|', '/')} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    import idapbc

    idapbc.configure()  # as conftest.py does for the test run, so the messages are the tested ones
    (ROOT / "docs" / "reliability.md").write_text(render())
    print("wrote docs/reliability.md")
