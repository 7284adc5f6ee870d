"""Red-team cases of issue 16 (sweeps, CLI parsing, terminal output): each one a hostile or
careless input that used to lose or mix data, be misread, or reach the terminal raw.

Small on purpose: one 4-sample sweep of a two-input model file, shared by the sweep cases.
"""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from idapbc.cli import main

SRC = str(Path(__file__).resolve().parents[1] / "src")

# Two decoupled, fully actuated pendulums (q = 0 upright), stabilised by Vd = k |q|^2 / 2:
# the smallest model with two inputs (shared with benchmarks/hostile_corpus.py).
TWO = (Path(__file__).parent / "data" / "two-pendulums.toml").read_text()
EVIL = "two\\u001b]0;pwned\\u0007"  # TOML escapes: ESC ] 0 ; pwned BEL, an OSC that retitles a terminal


def model(path, name="two", k="5.0"):
    """TWO with the system named ``name``, the design ``"<name> pendulums"`` and the gain k."""
    path.write_text(TWO.replace('"two', f'"{name}').replace("value = 5.0", f"value = {k}"))
    return str(path)


def one_error_line(err):
    lines = err.strip().split("\n")
    assert len(lines) == 1 and lines[0].startswith("idapbc: error: "), err
    assert not any(ord(c) < 0x20 or 0x7F <= ord(c) < 0xA0 for c in lines[0]), repr(lines[0])
    return lines[0]


def sweep_args(path, out, *extra):
    return ["sweep", path, "--param", "c4=1:3", "--n", "4", "--chunk-size", "2", "--samples", "3",
            "--no-progress", "--no-cache", "--out", str(out), *extra]


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A failed start (an unknown parameter, refused only after the manifest was written), then
    the corrected command, without --resume, in the same directory."""
    import io
    from contextlib import redirect_stderr

    root = tmp_path_factory.mktemp("hostile")
    path = model(root / "two.toml")
    out = root / "sweep"
    bad = [a if a != "c4=1:3" else "bogus=1:3" for a in sweep_args(path, out)]
    err = io.StringIO()
    with redirect_stderr(err):
        rc_bad = main(bad)
    rc_ok = main(sweep_args(path, out))
    return {"path": path, "out": out, "rc_bad": rc_bad, "err_bad": err.getvalue(), "rc_ok": rc_ok}


# --------------------------------------------------------------------------- sweeps


def test_failed_start_does_not_block_a_corrected_rerun(base):
    assert base["rc_bad"] == 2 and "bogus" in one_error_line(base["err_bad"])
    assert base["rc_ok"] == 0  # used to be refused: "already holds a sweep (manifest.json)"
    res = np.load(base["out"] / "results.npz")
    assert res["codes"].shape == (4,) and np.all(res["swept_c4"] >= 1) and np.all(res["swept_c4"] <= 3)


def test_resume_refuses_a_changed_model_file(base, tmp_path, capsys):
    out = tmp_path / "copy"
    shutil.copytree(base["out"], out)
    manifest = json.loads((out / "manifest.json").read_text())
    assert len(manifest["spec"]["scenario"]["system_hash"]) == 64  # the file's sha256 is stored
    text = Path(base["path"]).read_text()
    try:
        Path(base["path"]).write_text(text.replace("value = 2.0", "value = 2.5"))  # c4 = 2.5
        capsys.readouterr()
        assert main(sweep_args(base["path"], out, "--resume")) == 2
        line = one_error_line(capsys.readouterr().err)
        assert "model file" in line and "changed" in line, line
    finally:
        Path(base["path"]).write_text(text)


def _flip(path, where):
    data = bytearray(path.read_bytes())
    data[int(where * len(data))] ^= 0x10
    path.write_bytes(bytes(data))


def test_damaged_chunks_are_recomputed_with_a_warning(base, tmp_path, capsys):
    out = tmp_path / "copy"
    shutil.copytree(base["out"], out)
    ref = dict(np.load(out / "results.npz"))
    chunks = out / "chunks"
    _flip(chunks / "chunk_00001.npz", 0.5)  # one bit in the arrays' data
    data = (chunks / "chunk_00000.npz").read_bytes()
    (chunks / "chunk_00000.npz").write_bytes(data[: len(data) // 2])  # truncated
    with pytest.warns(RuntimeWarning) as record:
        assert main(sweep_args(base["path"], out, "--resume")) == 0
    text = " ".join(str(w.message) for w in record)
    assert "chunk 0" in text and "chunk 1" in text and "recomputing" in text
    assert "2 chunk(s) computed, 0 reused" in capsys.readouterr().out
    res = np.load(out / "results.npz")
    assert sorted(res.files) == sorted(ref)
    for key in ref:
        np.testing.assert_array_equal(res[key], ref[key], err_msg=key)  # as the uninterrupted run


def test_damaged_chunk_is_an_error_not_a_traceback_when_loading(base, tmp_path):
    from idapbc.errors import SweepError
    from idapbc.runs.sweep_spec import SweepSpec, parse_range
    from idapbc.runs.sweep_store import load_results

    out = tmp_path / "copy"
    shutil.copytree(base["out"], out)
    stored = json.loads((out / "manifest.json").read_text())["spec"]
    spec = SweepSpec(stored["scenario"], n=4, chunk_size=2, params=(parse_range("c4=1:3", "p"),),
                     engine=stored.get("engine", "jax"))  # the engine that ran (the CLI's default is auto)
    assert spec.to_dict() == stored
    load_results(str(out), spec)
    _flip(out / "chunks" / "chunk_00001.npz", 0.02)  # in the zip headers: BadZipFile before
    with pytest.raises(SweepError, match="chunk 1 .* damaged"):
        load_results(str(out), spec)


def test_concurrent_sweeps_are_refused(base, tmp_path, capsys):
    out = tmp_path / "busy"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys\nfrom idapbc.runs.sweep_store import sweep_lock\nwith sweep_lock(sys.argv[1]):\n"
         "    print('locked', flush=True)\n    sys.stdin.read()\n", str(out)],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONPATH=SRC))
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert main(sweep_args(base["path"], out)) == 2
        line = one_error_line(capsys.readouterr().err)
        assert "in use by another sweep" in line and f"pid {holder.pid}" in line, line
        assert not (out / "manifest.json").exists()
    finally:
        holder.stdin.close()
        holder.wait(timeout=60)
    from idapbc.runs.sweep_store import sweep_lock

    with sweep_lock(str(out)):  # released when its holder ends
        pass


@pytest.mark.parametrize("argv", [
    ["sweep", "MODEL", "--chunk-size", "1000000000000", "--out", "OUT"],
    ["sweep", "MODEL", "--n", "10000000000000000", "--out", "OUT"],
    ["sweep", "MODEL", "--n", "1" + "0" * 400, "--grid", "--param", "c4=1:3", "--out", "OUT"],
    ["simulate", "MODEL", "--samples", "100000000000"],
])
def test_size_options_are_bounded_by_memory(argv, tmp_path, capsys):
    path = model(tmp_path / "two.toml")
    argv = [path if a == "MODEL" else str(tmp_path / "out") if a == "OUT" else a for a in argv]
    assert main(argv) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "memory" in line and "use at most" in line, line
    assert not (tmp_path / "out" / "manifest.json").exists()


# --------------------------------------------------------------------------- CLI parsing


@pytest.mark.parametrize("extra,needle", [
    (["--x0", "3.14,,0,0,0"], "empty"),  # used to be read as four numbers
    (["--x0", "0.1,0,0,"], "empty"),
    (["--rtol", "nan"], "finite"), (["--atol", "inf"], "finite"), (["--t1=-inf"], "finite"),
    (["--param", "c4=nan"], "finite"), (["--friction", "nan,0"], "finite"),
    (["--joint-friction", "0,inf"], "finite"), (["--friction", "0,0,0"], "friction"),
    (["--param", "=2"], "missing name"),
])
def test_simulate_refuses_misread_numbers(extra, needle, tmp_path, capsys):
    assert main(["simulate", model(tmp_path / "two.toml"), "--samples", "3", *extra]) == 2
    assert needle in one_error_line(capsys.readouterr().err)


@pytest.mark.parametrize("extra", [["--tol", "nan"], ["--band", "-1"], ["--tol", "inf"], ["--band", "0"],
                                   ["--seed", "-1"]])
def test_sweep_refuses_meaningless_tolerances(extra, tmp_path, capsys):
    assert main(sweep_args(model(tmp_path / "two.toml"), tmp_path / "out", *extra)) == 2
    one_error_line(capsys.readouterr().err)
    assert not (tmp_path / "out" / "manifest.json").exists()


def test_two_input_model_takes_a_friction_vector(tmp_path, capsys):
    """--friction r1,r2 on two decoupled pendulums: the closed loop is linear (a = 1, the
    IDA-PBC law cancels gravity), p_i' = -k q_i - (kv + r_i) p_i, so expm gives it exactly."""
    from scipy.linalg import expm

    path = model(tmp_path / "two.toml")
    assert main(["simulate", path, "--friction", "0.8,0", "--samples", "5", "--json"]) == 0
    run = json.loads(capsys.readouterr().out)
    assert run["scenario"]["friction"] == [0.8, 0.0]
    t, x = np.asarray(run["t"]), np.asarray(run["x"])
    for i, r in ((0, 0.8), (1, 0.0)):  # (q_i, p_i)
        A = np.array([[0.0, 1.0], [-5.0, -(1.0 + r)]])
        want = np.array([expm(A * tk) @ np.array([x[0, i], x[0, i + 2]]) for tk in t])
        np.testing.assert_allclose(x[:, [i, i + 2]], want, rtol=1e-6, atol=1e-8)


def test_argparse_errors_are_one_line_with_a_hint(capsys):
    assert main(["simulate", "acrobot", "--t1", "\x1b[2Jx"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "--t1" in line and "--help" in line
    assert main(["sweep", "acrobot"]) == 2  # --out is required
    assert "--out" in one_error_line(capsys.readouterr().err)


# --------------------------------------------------------------------------- terminal output


def test_safe_text_escapes_every_control_character():
    from idapbc.core.fileio import safe_text

    for c in [*range(0x20), *range(0x7F, 0xA0)]:
        out = safe_text(f"a{chr(c)}b")
        assert out == (f"a{chr(c)}b" if chr(c) in "\n\t" else f"a\\x{c:02x}b")
    assert safe_text("ü → ok") == "ü → ok"


def _raw_controls(text):
    return [c for c in text if c not in "\n\t" and (ord(c) < 0x20 or 0x7F <= ord(c) < 0xA0)]


def test_control_characters_in_names_never_reach_the_terminal(tmp_path, capsys):
    path = model(tmp_path / "evil.toml", name=EVIL)
    assert main(["verify", path]) == 0
    out = capsys.readouterr().out
    assert not _raw_controls(out) and "two\\x1b]0;pwned\\x07" in out
    assert main(["simulate", path, "--samples", "3"]) == 0
    out = capsys.readouterr().out
    assert not _raw_controls(out) and "\\x1b" in out
    assert main(["verify", path, "--json"]) == 0  # JSON escapes them itself
    text = capsys.readouterr().out
    assert not _raw_controls(text) and json.loads(text)["system"] == "two\x1b]0;pwned\x07"


def test_a_failing_design_prints_its_failed_check_on_one_safe_line(tmp_path, capsys):
    path = model(tmp_path / "evil.toml", name=EVIL, k="-5.0")  # Vd = -5 |q|^2 / 2 has no minimum
    assert main(["simulate", path, "--samples", "3"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert "Vd strict minimum" in line and "\\x1b" in line, line


# Found by benchmarks/hostile_corpus.py (docs/reliability.md): the scenario's model-file hash read
# FIFOs and devices before the loader's regular-file check; simulate --out and verify's options.
def test_model_file_hash_refuses_fifos_and_devices(tmp_path):
    import pytest as _pytest

    from idapbc.errors import IDAPBCError
    from idapbc.model.sources import file_hash

    fifo = tmp_path / "m.toml"
    os.mkfifo(fifo)
    for path in (fifo, "/dev/zero"):
        with _pytest.raises(IDAPBCError, match="not a regular file"):
            file_hash(str(path))


def test_simulate_out_and_verify_options_are_one_line_errors(capsys):
    from idapbc.cli import main

    assert main(["simulate", "cart-pole", "--t1", "0.1", "--out", "/dev/null"]) == 2
    assert main(["verify", "cart-pole", "--seed", "-1", "--no-vd-analysis"]) == 2
    assert main(["verify", "cart-pole", "--starts", "10000000000000"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("idapbc: error:") for line in err)


# --------------------------------------------------------------------------- budgets (corpus flags)
# Found by benchmarks/hostile_corpus.py (docs/hostile-corpus.md): sp.N of an exp tower, the
# definiteness proof of cos(..)**1000, a dense 6x6 M^-1 and 10**400 inside M.  Budgets are shrunk
# through idapbc.core.defaults (the documented override) so that each test is quick.

TWO_QE = TWO.replace(
    "[design.parameters.k]", 'q_e = ["sin(exp(exp(exp(exp(exp(1))))))", 0]\n[design.parameters.k]')


def test_exp_tower_constant_is_refused_not_evaluated_for_ever():
    import sympy as sp

    from idapbc.core.bounded_eval import numeric_value
    from idapbc.design.modelfile import loads_model
    from idapbc.errors import ModelFileError, NumericBudget

    with pytest.raises(ModelFileError, match=r"q_e, entry 1: .*does not evaluate to a finite real number.*exp\(exp") as info:
        loads_model(TWO_QE)  # sp.N of it never returned
    assert "\n" not in str(info.value)
    tower = sp.sin(sp.exp(sp.exp(sp.exp(sp.exp(sp.exp(1))))))
    with pytest.raises(NumericBudget, match="not finite or beyond 2"):
        numeric_value(tower)
    assert numeric_value(sp.log(sp.cosh(1000))).real == pytest.approx(1000 - np.log(2))  # cosh: no float
    with pytest.raises(NumericBudget, match="not finite as a float"):
        numeric_value(sp.Integer(10) ** 400)
    # ordinary constants keep evalf's accuracy (a difference that cancels in double precision)
    near = sp.exp(sp.Integer(40)) - (sp.exp(sp.Integer(40)) - sp.Rational(1, 3))
    assert numeric_value(sp.sqrt(2) * sp.pi) == pytest.approx(complex(sp.N(sp.sqrt(2) * sp.pi)), rel=1e-15)
    assert numeric_value(near).real == pytest.approx(1 / 3, rel=1e-12)
    assert numeric_value(sp.sqrt(-4)) == pytest.approx(2j)
    with pytest.raises(NumericBudget, match="distinct sub-expressions"):
        numeric_value(sum(sp.cos(sp.Integer(i)) for i in range(1, 30)), max_ops=10)


def test_exp_tower_through_the_python_api_is_an_error_not_a_hang():
    import sympy as sp

    from idapbc import IDAPBCDesign
    from idapbc.design.modelfile import loads_model
    from idapbc.errors import DesignError

    system = loads_model(TWO).system
    q1, q2 = system.q
    tower = sp.sin(sp.exp(sp.exp(sp.exp(sp.exp(sp.exp(1))))))
    for bad in ((tower, 0), (10 ** 400, 0)):
        with pytest.raises(DesignError, match="q_e: the value is not a finite float"):
            IDAPBCDesign(system, sp.eye(2), q1 ** 2 + q2 ** 2, sp.eye(2), q_e=bad)
    design = IDAPBCDesign(system, sp.eye(2), q1 ** 2 + q2 ** 2, sp.eye(2), constants=(("b1", tower),))
    with pytest.raises(DesignError, match="constant b1 is not a finite number"):
        design.constant_values()


def test_exp_tower_vd_fails_verification_instead_of_hanging():
    from idapbc.design.modelfile import loads_model

    text = TWO.replace(
        'Vd = "k*(q1**2 + q2**2)/2"', 'Vd = "k*(q1**2+q2**2)/2 + exp(exp(exp(exp(exp(exp(q1))))))"')
    report = loads_model(text).design.verify(samples=4, symbolic=False)
    assert not report.passed
    assert not report.check("Vd real and finite").passed  # Vd(q_e) overflows every float


def _dense_system(n):
    import sympy as sp

    from idapbc import MechanicalSystem

    q = sp.symbols(f"q1:{n + 1}", real=True)
    M = sp.Matrix(n, n, lambda i, j: (3 if i == j else 1) + sp.cos(q[i] - q[j]) / (4 * n))  # the corpus's
    return MechanicalSystem(f"dense{n}", q, M, 0, sp.eye(n), angles=(True,) * n)


def test_dense_inertia_inverse_is_refused_past_the_size_budget(monkeypatch):
    from idapbc.core import defaults
    from idapbc.errors import BudgetError

    monkeypatch.setattr(defaults, "SYMBOLIC_MAX_OPS", 200)  # the corpus's 6x6 det has 48 939 > 5000
    with pytest.raises(BudgetError, match=r"M\^-1 of dense4: its determinant has \d+ operations, more than "
                                          "SYMBOLIC_MAX_OPS = 200") as info:
        _ = _dense_system(4).Minv
    assert "\n" not in str(info.value) and "raise idapbc.core.defaults.SYMBOLIC_MAX_OPS" in str(info.value)
    monkeypatch.setattr(defaults, "SYMBOLIC_MAX_OPS", 5000)
    s3 = _dense_system(3)  # within the budget: the inverse is exact
    import sympy as sp

    f = sp.lambdify(s3.q, s3.M * s3.Minv - sp.eye(3))
    assert np.abs(np.array(f(0.3, -1.1, 2.0), dtype=float)).max() < 1e-12


def test_huge_laws_are_named_by_size_not_printed(monkeypatch):
    import sympy as sp

    from idapbc.core import defaults
    from idapbc.core.symbolic import printable

    x = sp.Symbol("x")
    big = sum(sp.cos(i * x) for i in range(1, 40))
    assert printable(x + 1) == "x + 1" and printable(x ** 2, sp.latex) == "x^{2}"
    monkeypatch.setattr(defaults, "PRINT_MAX_OPS", 20)
    text = printable(sp.Matrix([big]))
    assert text.startswith("<") and "operations, not printed" in text and "PRINT_MAX_OPS = 20" in text


def _narrow(entry):
    import sympy as sp

    q1, q2 = sp.symbols("q1 q2", real=True)
    return sp.Matrix([[1, 0], [0, entry(q1)]]), (q1, q2)


@pytest.mark.parametrize("offset,ok", [(0.9999, False), (1.0, False), (1.0001, True)])
def test_definiteness_of_cos_power_1000_is_decided_by_the_search(monkeypatch, offset, ok):
    """M22 = offset - cos(q1 - 0.7)**1000 dips to offset - 1 on two needles (q1 = 0.7, 0.7 - pi) that
    64 samples miss; the proof's expansion used to run for minutes.  The indefinite and singular
    cases must fail with a point where the entry really is <= 0."""
    import sympy as sp

    from idapbc.core import defaults
    from idapbc.core.symbolic import expanded_ops
    from idapbc.model.systems.definiteness import check_definite

    monkeypatch.setattr(defaults, "DEFINITENESS_PROOF_TIMEOUT_S", 0.05)
    M, (q1, q2) = _narrow(lambda q: sp.Float(offset) - sp.cos(q - sp.Float(0.7)) ** 1000)
    res = check_definite(M, (q1, q2), [-np.pi] * 2, [np.pi] * 2)
    assert res.ok is ok and not res.proven
    assert "not a proof" in res.describe()
    if ok:
        assert res.min_eig == pytest.approx(offset - 1, abs=1e-9)
    else:
        at = res.point["q1"]
        assert offset - np.cos(at - 0.7) ** 1000 <= 1e-9 and res.min_eig <= 1e-9
    assert expanded_ops(M[1, 1]) >= 1000  # why trigsimp of det M is skipped for it


def test_inertia_with_a_cos_power_1000_inverts_without_trigsimp():
    import sympy as sp

    from idapbc import MechanicalSystem

    M, q = _narrow(lambda q: sp.Rational(10001, 10000) - sp.cos(q - sp.Rational(7, 10)) ** 1000)
    s = MechanicalSystem("narrow", q, M, 0, sp.eye(2), angles=(True, True))
    f = sp.lambdify(q, s.M * s.Minv - sp.eye(2))  # trigsimp of this det never returned
    assert np.abs(np.array(f(0.2, 1.0), dtype=float)).max() < 1e-12


@pytest.mark.parametrize("field,make", [
    ("M \\(inertia matrix\\)", lambda q: {"M": [[10 ** 400, 0], [0, 1]]}),
    ("V \\(potential energy\\)", lambda q: {"V": 10 ** 400 * q[0] ** 2}),
    ("G \\(input matrix\\)", lambda q: {"G": [[1, 0], [0, -10 ** 309]]}),
])
def test_numbers_not_finite_as_floats_are_refused_at_construction(field, make):
    import sympy as sp

    from idapbc import MechanicalSystem
    from idapbc.errors import ExpressionTypeError

    q = sp.symbols("q1 q2", real=True)
    args = {"M": sp.eye(2), "V": q[0] ** 2, "G": sp.eye(2), **make(q)}
    with pytest.raises(ExpressionTypeError, match=field + ": contains a \\d{3}-digit number, which is not finite"):
        MechanicalSystem("toy", q, args["M"], args["V"], args["G"])
    tiny = sp.Rational(1, 10 ** 400)  # underflows to a finite 0.0: accepted
    assert MechanicalSystem("toy", q, [[1 + tiny, 0], [0, 1]], q[0] ** 2, sp.eye(2)).n == 2


# --------------------------------------------------------------------------- the corpus harness


def _corpus():
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "hostile_corpus.py"
    spec = importlib.util.spec_from_file_location("hostile_corpus", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("hostile_corpus", mod)  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod, {f"{c.cls}/{c.name}": c for c in mod.all_cases()}


def test_corpus_cases_test_what_they_say():
    mod, cases = _corpus()
    assert len(cases) == 334
    latin1 = cases["modelfile/encoding/latin1-name"].files["m.toml"]
    assert b"tw\xe9" in latin1
    with pytest.raises(UnicodeDecodeError):
        latin1.decode("utf-8")
    assert cases["modelfile/complex-vd/abs-squared"].steps[0].expect == "valid"  # abs(q1)**2 = q1**2
    assert cases["api/payload/Scenario-system"].steps[0].code.count(".load_system()") == 1
    debug = cases["cli/argparse/--debug verify nosuch"].steps[0]
    err = "Traceback (most recent call last):\n  ...\nModelError: x\nidapbc: error: unknown system 'nosuch'\n"
    assert debug.traceback_ok and mod.judge(debug, 2, "", err) == []
    assert mod.judge(mod.Step(argv=["x"]), 2, "", err)[0].startswith("traceback")  # elsewhere: a flag
    assert cases["modelfile/definiteness/M-tiny-but-positive"].steps[0].expect == "valid"
    # the values cases reach the value check (toy() has no parameter c1; toyc() has)
    assert "Plant.of(toyc()" in cases["api/misuse/Plant-values-10**400"].steps[0].code
    # batch cases run with 64-bit JAX, else they test only the x64 requirement
    assert "idapbc.configure()\ntry:" in cases["api/misuse/simulate_batch-empty-x0s"].steps[0].code
    assert "--friction=-1,0" in cases["cli/two-input/simulate--friction=-1,0"].steps[0].argv  # not an option
