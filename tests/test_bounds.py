"""Every option bounded: a value past what an engine can represent is refused in one line."""

import pytest

from idapbc.cli import main


@pytest.mark.parametrize("engine", ["c", "jax"])
def test_max_steps_beyond_the_step_counters_is_refused(engine, capsys):
    assert main(["simulate", "acrobot", "--max-steps", str(10 ** 19), "--t1", "1", "--engine", engine]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "max_steps must be at most 2147483647" in err
