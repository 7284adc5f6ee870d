"""Every option bounded: a value past what an engine can represent is refused in one line."""

import pytest

from idapbc.cli import main


@pytest.mark.parametrize("engine", ["c", "jax"])
def test_max_steps_beyond_the_step_counters_is_refused(engine, capsys):
    assert main(["simulate", "acrobot", "--max-steps", str(10 ** 19), "--t1", "1", "--engine", engine]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "max_steps must be at most 2147483647" in err


def test_definiteness_has_a_stated_tolerance():
    """A smallest eigenvalue of 6.25e-18 against entries of size 1 is singular in double precision."""
    import sympy as sp

    from idapbc.model.systems.definiteness import PD_RTOL, check_definite

    q = sp.Symbol("q")
    assert not check_definite(sp.Matrix([[1, 0], [0, 6.25e-18]]), [q], [-2], [2]).ok
    assert check_definite(sp.Matrix([[1, 0], [0, 1e-4]]), [q], [-2], [2]).ok
    # state dependent, found by the search: 1e-13 + (q - 1)^2 on the diagonal is positive, but below tolerance at q = 1
    tiny = check_definite(sp.Matrix([[1, 0], [0, sp.Rational(1, 10 ** 13) + (q - 1) ** 2]]), [q], [-2], [2])
    assert not tiny.ok and tiny.min_eig < PD_RTOL


def test_a_pole_of_the_inertia_at_the_origin_is_refused(tmp_path, capsys):
    from pathlib import Path

    from idapbc.cli import main

    text = (Path(__file__).parent / "data" / "two-pendulums.toml").read_text()
    path = tmp_path / "pole.toml"
    path.write_text(text.replace('inertia = [["a", 0], [0, "a"]]', 'inertia = [["1/q1**2", 0], [0, "a"]]'))
    assert main(["verify", str(path)]) == 2
    err = capsys.readouterr().err
    assert "not positive definite" in err and "'q1': 0.0" in err


@pytest.mark.parametrize("kind", ["fifo", "dev-zero", "format-true", "deep", "huge-int"])
def test_hostile_scenario_files_are_one_line_errors(kind, tmp_path, capsys):
    import os

    path = tmp_path / "s.json"
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "dev-zero":
        os.symlink("/dev/zero", path)
    elif kind == "format-true":
        path.write_text('{"format": true, "system": "acrobot"}')
    elif kind == "deep":
        path.write_text("[" * 100000 + "]" * 100000)
    else:
        path.write_text('{"system": "acrobot", "t1": ' + "9" * 500 + "}")
    assert main(["simulate", "--scenario", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("idapbc: error:"), err


@pytest.mark.parametrize("argv, needle", [
    (["--sample-period", "2.5e-6", "--t1", "20"], "8000000 periods"),
    (["--controller", "adaptive-friction", "--estimator", "concurrent", "--est-record-every", "1e-6", "--t1", "1"],
     "recording periods"),
])
def test_period_options_that_would_run_for_hours_are_refused(argv, needle, capsys):
    assert main(["simulate", "acrobot", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err


def test_abs_in_vd_is_a_one_line_refusal_not_a_traceback(tmp_path, capsys):
    from pathlib import Path

    text = (Path(__file__).parent / "data" / "two-pendulums.toml").read_text()
    path = tmp_path / "absvd.toml"
    path.write_text(text.replace('Vd = "k*(q1**2 + q2**2)/2"', 'Vd = "k*(abs(q1) + q1**2 + q2**2)/2"'))
    assert main(["verify", str(path)]) in (1, 2)
    err = capsys.readouterr().err
    assert "Traceback" not in err and "DiracDelta" in err and "smooth" in err
