"""Hostile and unusual inputs through the Python API (issue 16; issue 13 item 2 "no bypass").

* no string given to a public constructor or helper is ever evaluated (a shell-command payload
  in every string-accepting position must leave no marker file);
* a controller is never built for parameter values at which its design fails verification;
* misuse raises idapbc errors with one-line messages;
* positive definiteness of M and Md is decided over the whole coordinate range, not at 64 points;
* internal symbols cannot collide with user names;
* atomic writes fail cleanly and honour the umask.
"""

from __future__ import annotations

import errno
import os
import stat

import numpy as np
import pytest
import sympy as sp

import idapbc
from idapbc import IDAPBC, IDAPBCDesign, MechanicalSystem, Parameter, Plant
from idapbc.errors import (
    DesignError,
    ExpressionTypeError,
    IDAPBCError,
    ModelError,
    OptionError,
    OutputError,
    ParameterError,
)

Q1, Q2 = sp.symbols("q1 q2", real=True)


def _payloads(marker) -> list[str]:
    return [f"__import__('os').system('touch {marker}')",
            f"__import__('pathlib').Path(r'{marker}').touch() or 1"]


def _toy(M=None, V=None, G=None, **kw) -> MechanicalSystem:
    """A fully actuated 2-DOF toy (no matching equations)."""
    M = sp.eye(2) if M is None else M
    V = (Q1 ** 2 + Q2 ** 2) / 2 if V is None else V
    G = sp.eye(2) if G is None else G
    return MechanicalSystem("toy", (Q1, Q2), M, V, G, angles=(True, True), **kw)


def _toy_design(system=None, Md=None, Vd=None, **kw) -> IDAPBCDesign:
    system = system or _toy()
    Md = sp.eye(2) if Md is None else Md
    Vd = (Q1 ** 2 + Q2 ** 2) / 2 if Vd is None else Vd
    return IDAPBCDesign(system, Md, Vd, sp.eye(2), **kw)


# --------------------------------------------------------------------------- 1. no string evaluated

def _string_entry_points(acrobot_design):
    """(label, callable taking a payload string) for every string-accepting position."""
    from idapbc.control.controllers import AdaptiveFriction, AdaptivePotential, make_controller
    from idapbc.control.controllers.gains import psi1_matrix
    from idapbc.core.lambdify import jax_function, numpy_function
    from idapbc.core.symbolic import as_expr, as_matrix, gradient, hessian, jacobian
    from idapbc.core.zerotest import simplify_residual

    toy = _toy()
    d = acrobot_design
    q = d.system.q
    ctrl = IDAPBC(d)
    return [
        ("MechanicalSystem M entry", lambda s: _toy(M=[[s, 0], [0, 1]])),
        ("MechanicalSystem M row tuple", lambda s: _toy(M=((1, 0), (0, s)))),
        ("MechanicalSystem M numpy", lambda s: _toy(M=np.array([[s, "0"], ["0", "1"]]))),
        ("MechanicalSystem M object array", lambda s: _toy(M=np.array([[s, 0], [0, 1]], dtype=object))),
        ("MechanicalSystem V", lambda s: _toy(V=s)),
        ("MechanicalSystem G entry", lambda s: _toy(G=[[s, 0], [0, 1]])),
        ("MechanicalSystem G flat", lambda s: MechanicalSystem("x", (Q1,), [[1]], 0, [s])),
        ("MechanicalSystem derived", lambda s: _toy(derived=(("d1", s),))),
        ("MechanicalSystem derived dict", lambda s: _toy(derived={"d1": s})),
        ("MechanicalSystem coordinate", lambda s: MechanicalSystem("x", (s,), [[1]], 0, [[1]])),
        ("with_potential_parameters", lambda s: toy.with_potential_parameters({"theta": s})),
        ("vector_field u", lambda s: toy.vector_field([s, 0])),
        ("vector_field R_f", lambda s: toy.vector_field([0, 0], [[s, 0], [0, 0]])),
        ("IDAPBCDesign Md", lambda s: _toy_design(Md=[[s, 0], [0, 1]])),
        ("IDAPBCDesign Vd", lambda s: _toy_design(Vd=s)),
        ("IDAPBCDesign Kv", lambda s: IDAPBCDesign(toy, sp.eye(2), Q1 ** 2 + Q2 ** 2, [[s, 0], [0, 1]])),
        ("IDAPBCDesign J2", lambda s: _toy_design(J2=[[0, s], [0, 0]])),
        ("IDAPBCDesign q_e", lambda s: _toy_design(q_e=(s, 0))),
        ("IDAPBCDesign constants", lambda s: _toy_design(constants=(("b1", s),))),
        ("IDAPBCDesign printed", lambda s: _toy_design(printed=(("b1", s),))),
        ("Parameter value", lambda s: Parameter("a", s)),
        ("Plant.of values", lambda s: Plant.of(d.system, values={"c1": s})),
        ("Plant.of friction", lambda s: Plant.of(d.system, friction=s)),
        ("Plant.of friction list", lambda s: Plant.of(d.system, friction=[s])),
        ("Plant.of joint_friction", lambda s: Plant.of(d.system, joint_friction=[s, 0])),
        ("IDAPBC model_values", lambda s: IDAPBC(d, model_values={"kv": s})),
        ("make_controller model_values", lambda s: make_controller("ida-pbc", d, model_values={"kv": s})),
        ("design.verify overrides", lambda s: d.verify(overrides={"kv": s}, symbolic=False, samples=4)),
        ("AdaptiveFriction psi1", lambda s: AdaptiveFriction(d, psi1=[[s, 0], [0, 0]])),
        ("AdaptiveFriction gamma", lambda s: AdaptiveFriction(d, gamma=s)),
        ("AdaptiveFriction gamma list", lambda s: AdaptiveFriction(d, gamma=[[s]])),
        ("AdaptiveFriction psi1_gain", lambda s: AdaptiveFriction(d, psi1_gain=s)),
        ("psi1_matrix", lambda s: psi1_matrix(d.system, psi1=[[0, 0], [s, 0]])),
        ("AdaptivePotential theta_hat0", lambda s: AdaptivePotential(_disk(), theta_hat0=s)),
        ("with_laws u", lambda s: ctrl.with_laws(u=[s])),
        ("as_expr", lambda s: as_expr(s, "x")),
        ("as_matrix nested", lambda s: as_matrix([[1, s], (s, 1)], "x")),
        ("as_matrix deep", lambda s: as_matrix([[1, [s]]], "x")),
        ("simplify_residual", lambda s: simplify_residual(s, q)),
        ("gradient", lambda s: gradient(s, q)),
        ("hessian", lambda s: hessian(s, q)),
        ("jacobian", lambda s: jacobian([s, 0], q)),
        ("numpy_function", lambda s: numpy_function([q], s)),
        ("jax_function", lambda s: jax_function([q], [s])),
    ]


def _disk():
    from idapbc.design.disk_on_disk import disk_on_disk_design

    return disk_on_disk_design()


def test_no_public_entry_point_evaluates_a_string(tmp_path, acrobot_design):
    marker = tmp_path / "MARKER"
    points = _string_entry_points(acrobot_design)
    assert len(points) >= 40
    for label, call in points:
        for payload in _payloads(marker):
            with pytest.raises(IDAPBCError) as info:
                call(payload)
            msg = str(info.value)
            assert "\n" not in msg, (label, msg)
            assert not marker.exists(), f"{label} evaluated the string {payload!r}"
            # Expression positions say what to do; numeric positions say a number is needed.
            if isinstance(info.value, ExpressionTypeError):
                assert any(w in msg for w in ("SymPy", "number", "string", "nested")), (label, msg)


def test_string_refusal_message_is_one_line_and_points_to_model_files():
    with pytest.raises(ExpressionTypeError, match="model file") as info:
        _toy(M=[["q1 + 1", 0], [0, 1]])
    assert "\n" not in str(info.value)


def test_expressions_and_numbers_still_accepted():
    from fractions import Fraction

    s = _toy(M=[[Fraction(3, 2), 0], [0, np.float64(2.0)]], derived=(("d1", Q1 * 2),))
    assert s.M[0, 0] == sp.Rational(3, 2) and float(s.M[1, 1]) == 2.0
    d = _toy_design(system=s, constants=(("b1", sp.Integer(3)),), printed=(("b1", 3),), q_e=(0, 0))
    assert d.constant_values()["b1"] == 3.0 and d.printed == (("b1", 3.0),)


# --------------------------------------------------------------------------- 2. no bypass

@pytest.mark.parametrize("believed, failing", [
    ({"k0": 350.0}, "Vd strict minimum at q_e"),
    ({"c3": 0.5}, "Vd strict minimum at q_e"),
])
def test_model_values_where_the_design_fails_are_refused(acrobot_design, believed, failing):
    from idapbc.control.controllers import make_controller

    report = acrobot_design.verify(overrides=believed, symbolic=False, samples=64)
    assert not report.passed and failing in [c.name for c in report.failures()]
    for build in (lambda: IDAPBC(acrobot_design, model_values=believed),
                  lambda: make_controller("ida-pbc", acrobot_design, model_values=believed)):  # --believe path
        with pytest.raises(DesignError, match=failing) as info:
            build()
        assert "\n" not in str(info.value)
        assert str(believed)[1:-1].split(":")[0] in str(info.value)  # the believed values are named


def test_model_values_where_the_design_holds_are_accepted(acrobot_design, disk_design):
    assert acrobot_design.verify(overrides={"kv": 1.0}, symbolic=False, samples=64).passed
    assert IDAPBC(acrobot_design, model_values={"kv": 1.0}).subs()[acrobot_design.parameters[4].symbol] == 1.0
    zeta = disk_design.values()["theta"] / 2  # §7.2's fixed estimate
    IDAPBC(disk_design, model_values={"theta": zeta})


def test_assert_valid_at_overrides_names_the_failed_check(acrobot_design):
    with pytest.raises(DesignError, match=r"Vd strict minimum.*Hessian eigenvalues"):
        acrobot_design.assert_valid(overrides={"k0": 350.0})
    assert acrobot_design.assert_valid(overrides={"kv": 3.0}) is acrobot_design


# --------------------------------------------------------------------------- 3. misuse -> idapbc errors

def _misuse_cases():
    from idapbc.design.acrobot import acrobot_design

    d = acrobot_design()
    s = d.system
    return [
        ("Plant.of('acrobot')", lambda: Plant.of("acrobot")),
        ("Plant.of(design)", lambda: Plant.of(d)),
        ("Plant.of(friction='abc')", lambda: Plant.of(s, friction="abc")),
        ("Plant.of(friction=[1, 2]) for one input", lambda: Plant.of(s, friction=[1.0, 2.0])),
        ("Plant.of(values=[1])", lambda: Plant.of(s, values=[1])),
        ("simulate_batch empty x0s", lambda: idapbc.simulate_batch(Plant.of(s), IDAPBC(d), np.zeros((0, 4)), 1.0)),
        ("IDAPBC(model_values=[1, 2])", lambda: IDAPBC(d, model_values=[1, 2])),
        ("IDAPBC(model_values unknown name)", lambda: IDAPBC(d, model_values={"nope": 1.0})),
        ("IDAPBC(model_values negative kv)", lambda: IDAPBC(d, model_values={"kv": -1.0})),
        ("IDAPBC('acrobot')", lambda: IDAPBC("acrobot")),
        ("Parameter(5, 1.0)", lambda: Parameter(5, 1.0)),
        ("Parameter('a b', 1)", lambda: Parameter("a b", 1.0)),
        ("Parameter('a', 10**400)", lambda: Parameter("a", 10 ** 400)),
        ("Parameter('a', True)", lambda: Parameter("a", True)),
        ("Plant values 10**400", lambda: Plant.of(s, values={"c1": 10 ** 400})),
        ("verify overrides 10**400", lambda: d.verify(overrides={"kv": 10 ** 400})),
        ("design.verify(samples=0)", lambda: d.verify(samples=0)),
        ("design.verify(samples=2.5)", lambda: d.verify(samples=2.5)),
        ("design.verify(seed='x')", lambda: d.verify(seed="x", samples=4)),
        ("MechanicalSystem(q='q1')", lambda: MechanicalSystem("x", "q1", [[1]], 0, [[1]])),
        ("MechanicalSystem(q=5)", lambda: MechanicalSystem("x", 5, [[1]], 0, [[1]])),
        ("MechanicalSystem ragged M", lambda: _toy(M=[[1, 0], [0]])),
        ("MechanicalSystem M complex", lambda: _toy(M=[[1j, 0], [0, 1]])),
        ("MechanicalSystem M nan", lambda: _toy(M=[[float("nan"), 0], [0, 1]])),
        ("MechanicalSystem M oo", lambda: _toy(M=[[sp.oo, 0], [0, 1]])),
        ("MechanicalSystem M bool", lambda: _toy(M=[[True, 0], [0, 1]])),
        ("MechanicalSystem parameters str", lambda: _toy(parameters=("c1",))),
        ("MechanicalSystem derived not pairs", lambda: _toy(derived=(1, 2))),
        ("IDAPBCDesign parameters str", lambda: _toy_design(parameters=("kv",))),
        ("IDAPBCDesign q_e 1e400", lambda: _toy_design(q_e=(10 ** 400, 0))),
        ("IDAPBCDesign system str", lambda: IDAPBCDesign("acrobot", [[1]], 0, [[1]])),
        ("with_potential_parameters list", lambda: s.with_potential_parameters(["theta"])),
    ]


@pytest.mark.parametrize("label, call", _misuse_cases(), ids=lambda v: v if isinstance(v, str) else "")
def test_misuse_raises_one_line_idapbc_error(label, call):
    with pytest.raises(IDAPBCError) as info:
        call()
    assert isinstance(info.value, (ValueError, TypeError))
    msg = str(info.value)
    assert msg and "\n" not in msg, msg


def test_error_types_of_common_misuse(acrobot_design):
    with pytest.raises(OptionError, match="samples"):
        acrobot_design.verify(samples=0)
    with pytest.raises(ParameterError, match="too large"):
        Parameter("a", 10 ** 400)
    with pytest.raises(ExpressionTypeError, match="pass design.system"):
        Plant.of(acrobot_design)


@pytest.mark.parametrize("label, Vd, failing", [
    ("log of a negative value", (Q1 ** 2 + Q2 ** 2) / 2 + sp.log(Q1 - 5), "Vd real and finite"),
    ("sqrt of a negative value", (Q1 ** 2 + Q2 ** 2) / 2 + sp.sqrt(Q1 - 5), "Vd real and finite"),
    ("complex constant", (Q1 ** 2 + Q2 ** 2) * (1 + sp.I) / 2, "Vd real and finite"),
    ("abs", (Q1 ** 2 + Q2 ** 2) / 2 + sp.Abs(Q1), "Vd twice differentiable at q_e"),
    ("complex on part of the range", (Q1 ** 2 + Q2 ** 2) / 2 + sp.log(sp.cos(Q1) + sp.Rational(1, 2)),
     "Vd real and finite"),
])
def test_non_real_or_non_smooth_vd_is_a_design_error(label, Vd, failing):
    design = _toy_design(Vd=Vd)
    report = design.verify(samples=32)  # no TypeError "Cannot convert complex to float"
    assert failing in [c.name for c in report.failures()], report.format()
    with pytest.raises(DesignError, match=failing) as info:
        IDAPBC(design)
    assert "\n" not in str(info.value)


# --------------------------------------------------------------------------- 4. definiteness over the range

def _bump(q1, q2):
    """1 - 1.5 exp(-200 |q - (0.5, -1.1)|^2): negative only within ~0.045 rad of one point."""
    return 1 - sp.Float(1.5) * sp.exp(-200 * ((q1 - sp.Float(0.5)) ** 2 + (q2 + sp.Float(1.1)) ** 2))


def test_inertia_indefinite_in_a_small_region_is_found():
    M = sp.Matrix([[_bump(Q1, Q2), 0], [0, 1]])
    system = _toy(M=M)
    # The 64 points the old check sampled all miss the region.
    rng = np.random.default_rng(0)
    qs = rng.uniform(-np.pi, np.pi, size=(64, 2))
    qs[0] = 0.0
    assert sp.lambdify((Q1, Q2), M[0, 0])(*qs.T).min() > 0
    with pytest.raises(ModelError, match="not positive definite") as info:
        system.check_inertia()
    assert "q1" in str(info.value) and "\n" not in str(info.value)
    res = system.inertia_definiteness()
    assert res.min_eig < 0 and abs(res.point["q1"] - 0.5) < 0.05 and abs(res.point["q2"] + 1.1) < 0.05
    report = _toy_design(system=system).verify(samples=64)
    assert "M positive definite" in [c.name for c in report.failures()]


def test_singular_inertia_is_found():
    system = _toy(M=sp.Matrix([[1 + sp.cos(Q1), 0], [0, 1]]))
    with pytest.raises(ModelError, match="singular or indefinite"):
        system.check_inertia()


def test_desired_inertia_indefinite_in_a_small_region_fails_verification():
    design = _toy_design(Md=sp.Matrix([[_bump(Q1, Q2), 0], [0, 1]]))
    check = design.verify(samples=64).check("Md positive definite")
    assert not check.passed and check.numeric_worst < 0
    assert abs(check.worst_state["q1"] - 0.5) < 0.05
    with pytest.raises(DesignError, match="Md positive definite"):
        IDAPBC(design)


def test_zoo_inertias_pass_and_the_acrobot_is_proven(acrobot_design, disk_design):
    acro = acrobot_design.system.inertia_definiteness()
    assert acro.ok and acro.proven and acro.min_eig > 0  # c1 c2 - c3^2 > 0 bounds det M
    disk = disk_design.system.inertia_definiteness()
    assert disk.ok
    for d in (acrobot_design, disk_design):
        rep = d.verify(samples=32, symbolic=False)
        assert rep.check("M positive definite").passed and rep.check("Md positive definite").passed


def test_minor_bound_is_conservative_and_search_decides():
    from idapbc.model.systems.definiteness import check_definite

    # det = 2 + cos q1 - (1 + 0.5 cos q2)^2 >= 1 - 2.25 < 0 by the bound, but is it negative? At
    # q1 = pi, q2 = 0: 1 - 2.25 < 0: indefinite, and the search must find it.
    M = sp.Matrix([[2 + sp.cos(Q1), 1 + sp.Rational(1, 2) * sp.cos(Q2)], [1 + sp.Rational(1, 2) * sp.cos(Q2), 1]])
    res = check_definite(M, (Q1, Q2), [-np.pi] * 2, [np.pi] * 2)
    assert not res.ok and not res.proven and res.min_eig < 0
    # The bound 3/5 - 1 fails but sin q1 cos q1 >= -1/2 keeps it PD (min 1/10 at q1 = -pi/4):
    # decided by the search, not proven.
    M2 = sp.Matrix([[sp.Rational(3, 5) + sp.sin(Q1) * sp.cos(Q1), 0], [0, 1]])
    res2 = check_definite(M2, (Q1, Q2), [-np.pi] * 2, [np.pi] * 2)
    assert res2.ok and not res2.proven and abs(res2.min_eig - 0.1) < 1e-6
    # Bounded where cheap: |cos q1 cos q2| <= 1 proves 2 + cos q1 cos q2 > 0.
    M3 = sp.Matrix([[2 + sp.cos(Q1) * sp.cos(Q2), 0], [0, 1]])
    res3 = check_definite(M3, (Q1, Q2), [-np.pi] * 2, [np.pi] * 2)
    assert res3.ok and res3.proven and res3.min_eig == pytest.approx(1.0)


# --------------------------------------------------------------------------- 5. reserved names

@pytest.mark.parametrize("name", ["u1", "u12", "friction", "friction_q1", "friction_1", "theta_hat",
                                  "friction_hat", "t", "z3", "_S0", "_a0"])
def test_reserved_names_are_refused(name):
    prm = Parameter(name, 1.0, kind="positive")
    with pytest.raises(ParameterError, match="reserved") as info:
        _toy(M=sp.Matrix([[prm.symbol, 0], [0, 1]]), parameters=(prm,))
    assert "friction" in str(info.value) and "\n" not in str(info.value)  # the list is given
    with pytest.raises(ParameterError, match="reserved"):
        _toy_design(Vd=prm.symbol * (Q1 ** 2 + Q2 ** 2), parameters=(prm,))
    with pytest.raises(ParameterError, match="reserved"):
        MechanicalSystem("x", (sp.Symbol(name, real=True),), [[1]], 0, [[1]])


def test_scalar_friction_applies_to_every_input_of_a_two_input_plant():
    plant = Plant.of(_toy(), friction=0.3)  # m = 2: the default scalar friction used to be refused
    assert plant.friction.tolist() == [0.3, 0.3]
    assert Plant.of(_toy(), friction=[0.1, 0.2]).friction.tolist() == [0.1, 0.2]
    with pytest.raises(idapbc.DimensionError, match="2 entries"):
        Plant.of(_toy(), friction=[0.1, 0.2, 0.3])


def test_internal_symbols_cannot_collide():
    from idapbc.core.zerotest import simplify_residual

    plant = Plant.of(_toy())
    u1 = sp.Symbol("u1", real=True)
    assert all(u != u1 for u in plant.u_symbols)
    assert not (plant.field.free_symbols & {u1})
    # A user symbol named like the zero test's internal sin/cos symbols is still a different symbol.
    s0 = sp.Symbol("_S0")
    assert not simplify_residual(sp.sin(Q1) - s0, (Q1,)).zero
    assert simplify_residual(sp.sin(Q1) ** 2 + sp.cos(Q1) ** 2 - 1, (Q1,)).exact


# --------------------------------------------------------------------------- 6. atomic writes

def _leftovers(directory):
    return [n for n in os.listdir(directory) if n.startswith(".tmp-")]


def test_output_files_honour_the_umask(tmp_path):
    from idapbc.core.fileio import atomic_write_text

    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
        assert stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode) == 0o644
        os.umask(0o077)
        atomic_write_text(tmp_path / "b.txt", "x")
        assert stat.S_IMODE(os.stat(tmp_path / "b.txt").st_mode) == 0o600
        # An existing file keeps its mode.
        os.chmod(tmp_path / "a.txt", 0o640)
        atomic_write_text(tmp_path / "a.txt", "y")
        assert stat.S_IMODE(os.stat(tmp_path / "a.txt").st_mode) == 0o640
    finally:
        os.umask(old)


def test_write_failures_keep_earlier_results(tmp_path, monkeypatch):
    from idapbc.core import fileio

    target = tmp_path / "results.json"
    fileio.atomic_write_text(target, "earlier")

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(fileio.os, "fsync", full)
    with pytest.raises(OutputError, match="No space left") as info:
        fileio.atomic_write_text(target, "new")
    assert "\n" not in str(info.value)
    monkeypatch.undo()
    assert target.read_text() == "earlier" and not _leftovers(tmp_path)

    def denied(**kw):
        raise PermissionError(errno.EACCES, "Permission denied")

    monkeypatch.setattr(fileio.tempfile, "mkstemp", denied)
    with pytest.raises(OutputError, match="Permission denied"):
        fileio.atomic_write_text(target, "new")
    monkeypatch.undo()
    assert target.read_text() == "earlier"


def test_write_to_dangling_symlink_device_or_file_as_directory(tmp_path):
    from idapbc.core.fileio import atomic_write_text

    link = tmp_path / "out"
    os.symlink(tmp_path / "missing", link)
    with pytest.raises(OutputError, match="dangling"):
        atomic_write_text(link / "a.txt", "x")
    with pytest.raises(OutputError, match="not a regular file"):
        atomic_write_text("/dev/full", "x")
    assert os.path.exists("/dev/full") and not stat.S_ISREG(os.stat("/dev/full").st_mode)
    (tmp_path / "file").write_text("keep")
    with pytest.raises(OutputError):
        atomic_write_text(tmp_path / "file" / "a.txt", "x")
    assert (tmp_path / "file").read_text() == "keep" and not _leftovers(tmp_path)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_write_into_read_only_directory(tmp_path):
    from idapbc.core.fileio import atomic_write_text

    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "a.txt").write_text("earlier")
    os.chmod(ro, 0o555)
    try:
        with pytest.raises(OutputError):
            atomic_write_text(ro / "a.txt", "new")
        assert (ro / "a.txt").read_text() == "earlier"
    finally:
        os.chmod(ro, 0o755)


def test_psi1_not_psd_in_a_small_region_is_refused():
    from idapbc.control.controllers.gains import psi1_matrix
    from idapbc.errors import GainError

    toy = _toy()  # M = I, fully actuated: M^-1 Psi1 = Psi1 and G_perp Psi1 = 0 trivially
    with pytest.raises(GainError, match="positive semidefinite") as info:
        psi1_matrix(toy, psi1=sp.Matrix([[_bump(Q1, Q2), 0], [0, 1]]))
    assert "q1" in str(info.value)
    psi1_matrix(toy, psi1=sp.Matrix([[1 + sp.cos(Q1), 0], [0, 1]]))  # PSD (zero at q1 = pi) is admissible


def test_certification_refines_the_smallest_eigenvalue_between_samples():
    from idapbc.control.controllers.base import refine_min_eigenvalue
    from idapbc.core.lambdify import numpy_function

    # A 1x1 "R" in (q1, q2; theta) negative only near q = (0.5, -1.1); start from a sample nearby.
    fn = numpy_function([(Q1, Q2), ()], sp.Matrix([[_bump(Q1, Q2)]]))
    rng = np.random.default_rng(1)
    X = rng.uniform(-np.pi, np.pi, size=(100, 2))
    X[0] = (0.55, -1.05)
    vals = np.array([fn(x, np.zeros(0))[0, 0] for x in X])
    assert vals.min() > 0  # every sample says PSD
    low, point = refine_min_eigenvalue(fn, X, 2, [0])
    assert low < -0.4 and np.allclose(point, (0.5, -1.1), atol=1e-3)


def test_adaptive_friction_certification_still_passes(acrobot_design):
    from idapbc.control.controllers import AdaptiveFriction
    from idapbc.control.controllers.gains import damping_matched_psi1_gain

    for ctrl in (AdaptiveFriction(acrobot_design, psi1_gain=damping_matched_psi1_gain(acrobot_design)),):
        report = ctrl.certify(samples=10)
        assert report.passed and all(c.passed for c in report.checks if c.name.startswith("R block"))


# --------------------------------------------------------------------------- 7. symbolic budget

def test_zero_test_over_budget_falls_back_to_a_numeric_certificate():
    from idapbc.core import defaults
    from idapbc.core.zerotest import simplify_residual

    a = sp.Symbol("a", positive=True)
    big = sp.Mul(*[sp.sin(Q1) + sp.cos(Q2) + a * k for k in range(1, 8)])
    ident = big * (sp.sin(Q1) ** 2 + sp.cos(Q1) ** 2) - big  # zero, but only after expansion
    proven = simplify_residual(ident, (Q1, Q2))
    assert proven.exact and proven.proven and proven.numeric == 0
    cert = simplify_residual(ident, (Q1, Q2), max_ops=10)
    assert cert.zero and not cert.proven and cert.numeric == defaults.ZERO_CERT_POINTS
    assert "not proven" in cert.describe() and "SYMBOLIC_MAX_OPS" in cert.describe()
    wrong = simplify_residual(ident + sp.Rational(1, 1000) * a * sp.sin(Q1), (Q1, Q2), max_ops=10)
    assert not wrong.zero and not wrong.numeric  # a non-zero residual gets no certificate
    timed = simplify_residual(ident, (Q1, Q2), timeout_s=0.0)
    assert timed.zero and not timed.proven and "SYMBOLIC_TIMEOUT_S" in timed.describe()


def test_verification_report_says_not_proven(monkeypatch, acrobot_design):
    from idapbc.core import defaults

    monkeypatch.setattr(defaults, "SYMBOLIC_MAX_OPS", 5)
    report = acrobot_design.verify(samples=16)
    assert report.passed
    check = report.check("potential-energy matching")
    assert "not proven" in check.symbolic and "random points" in check.symbolic


def _dense(n):
    q = sp.symbols(f"q1:{n + 1}", real=True)
    M = sp.Matrix(n, n, lambda i, j: (3 * n if i == j else 0) + sp.cos(q[i] - q[j]) / (1 + abs(i - j)))
    return MechanicalSystem("dense", q, M, 0, sp.eye(n)[:, :1], angles=(True,) * n)


def test_dense_inertia_inverse_is_exact_or_refused_within_budget():
    from idapbc.core.zerotest import simplify_residual
    from idapbc.errors import BudgetError

    s4 = _dense(4)  # trigsimp of det M is skipped above SYMBOLIC_SIMPLIFY_OPS (it took 47 s)
    prod = s4.M * s4.Minv - sp.eye(4)
    rng = np.random.default_rng(0)
    f = sp.lambdify(s4.q, prod)
    for _ in range(3):
        assert np.abs(np.array(f(*rng.uniform(-np.pi, np.pi, 4)), dtype=float)).max() < 1e-12
    assert simplify_residual(prod[0, 1], s4.q).zero
    with pytest.raises(BudgetError, match="SYMBOLIC_MAX_DENSE_N") as info:
        _ = _dense(7).Minv
    assert "\n" not in str(info.value)


def test_identically_singular_inertia_is_refused():
    s = _toy(M=sp.Matrix([[1, sp.cos(Q2)], [sp.cos(Q2), sp.cos(Q2) ** 2]]))
    with pytest.raises(ModelError, match="identically zero"):
        _ = s.Minv
