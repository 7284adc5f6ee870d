"""docs/extending.md, followed to the letter: its toy controller and toy system modules, taken
verbatim from the page, registered by IDAPBC_PLUGINS alone, run through the CLI."""

import re
import sys
from pathlib import Path

import numpy as np
import pytest

from cli_helpers import run_json as _json
from idapbc.cli import main
from idapbc.core import registry

DOC = Path(__file__).resolve().parents[1] / "docs" / "extending.md"


def _module(name: str) -> str:
    """The python code block that follows 'Save it as `name.py`' in the page."""
    text = DOC.read_text()
    at = text.index(f"Save it as `{name}.py`")
    return re.search(r"```python\n(.*?)```", text[at:], re.S).group(1)


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    for name in ("toy_controller", "toy_system"):
        (tmp_path / f"{name}.py").write_text(_module(name))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("IDAPBC_PLUGINS", "toy_system,toy_controller")
    yield
    registry.unregister(controller="toy-damped", system="toy-oscillator")
    registry._loaded.difference_update({"toy_system", "toy_controller"})
    for name in ("toy_controller", "toy_system"):
        sys.modules.pop(name, None)


def test_toy_controller_and_system_through_the_cli(plugins, capsys):
    assert "toy-oscillator" in registry.systems() and "toy-damped" in registry.controllers()
    # the registry's schema reached the CLI's help, with its default
    assert main(["simulate", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--scale" in text and "factor on the damping injection u_di [positive]" in text
    assert "(default: 2.0)" in text

    report = _json(capsys, ["verify", "toy-oscillator", "--json", "--samples", "20"])
    assert report["passed"] is True and report["system"] == "toy-oscillator"

    common = ["simulate", "toy-oscillator", "--t1", "5", "--samples", "51", "--json"]
    base = _json(capsys, common)  # ida-pbc on the toy system
    same = _json(capsys, common + ["--controller", "toy-damped", "--scale", "1"])
    more = _json(capsys, common + ["--controller", "toy-damped"])  # the registered default, scale 2
    assert more["scenario"]["gains"]["scale"] == 2.0
    for run in (base, same, more):
        assert run["solver_status"] == "success"
        hd = np.array(run["Hd"])
        assert np.all(np.diff(hd) <= 1e-9 * hd[0])  # Hd decreases for any scale > 0
    # scale 1 is classical IDA-PBC; scale 2 damps differently
    np.testing.assert_allclose(same["x"], base["x"], rtol=1e-9, atol=1e-12)
    assert not np.allclose(more["x"], base["x"], atol=1e-6)
    assert more["scenario"]["controller"] == "toy-damped" and more["scenario"]["system"] == "toy-oscillator"


def test_toy_gain_is_validated_by_its_schema(plugins, capsys):
    code = main(["simulate", "toy-oscillator", "--controller", "toy-damped", "--scale", "abc", "--t1", "1"])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("idapbc: error:") and "scale" in err and len(err.strip().split("\n")) == 1
