"""User model files (issue 6, part 2): loading, equivalence with the zoo, CLI, and safety.

The safety tests feed hostile text to the loader and check that it is refused with a
:class:`ModelFileError` that names the file, the key and what is wrong, and that nothing
in it was executed.
"""

from __future__ import annotations

import ast
import builtins
import dataclasses
import importlib.resources
import inspect
import json
import math
import re

import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import idapbc.model.modelfile as modelfile
from idapbc import cli
from idapbc.core.lambdify import numpy_function
from idapbc.design.acrobot import acrobot_design
from idapbc.design.modelfile import load_model, loads_model
from idapbc.errors import DimensionError, ModelFileError
from idapbc.model.expressions import parse_expression
from idapbc.model.modelfile import ModelBundle

DATA = importlib.resources.files("idapbc") / "data"
ACROBOT_TOML = str(DATA / "acrobot.toml")
DISK_TOML = str(DATA / "disk_on_disk.toml")

#: A small valid file without a design: the base that the hostile inputs are spliced into.
SYSTEM_ONLY = """\
# a pendulum on a cart-like joint, for the error tests
[system]
name = "toy"
coordinates = ["q1", "q2"]
angles = [true, true]
inertia = [
    ["c1 + c2 + 2*c3*cos(q2)", "c2 + c3*cos(q2)"],
    ["c2 + c3*cos(q2)", "c2"],
]
potential = "g*(c4*cos(q1) + c5*cos(q1 + q2))"
input = [[0], [1]]

[parameters.g]
value = 9.8
kind = "positive"

[parameters.c1]
value = 2.3333
kind = "positive"

[parameters.c2]
value = 5.3333
kind = "positive"

[parameters.c3]
value = 2.0
kind = "positive"

[parameters.c4]
value = 3.0
kind = "positive"

[parameters.c5]
value = 2.0
kind = "positive"
"""

POTENTIAL_LINE = 'potential = "g*(c4*cos(q1) + c5*cos(q1 + q2))"'


def toml_string(text: str) -> str:
    """``text`` as a TOML basic string (JSON escapes are valid TOML escapes)."""
    return json.dumps(text, ensure_ascii=True)


def with_potential(expr_text: str) -> str:
    return SYSTEM_ONLY.replace(POTENTIAL_LINE, "potential = " + toml_string(expr_text))


def write(tmp_path, text: str, name: str = "model.toml") -> str:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return str(path)


def load_error(tmp_path, text: str, name: str = "model.toml") -> str:
    path = write(tmp_path, text, name)
    with pytest.raises(ModelFileError) as info:
        load_model(path)
    message = str(info.value)
    assert path in message, f"the message does not name the file: {message}"
    return message


@pytest.fixture(scope="module")
def acrobot_bundle() -> ModelBundle:
    return load_model(ACROBOT_TOML)


@pytest.fixture(scope="module")
def zoo_acrobot():
    return acrobot_design()


# --------------------------------------------------------------------------- the Acrobot example

def test_acrobot_file_loads(acrobot_bundle):
    b = acrobot_bundle
    assert isinstance(b, ModelBundle)
    assert [f.name for f in dataclasses.fields(ModelBundle)] == ["name", "system", "design", "x0", "t1",
                                                                 "uncertain", "path"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        b.name = "other"
    assert b.name == "acrobot" and b.path == ACROBOT_TOML
    assert b.system.parameter_names == ("g", "c1", "c2", "c3", "c4", "c5")
    assert b.system.angles == (True, True)
    assert b.x0 == (math.pi, 0.0, 0.0, 0.0) and b.t1 == 20.0 and b.uncertain == ()
    assert [p.name for p in b.design.parameters] == ["m2", "m3", "k0", "ku", "kv"]
    # Assumptions matter for simplification: positive parameters are positive symbols.
    assert b.system.symbol("c1").is_positive and b.design.parameters[-1].symbol.is_positive
    assert all(s.is_real for s in b.system.q)


def test_acrobot_file_system_equals_zoo(acrobot_bundle, zoo_acrobot):
    s, z = acrobot_bundle.system, zoo_acrobot.system
    assert s.q == z.q and s.G == z.G
    assert sp.simplify(s.M - z.M) == sp.zeros(2, 2)
    assert sp.simplify(s.V - z.V) == 0
    assert s.values() == z.values()


def test_acrobot_file_verifies_with_exact_residuals(acrobot_bundle):
    report = acrobot_bundle.design.verify(samples=50)
    assert report.passed, report.format()
    for name in ("kinetic-energy matching", "potential-energy matching"):
        check = report.check(name)
        assert check.symbolic_zero is True, check.line()


def test_acrobot_file_constants_match_zoo(acrobot_bundle, zoo_acrobot):
    mine = acrobot_bundle.design.constant_values()
    theirs = zoo_acrobot.constant_values()
    for name in ("m1", "mu"):
        assert mine[name] == pytest.approx(theirs[name], rel=1e-12)
    assert dict(acrobot_bundle.design.printed) == {"m1": 0.3386, "mu": -0.6019}


def _numeric(design, expr, args):
    return numpy_function(args, design.numeric(expr))


def test_acrobot_file_agrees_numerically_with_zoo(acrobot_bundle, zoo_acrobot):
    mine, zoo = acrobot_bundle.design, zoo_acrobot
    X = np.random.default_rng(6).uniform(-4, 4, size=(64, 4))
    q, p = X[:, :2], X[:, 2:]
    for expr_mine, expr_zoo, args, inputs in (
            (mine.grad_Vd, zoo.grad_Vd, [mine.system.q], (q,)),
            (mine.u, zoo.u, [mine.system.q, mine.system.p], (q, p)),
            (mine.Vd_shifted, zoo.Vd_shifted, [mine.system.q], (q,))):
        a = _numeric(mine, expr_mine, args)(*inputs)
        b = _numeric(zoo, expr_zoo, args)(*inputs)
        assert np.all(np.isfinite(a))
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * np.abs(b).max())


def test_explicit_vd_round_trip(tmp_path, zoo_acrobot):
    """Vd typed as text (SymPy's own printing is inside the grammar) gives the same design."""
    text = open(ACROBOT_TOML, encoding="utf-8").read()
    text = text.replace("[design.potential]\nsolve = true\nhomogeneous = \"k0*cos(z) + ku*z**2/2\"\n", "")
    text = text.replace('q_e = [0, 0]', 'q_e = [0, 0]\nVd = ' + toml_string(str(zoo_acrobot.Vd)))
    design = load_model(write(tmp_path, text)).design
    assert sp.simplify(design.Vd - zoo_acrobot.Vd) == 0
    assert design.verify(samples=20).passed


def test_disk_on_disk_file_matches_zoo():
    from idapbc.design.disk_on_disk import disk_on_disk_design

    b = load_model(DISK_TOML)
    zoo = disk_on_disk_design()
    assert b.uncertain == ("theta",) and b.x0 == (0.0, 0.1, 0.0, 0.0) and b.t1 == 100.0
    assert b.system.parameter_names == zoo.system.parameter_names
    assert dict(b.system.derived)["theta"] == dict(zoo.system.derived)["theta"]
    X = np.random.default_rng(7).uniform(-2, 2, size=(32, 4))
    args = [b.system.q, b.system.p]
    a = _numeric(b.design, b.design.u, args)(X[:, :2], X[:, 2:])
    z = _numeric(zoo, zoo.u, args)(X[:, :2], X[:, 2:])
    np.testing.assert_allclose(a, z, rtol=1e-9, atol=1e-12)


# --------------------------------------------------------------------------- CLI

def test_cli_verify_json(capsys):
    rc = cli.main(["verify", ACROBOT_TOML, "--json", "--samples", "40"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert out["passed"] is True and out["system"] == "acrobot"
    assert out["constants"]["m1"] == pytest.approx(0.338564829818502, rel=1e-12)
    assert out["residuals"]["potential-energy matching"]["passed"] is True


def test_cli_simulate_json(capsys):
    rc = cli.main(["simulate", ACROBOT_TOML, "--t1", "2", "--samples", "21", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert out["solver_status"] == "success" and out["t_final"] == 2.0
    assert out["x"][0] == pytest.approx([math.pi, 0.0, 0.0, 0.0])
    assert np.all(np.isfinite(np.array(out["x"])))


def test_cli_reports_file_errors_in_one_line(tmp_path, capsys):
    path = write(tmp_path, with_potential("g*cos(q1) + x9"))
    assert cli.main(["verify", path]) == 2
    err = capsys.readouterr().err
    assert err.startswith("idapbc: error: ") and path in err and "undeclared name 'x9'" in err
    assert f"{path}: [system].potential: " in err and err.count("\n") == 1


def test_cli_refuses_file_without_design(tmp_path, capsys):
    path = write(tmp_path, SYSTEM_ONLY)
    assert load_model(path).design is None
    assert cli.main(["verify", path]) == 2
    assert "no [design] section" in capsys.readouterr().err


# --------------------------------------------------------------------------- hostile expressions

def test_import_payload_is_refused_and_not_run(tmp_path):
    target = tmp_path / "x"
    payload = f"__import__('os').system('touch {target}')"
    text = with_potential(payload)
    msg = load_error(tmp_path, text)
    assert ": [system].potential: " in msg
    assert "'__import__'" in msg
    assert not target.exists()


HOSTILE = [
    # (expression, phrase the message must contain)
    ("g.real*cos(q1)", "attribute access"),
    ("q1.__class__", "attribute access"),
    ("(lambda x: x)(q1)", "'lambda' is a Python keyword"),
    ("c1[0]*cos(q1)", "subscripts"),
    ("g*cos(q1) + 'abc'", "string literals"),
    ('g*cos(q1) + "abc"', "string literals"),
    ("g*cos(q1) + x9", "undeclared name 'x9'"),
    ("g*foo(q1)", "unknown function 'foo'"),
    ("g*atan2(q1)", "unknown function 'atan2'"),
    ("g if q1 else c1", "'if' is a Python keyword"),
    ("q1 == q2", "'=' is not allowed"),
    ("2q1", "an operator is missing"),
    ("(q1 + 1", "missing ')'"),
    ("q1 + 1)", "unbalanced ')'"),
    ("1/(q1 - q1)", "division by zero"),
    ("log(0)*q1", "not finite"),
    ("sqrt(-1)*q1", "not real"),
    ("(-8)^(1/3)*q1", "not real"),
    ("2**10**10", "too large"),
    ("(9**999)**999", "too large"),
    ("1e99999*q1", "out of range"),
    ("p1*q1", "momenta may appear only in design.J2"),
    ("", "empty expression"),
    ("sin(q1, q2)", "exactly one argument"),
    ("sin*q1", "must be called"),
    ("c1(q1)", "is not a function"),
    ("q1 @ q2", "'@' is not allowed"),
    ("q1; q2", "';' is not allowed"),
    ("q1 # comment", "'#' is not allowed"),
    ("q\u00e9", "not allowed"),
    ("\uff11 + q1", "not allowed"),  # a full-width digit
]


@pytest.mark.parametrize("expr_text, phrase", HOSTILE, ids=[h[0][:20] or "empty" for h in HOSTILE])
def test_hostile_potential_is_refused(tmp_path, expr_text, phrase):
    text = with_potential(expr_text)
    msg = load_error(tmp_path, text)
    assert phrase in msg, msg
    assert ": [system].potential: " in msg and "\n" not in msg, msg


@pytest.mark.parametrize("text, phrase", [
    ("0x1f*q1", "not a number of the expression language"),
    ("1_000*q1", "not a number of the expression language"),
    ("1j*q1", "not a number of the expression language"),
    ("07*q1", "may not start with 0"),
    ("q1 // 2", "'//' is not allowed"),
    ("q1, q2", "unexpected ','"),
    ("sin(q1)(q2)", "only the listed functions can be called"),
    ("sin(*q1)", "exactly one argument"),
    ("sin(**q1)", "exactly one argument"),
    ("q1 q2", "not an expression"),
    ("1if q1 else 2", "Python keyword"),
    ("1if 1else 2", "IfExp is not allowed"),  # keywords glued to numbers pass the pre-scan, not the walk
    ("1or q1", "BoolOp is not allowed"),
    ("1in q1", "Compare is not allowed"),
    ("...", "not a number"),
    ("1" * 5000, "more than 100 digits"),
    ("+".join(["q1"] * 2002), "more than 2000 operators"),
], ids=lambda v: v[:12] if isinstance(v, str) else None)
def test_python_syntax_outside_the_language_is_refused(text, phrase):
    """Python's parser reads more than the language (other literals, //, tuples, starred and
    keyword arguments); the walk refuses all of it, with no warning printed."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a SyntaxWarning leaking to the user would fail here
        with pytest.raises(ModelFileError, match=re.escape(phrase)):
            parse_expression(text, NAMES)


def test_whitespace_and_newlines_anywhere():
    assert parse_expression("  q1\n  + 2 *\n\tq2 ", NAMES) == Q1 + 2 * Q2


def test_undeclared_name_lists_declared_names(tmp_path):
    msg = load_error(tmp_path, with_potential("g*cos(q1) + x9"))
    assert "declared: q1, q2, g, c1, c2, c3, c4, c5" in msg


def test_too_deep_nesting(tmp_path):
    ok = "(" * 40 + "q1" + ")" * 40
    assert loads_model(with_potential(ok)).system.V == sp.Symbol("q1", real=True)
    for deep in ("(" * 60 + "q1" + ")" * 60, "-" * 60 + "q1", "q1" + "**q1" * 60, "sin(" * 60 + "q1" + ")" * 60):
        assert "nested too deeply" in load_error(tmp_path, with_potential(deep))


def test_long_sums_are_not_nesting():
    """A long flat sum is fine (only nesting is limited) and is built in one go."""
    text = " + ".join(f"{k}*cos(q1)" for k in range(1, 600))
    assert loads_model(with_potential(text)).system.V == sp.Integer(599 * 600 // 2) * sp.cos(
        sp.Symbol("q1", real=True))


def test_too_long_expression(tmp_path):
    text = with_potential("+".join(["q1"] * 4000))
    msg = load_error(tmp_path, text)
    assert "at most 10000" in msg and ": [system].potential: " in msg


def test_too_large_file(tmp_path):
    text = SYSTEM_ONLY + ("# padding padding padding padding padding padding padding padding\n" * 4200)
    assert len(text.encode()) > 256 * 1024
    msg = load_error(tmp_path, text)
    assert "256 KiB" in msg or str(256 * 1024) in msg
    with pytest.raises(ModelFileError, match="larger than"):
        loads_model(text)


def test_error_in_second_row_of_multiline_matrix_names_its_entry(tmp_path):
    text = SYSTEM_ONLY.replace('["c2 + c3*cos(q2)", "c2"]', '["c2 + c3*cos(q2)", "c2 + zz"]')
    msg = load_error(tmp_path, text)
    assert ": [system].inertia, row 2 column 2: " in msg


def test_inline_table_keys_are_located(tmp_path):
    text = SYSTEM_ONLY.replace('[parameters.c5]\nvalue = 2.0\nkind = "positive"\n',
                               '[parameters]\nc5 = { value = 2.0, kind = "positiv" }\n')
    msg = load_error(tmp_path, text)
    assert ": [parameters.c5].kind: " in msg and "positive" in msg


# --------------------------------------------------------------------------- schema errors

def test_unknown_keys_are_errors(tmp_path):
    text = SYSTEM_ONLY.replace("potential =", "potental =")
    msg = load_error(tmp_path, text)
    assert "unknown key 'potental'" in msg and "did you mean 'potential'" in msg
    assert ": [system].potental: " in msg
    text = SYSTEM_ONLY + "\n[simulaton]\nt1 = 2.0\n"
    msg = load_error(tmp_path, text)
    assert "unknown key 'simulaton'" in msg and ": [simulaton]: " in msg
    text = SYSTEM_ONLY.replace('[parameters.g]\nvalue = 9.8\n', '[parameters.g]\nvalue = 9.8\nunits = "m"\n')
    msg = load_error(tmp_path, text)
    assert "unknown key 'units'" in msg and ": [parameters.g].units: " in msg


def test_missing_required_key(tmp_path):
    text = SYSTEM_ONLY.replace("input = [[0], [1]]\n", "")
    assert "missing required key 'input'" in load_error(tmp_path, text)


def test_negative_mass_is_refused(tmp_path):
    text = SYSTEM_ONLY.replace("[parameters.c1]\nvalue = 2.3333", "[parameters.c1]\nvalue = -2.3333")
    msg = load_error(tmp_path, text)
    assert "must be > 0" in msg and ": [parameters.c1].value: " in msg


@pytest.mark.parametrize("value", ["nan", "inf", "-inf"])
def test_non_finite_value_is_refused(tmp_path, value):
    text = SYSTEM_ONLY.replace("value = 9.8", f"value = {value}")
    msg = load_error(tmp_path, text)
    assert "not finite" in msg and ": [parameters.g].value: " in msg


def test_non_positive_definite_inertia_is_refused(tmp_path):
    text = SYSTEM_ONLY.replace('[parameters.c2]\nvalue = 5.3333\nkind = "positive"',
                               '[parameters.c2]\nvalue = -5.3333\nkind = "real"')
    msg = load_error(tmp_path, text)
    assert "not positive definite" in msg and ": [system].inertia: " in msg


def test_non_symmetric_inertia_is_refused(tmp_path):
    text = SYSTEM_ONLY.replace('["c2 + c3*cos(q2)", "c2"]', '["c2", "c2"]')
    msg = load_error(tmp_path, text)
    assert "not symmetric" in msg and ": [system].inertia: " in msg


@pytest.mark.parametrize("old, new, phrase", [
    ('["c2 + c3*cos(q2)", "c2"],', '["c2 + c3*cos(q2)", "c2", "0"],', "row 2 has 3 entries"),
    ('    ["c2 + c3*cos(q2)", "c2"],\n', "", "array of 2 rows"),
    ("input = [[0], [1]]", "input = [[0], [1], [0]]", "array of 2 rows"),
    # G(q) is allowed (the VTOL, tests/test_vtol.py) but must keep full rank at every sampled q
    ("input = [[0], [1]]", 'input = [["q1"], [0]]', "G(q) of toy must have rank 1"),
    ("input = [[0], [1]]", 'input = [["p1"], [1]]', "momenta may appear only in design.J2"),
    ("input = [[0], [1]]", "input = [[0], [0]]", "full column rank"),
    ("input = [[0], [1]]", "input = 1", "2xm matrix"),
])
def test_wrong_matrices_are_refused(tmp_path, old, new, phrase):
    text = SYSTEM_ONLY.replace(old, new)
    assert text != SYSTEM_ONLY
    path = write(tmp_path, text)
    with pytest.raises((ModelFileError, DimensionError)) as info:
        load_model(path)
    assert isinstance(info.value, ValueError)
    assert phrase in str(info.value)


def test_toml_syntax_error_names_file(tmp_path):
    msg = load_error(tmp_path, SYSTEM_ONLY + "\nthis is not toml\n")
    assert "not valid TOML" in msg and "line" in msg


def test_not_utf8(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_bytes(b"[system]\nname = \"\xff\"\n")
    with pytest.raises(ModelFileError, match="UTF-8"):
        load_model(str(path))


def test_missing_file_is_a_model_file_error(tmp_path):
    with pytest.raises(ModelFileError, match="cannot read"):
        load_model(str(tmp_path / "absent.toml"))


@pytest.mark.parametrize("old, new, phrase", [
    ('version = 1', 'version = 2', "unsupported version"),
    ('coordinates = ["q1", "q2"]', 'coordinates = ["q1", "q1"]', "already used"),
    ('coordinates = ["q1", "q2"]', 'coordinates = ["q1", "sin"]', "reserved"),
    ('coordinates = ["q1", "q2"]', 'coordinates = ["q1", "_q"]', "not valid"),
    ('[parameters.c5]', '[parameters.p1]', "already used by a momentum"),
    ('[parameters.c5]', '[parameters.lambda]', "Python keyword"),
    ('angles = [true, true]', 'angles = [true]', "2 booleans"),
    ('x0 = ["pi", 0, 0, 0]', 'x0 = [0, 0, 0]', "array of 4 numbers"),
    ('x0 = ["pi", 0, 0, 0]', 'x0 = ["q1", 0, 0, 0]', "x0 must be numbers"),
    ('t1 = 20.0', 't1 = -1.0', "finite number > 0"),
])
def test_schema_errors(tmp_path, old, new, phrase):
    base = "version = 1\n" + SYSTEM_ONLY + '\n[simulation]\nx0 = ["pi", 0, 0, 0]\nt1 = 20.0\n'
    text = base.replace(old, new)
    assert text != base
    assert phrase in load_error(tmp_path, text)


# --------------------------------------------------------------------------- design errors

def _acrobot_text() -> str:
    return open(ACROBOT_TOML, encoding="utf-8").read()


@pytest.mark.parametrize("old, new, phrase, key", [
    ('Md = [["m1", "m2"], ["m2", "m3"]]', 'Md = [["m1", "m2"], ["m2", "m3 + w"]]', "undeclared name 'w'",
     "[design].Md, row 2 column 2"),
    ('Md = [["m1", "m2"], ["m2", "m3"]]', 'Md = [["m1", "m2", "0"], ["m2", "m3", "0"], ["0", "0", "1"]]',
     "2x2", "[design].Md"),
    ('Kv = [["kv"]]', 'Kv = [["kv*q1"]]', "Kv must be constant", "[design].Kv, row 1 column 1"),
    ('m1 = "m2*(1 - sqrt(c1/c2))"', 'm1 = "m2*q1"', "derived constants must be constant", "[design.derived].m1"),
    ('homogeneous = "k0*cos(z) + ku*z**2/2"', 'homogeneous = "k0*cos(q1)"', "only through",
     "[design.potential].homogeneous"),
    ('solve = true', 'solve = false', "must be true", "[design.potential].solve"),
    ('[design.parameters.kv]\nvalue = 12.0', '[design.parameters.kv]\nvalue = -12.0', "must be > 0",
     "[design.parameters.kv].value"),
    ('[design.parameters.m3]', '[design.parameters.c1]', "already used", "[design.parameters.c1]"),
    ('q_e = [0, 0]', 'q_e = [0, 0]\nVd = "q1**2 + q2**2"', "exactly one of", "[design]"),
])
def test_design_errors(tmp_path, old, new, phrase, key):
    text = _acrobot_text()
    assert old in text
    text = text.replace(old, new)
    msg = load_error(tmp_path, text, "acrobot.toml")
    assert phrase in msg and f"acrobot.toml: {key}: " in msg and "\n" not in msg, msg


def test_uncertain_must_be_potential_parameters(tmp_path):
    text = SYSTEM_ONLY + '\n[uncertain]\npotential = ["theta"]\n'
    msg = load_error(tmp_path, text)
    assert "'theta' is not a parameter" in msg and ": [uncertain].potential: " in msg
    text = SYSTEM_ONLY + '\n[uncertain]\npotential = ["c1"]\n'
    assert "does not appear in the potential" in load_error(tmp_path, text)
    text = SYSTEM_ONLY + '\n[uncertain]\npotential = ["c4"]\n'
    assert loads_model(text).uncertain == ("c4",)


# --------------------------------------------------------------------------- the expression language

Q1, Q2 = sp.symbols("q1 q2", real=True)
A = sp.Symbol("a", positive=True)
NAMES = {"q1": Q1, "q2": Q2, "a": A}


@pytest.mark.parametrize("text, expected", [
    ("-q1**2", -Q1 ** 2),
    ("2^3^2", sp.Integer(512)),
    ("2**-1", sp.Rational(1, 2)),
    ("q1/2/3", Q1 / 6),
    ("q1 - q2 - 1", Q1 - Q2 - 1),
    ("1e-3 + .5 + 2.", sp.Rational(1, 1000) + sp.Rational(1, 2) + 2),
    ("0.1*q1", sp.Rational(1, 10) * Q1),
    ("1.5E2", sp.Integer(150)),
    ("+q1", Q1),
    ("abs(q1) + sqrt(a) + atan(q2)", sp.Abs(Q1) + sp.sqrt(A) + sp.atan(Q2)),
    ("sin(pi/2)*q1", Q1),
    ("exp(log(a))", A),
    ("tanh(q1)^2 + cosh(q2) - sinh(q2) + tan(q1) + asin(1) + acos(0)",
     sp.tanh(Q1) ** 2 + sp.cosh(Q2) - sp.sinh(Q2) + sp.tan(Q1) + sp.pi),
])
def test_grammar(text, expected):
    assert sp.simplify(parse_expression(text, NAMES) - expected) == 0


def test_declared_objects_are_used_as_given():
    expr = parse_expression("a*q1", NAMES)
    assert expr.free_symbols == {A, Q1}
    assert parse_expression("m1*2", {"m1": 3 * A}) == 6 * A  # derived constants are substituted


def test_parse_expression_never_runs_code(monkeypatch):
    """The parser does not reach eval/exec/__import__, and compile only to build a syntax tree
    (ast.parse's PyCF_ONLY_AST, which produces no code object), even for hostile text."""
    real_compile = builtins.compile
    trees = []

    def refuse(*args, **kwargs):
        raise AssertionError("code execution attempted")

    def tree_only(source, filename, mode, flags=0, *args, **kwargs):
        if not flags & ast.PyCF_ONLY_AST:
            raise AssertionError("compile to code attempted")
        trees.append(source)
        return real_compile(source, filename, mode, flags, *args, **kwargs)

    monkeypatch.setattr(builtins, "eval", refuse)
    monkeypatch.setattr(builtins, "exec", refuse)
    monkeypatch.setattr(builtins, "compile", tree_only)
    assert parse_expression("sin(q1)**2 + a*q2/3", NAMES) == sp.sin(Q1) ** 2 + A * Q2 / 3
    for text in ["__import__('os')", "eval('1')", "q1.__class__", "(lambda: 1)()", "q1.real", "sin(q1)(q2)"]:
        with pytest.raises(ModelFileError):
            parse_expression(text, NAMES)
    assert trees  # the patched compile was the one in use


def test_module_has_no_code_paths_from_text():
    """No eval/exec/compile/sympify/parse_expr/S(...) calls in the modules that read model files; their
    only use of the ast module is one ast.parse(..., mode="eval"), which builds a tree and runs nothing."""
    from idapbc.design import modelfile as design_modelfile
    from idapbc.model import expressions, tomlfields

    banned_calls = {"eval", "exec", "compile", "__import__", "sympify", "parse_expr", "S", "lambdify",
                    "literal_eval", "import_module"}
    parses = 0
    for module in (modelfile, expressions, tomlfields, design_modelfile):
        where = module.__name__
        tree = ast.parse(inspect.getsource(module))
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                func = node.func
                name = func.id if isinstance(func, ast.Name) else func.attr if isinstance(func, ast.Attribute) else None
                owner = func.value.id if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name) else None
                if name == "compile" and owner == "re":
                    continue  # regular expressions, compiled from constants
                assert name not in banned_calls, f"{where} calls {name} at line {node.lineno}"
                if owner == "ast":
                    assert name == "parse" and [(k.arg, getattr(k.value, "value", None)) for k in node.keywords] == [
                        ("mode", "eval")], f"{where} calls ast.{name} at line {node.lineno}"
                    parses += 1
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                mods = [a.name for a in node.names] + ([node.module] if isinstance(node, ast.ImportFrom) else [])
                assert not {"sympy.parsing", "sympy.parsing.sympy_parser", "importlib", "builtins"} & set(mods)
    assert parses == 1


PRINTABLE = st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=60)
EXPRESSIONISH = st.text(alphabet=list("q12a+-*/^().e ,sincoxptlgrqu_'[]."), max_size=60)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(PRINTABLE, EXPRESSIONISH, st.text(max_size=30)))
def test_random_text_parses_or_is_refused(text):
    try:
        expr = parse_expression(text, NAMES)
    except ModelFileError:
        return
    assert isinstance(expr, sp.Expr)
    assert expr.free_symbols <= {Q1, Q2, A}


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(st.one_of(PRINTABLE, EXPRESSIONISH))
def test_random_potential_loads_or_is_refused(text):
    try:
        bundle = loads_model(with_potential(text), source="random.toml")
    except ModelFileError as exc:
        assert str(exc).startswith("random.toml")
        return
    assert isinstance(bundle.system.V, sp.Expr)


@settings(max_examples=150, deadline=None)
@given(st.one_of(st.text(max_size=200), st.text(alphabet=list('[]{}="\'.,=\n #abc123'), max_size=200)))
def test_random_files_load_or_are_refused(text):
    try:
        loads_model(text, source="random.toml")
    except ModelFileError as exc:
        assert str(exc).startswith("random.toml")


def test_shorthand_forms(tmp_path):
    """Flat input column, scalar Kv, explicit J2 with momenta, potential-parameter shorthand."""
    text = _acrobot_text().replace("input = [[0], [1]]", "input = [0, 1]").replace(
        'Kv = [["kv"]]', 'Kv = "kv"\nJ2 = [["0", "p1 - p2"], ["p2 - p1", "0"]]')
    design = load_model(write(tmp_path, text)).design
    p1, p2 = design.system.p
    assert design.system.G == sp.Matrix([0, 1]) and design.Kv.shape == (1, 1)
    assert design.J2[0, 1] == p1 - p2
    disk = open(DISK_TOML, encoding="utf-8").read().replace(
        '[system.potential_parameters.theta]\nterm = "m2*g*(r1 + r2)"\nunit = "J"\n'
        'description = "uncertain potential term m2 g (r1 + r2) (§7.2)"\n',
        '[system.potential_parameters]\ntheta = "m2*g*(r1 + r2)"\n')
    b = loads_model(disk.split("[design]")[0] + '[uncertain]\npotential = ["theta"]\n')
    assert "theta" in b.system.parameter_names and "g" not in b.system.parameter_names
    # g left the model with the term it entered, and a design may not use it.
    bad = disk.replace('Md = [["k1", "k2"], ["k2", "k3"]]', 'Md = [["k1*g", "k2"], ["k2", "k3"]]')
    assert "no longer appears in the model" in load_error(tmp_path, bad)


# --------------------------------------------------------------------------- hostile inputs (issue 16)

#: SYSTEM_ONLY with a small design that needs no matching solve; derived constants go in DERIVED.
DESIGNED = SYSTEM_ONLY + """
[design]
Md = [["1", "0"], ["0", "1"]]
Kv = [["1"]]
Vd = "q1**2 + q2**2"

[design.derived]
DERIVED
"""


def with_derived(lines: list[str]) -> str:
    return DESIGNED.replace("DERIVED", "\n".join(lines))


def test_derived_power_chain_is_refused(tmp_path):
    """(c1/c2)**999 is fine, but a derived constant raising it to 999 again is (c1/c2)**998001:
    the size of a derived constant travels with its name (it was counted as 1 operation)."""
    assert loads_model(with_derived(['d1 = "(c1/c2)**999"'])).design is not None
    msg = load_error(tmp_path, with_derived(['d1 = "(c1/c2)**999"', 'd2 = "d1**999"']))
    assert ": [design.derived].d2: " in msg and "too large" in msg, msg


def test_derived_constant_must_be_a_finite_number(tmp_path):
    """9**999 is an exact integer but no float: the design's constants would be inf."""
    msg = load_error(tmp_path, with_derived(['d1 = "9**999"']))
    assert ": [design.derived].d1: " in msg and "finite" in msg, msg
    msg = load_error(tmp_path, with_derived(['d1 = "c1*9**999"']))  # numeric only at the nominal values
    assert ": [design.derived].d1: " in msg and "finite" in msg, msg


def test_doubling_derived_constants_are_refused(tmp_path):
    """Twelve derived constants, each twice the size of the one before, are refused at the
    first whose estimated expansion exceeds MAX_TERMS; the growth is never built."""
    lines = ['d1 = "c1 + c2 + c3 + c4 + c5"'] + [f'd{k + 1} = "d{k}*c1 + d{k}*c2"' for k in range(1, 12)]
    assert loads_model(with_derived(lines[:8])).design is not None  # 5 * 2**7 = 640 terms is fine
    msg = load_error(tmp_path, with_derived(lines))
    assert re.search(r": \[design\.derived\]\.d1[01]: the expression would expand to about \d+ terms", msg), msg


def test_polynomial_power_and_long_product_in_V_are_refused(tmp_path):
    """(q1 + q2 + c1 + c2)**40 expands to C(43, 3) = 12341 terms and a product of 14 binomials
    to 2**14 (refused at the 13th factor): both before SymPy expands anything; a power of a
    binomial is fine."""
    assert loads_model(with_potential("(q1 + q2)**100 + g*cos(q1)")).system is not None
    msg = load_error(tmp_path, with_potential("(q1 + q2 + c1 + c2)**40"))
    assert ": [system].potential: " in msg and "about 12341 terms" in msg, msg
    product = "*".join(f"(q{k % 2 + 1} + c{k % 5 + 1})" for k in range(14))
    msg = load_error(tmp_path, with_potential(product))
    assert ": [system].potential: " in msg and "terms (at most 5000" in msg, msg


HUGE = "1" + "0" * 400
TOML_BASE = ("version = 1\n" + SYSTEM_ONLY + '\n[simulation]\nx0 = ["pi", 0, 0, 0]\nt1 = 20.0\n')


@pytest.mark.parametrize("old, new, key", [
    ("[parameters.g]\nvalue = 9.8", f"[parameters.g]\nvalue = {HUGE}", "[parameters.g].value"),
    ("[parameters.g]\nvalue = 9.8", "[parameters.g]\nvalue = " + "1" * 5000, "[parameters.g].value"),
    ('x0 = ["pi", 0, 0, 0]', f'x0 = ["pi", {HUGE}, 0, 0]', "[simulation].x0, entry 2"),
    ('x0 = ["pi", 0, 0, 0]', 'x0 = ["pi", 0, ' + "7" * 5000 + ", 0]", "[simulation].x0, entry 3"),
    ("t1 = 20.0", f"t1 = {HUGE}", "[simulation].t1"),
    ('potential = "g*', f'potential = {HUGE}\n#"g*', "[system].potential"),
])
def test_huge_toml_integers_are_refused_with_the_key(tmp_path, old, new, key):
    text = TOML_BASE.replace(old, new)
    assert text != TOML_BASE
    msg = load_error(tmp_path, text)
    assert f": {key}: " in msg and "digits" in msg and "\n" not in msg, msg


def test_huge_printed_constant_is_refused(tmp_path):
    text = _acrobot_text().replace("m1 = 0.3386", f"m1 = {HUGE}")
    msg = load_error(tmp_path, text)
    assert ": [design.printed].m1: " in msg and "digits" in msg, msg


@pytest.mark.parametrize("nest", ["[" * 100_000 + "]" * 100_000, "{a=" * 60_000 + "}" * 60_000],
                         ids=["arrays", "inline-tables"])
def test_deeply_nested_toml_is_refused(tmp_path, nest):
    """tomllib recurses once per level; deeper inline tables than these exceed the 256 KiB limit."""
    msg = load_error(tmp_path, SYSTEM_ONLY + "\n[simulation]\nx0 = " + nest + "\n")
    assert "nested too deeply" in msg, msg


def test_non_regular_files_are_refused_without_blocking(tmp_path):
    """A FIFO with no writer would block open() forever; it is refused at once (a 5 s alarm
    turns a block into a failure), as are directories and devices."""
    import os
    import signal

    fifo = tmp_path / "model.toml"
    os.mkfifo(fifo)

    def timeout(*_):
        raise AssertionError("load_model blocked on a FIFO")

    previous = signal.signal(signal.SIGALRM, timeout)
    signal.alarm(5)
    try:
        with pytest.raises(ModelFileError, match="not a regular file"):
            load_model(str(fifo))
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    with pytest.raises(ModelFileError, match="is a directory"):
        load_model(tmp_path)
    with pytest.raises(ModelFileError, match="not a regular file"):
        load_model("/dev/null")


@pytest.mark.parametrize("name", ["u1", "u2", "friction", "friction_q1", "friction_1", "friction_hat",
                                  "theta_hat", "t", "z1", "lambda_1"])
def test_names_of_internal_symbols_are_refused(tmp_path, name):
    """A parameter named like one of the library's own symbols (inputs u1.., friction, estimates
    *_hat, closed-loop states z1.., time t) would silently change the closed loop."""
    text = SYSTEM_ONLY + f"\n[parameters.{name}]\nvalue = 1.0\n"
    msg = load_error(tmp_path, text)
    assert f": [parameters.{name}]: " in msg and "reserved" in msg and "friction_*" in msg and "*_hat" in msg, msg
    # The same spelling as a coordinate is refused too.
    msg = load_error(tmp_path, SYSTEM_ONLY.replace('coordinates = ["q1", "q2"]', f'coordinates = ["q1", "{name}"]'))
    assert "reserved" in msg, msg


def test_names_near_internal_symbols_are_fine():
    near = ("u", "tt", "friction2", "hat", "z", "u1x")
    text = SYSTEM_ONLY.replace('potential = "g*', 'potential = "' + " + ".join(near) + " + g*")
    text += "".join(f"\n[parameters.{n}]\nvalue = 1.0\n" for n in near)
    assert set(near) <= set(loads_model(text).system.parameter_names)


@pytest.mark.parametrize("arg", [None, 3, b"model.toml", ["model.toml"]])
def test_load_model_refuses_non_paths(arg):
    with pytest.raises(ModelFileError, match="expected the path of a model file") as info:
        load_model(arg)
    assert "\n" not in str(info.value)
