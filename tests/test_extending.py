"""docs/extending.md, followed to the letter: its toy controller, toy system, toy estimator and toy
engine modules, taken verbatim from the page, registered by IDAPBC_PLUGINS alone, run through the CLI."""

import re
import sys
from pathlib import Path

import numpy as np
import pytest

from cli_helpers import run_json as _json
from idapbc.cli import main
from idapbc.core import registry
from idapbc.errors import GainError

DOC = Path(__file__).resolve().parents[1] / "docs" / "extending.md"
PLUGINS = ("toy_controller", "toy_system", "toy_estimator", "toy_engine")
PI = "3.141592653589793"


def _module(name: str) -> str:
    """The python code block that follows 'Save it as `name.py`' in the page."""
    text = DOC.read_text()
    at = text.index(f"Save it as `{name}.py`")
    return re.search(r"```python\n(.*?)```", text[at:], re.S).group(1)


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    for name in PLUGINS:
        (tmp_path / f"{name}.py").write_text(_module(name))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setenv("IDAPBC_PLUGINS", "toy_system,toy_controller,toy_estimator,toy_engine")
    yield
    registry.unregister(controller="toy-damped", system="toy-oscillator", estimator="toy", engine="toy-rk4")
    registry._loaded.difference_update(PLUGINS)
    for name in PLUGINS:
        sys.modules.pop(name, None)


def test_toy_controller_and_system_on_the_command_line(plugins, capsys):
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


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_toy_estimator_on_the_command_line(plugins, capsys):
    """The page's estimator (a subclass of Estimator registered from outside the package) drives
    the adaptive-friction controller on the Acrobot; kappa = 0 is the built-in gradient law."""
    from idapbc.control.estimation.estimators import ESTIMATORS, Estimator

    entry = registry.estimators()["toy"]
    assert issubclass(entry.cls, Estimator) and ESTIMATORS["toy"] is entry.cls
    assert registry.estimator_schema("toy")["kappa"][:3] == ("float", 1.0, "nonnegative")
    assert main(["simulate", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "--est-kappa" in text and "extra normalisation weight of the toy gradient law [nonnegative]" in text
    assert "toy (gradient with extra normalisation (toy))" in text

    common = ["simulate", "acrobot", "--controller", "adaptive-friction", "--friction", "2", "--x0", f"{PI},0,0,0",
              "--t1", "2", "--samples", "21", "--json"]
    grad = _json(capsys, common + ["--estimator", "gradient"])
    same = _json(capsys, common + ["--estimator", "toy", "--est-kappa", "0"])
    toy = _json(capsys, common + ["--estimator", "toy"])  # the registered default, kappa 1
    for run in (grad, same, toy):
        assert run["solver_status"] == "success"
    assert toy["scenario"]["estimator"] == "toy" and toy["scenario"]["estimator_gains"] == \
        {"kappa": 1.0, "gamma": 1.0, "lam": 5.0}
    est = toy["estimation"]
    assert est["estimator"] == "toy" and est["excitation"] == "det(Phi_f^T Phi_f)"
    assert est["estimate_initial"] == [0.0] and 0 < est["estimate_final"][0] < grad["estimation"]["estimate_final"][0]
    np.testing.assert_allclose(same["x"], grad["x"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(same["estimation"]["estimate_final"], grad["estimation"]["estimate_final"], rtol=1e-9)
    assert not np.allclose(toy["x"], grad["x"], atol=1e-9)  # x holds the controller states as well


def test_toy_estimator_from_python_and_its_errors(plugins, capsys):
    from idapbc.control.controllers.estimated_gains import make_estimated_controller
    from idapbc.design.acrobot import acrobot_design

    design = acrobot_design()
    c = make_estimated_controller("composite", "adaptive-friction", design, estimator="toy", kappa=0.5, gamma=2.0)
    assert c.estimator_object.kappa == 0.5 and c.estimator_object.gamma == 2.0
    assert c.gain_values()["estimator_options"] == {"kappa": 0.5}
    # the composite certificate uses the default error gain -d correction / d theta_hat
    assert c.certify(samples=10).passed
    with pytest.raises(GainError, match="does not take mu"):
        make_estimated_controller("ce", "adaptive-friction", design, estimator="toy", mu=0.1)
    with pytest.raises(GainError, match="adaptive-potential-st"):
        make_estimated_controller("ce", "adaptive-potential-st", design, estimator="toy")
    for argv, needle in ((["--est-kappa", "abc"], "kappa"), (["--est-a", "2"], "does not take a (--est-a)")):
        code = main(["simulate", "acrobot", "--controller", "adaptive-friction", "--estimator", "toy", *argv])
        err = capsys.readouterr().err
        assert code == 2 and needle in err and len(err.strip().split("\n")) == 1, err


@pytest.mark.slow  # over 8 s on 2 cores: outside the default tier
def test_toy_engine_runs_the_loop_as_diffrax_does(plugins, capsys):
    """The page's RK4 engine, registered from outside the package: the CLI offers it, the run's
    verdict and storage come from the same assembly, and its trajectory agrees with diffrax's to
    the accuracy of a fixed step of 5 ms."""
    import idapbc
    from idapbc.design.acrobot import acrobot_design
    from idapbc.errors import SimulationInputError

    assert "toy-rk4" in registry.engine_names()
    assert main(["simulate", "--help"]) == 0
    assert "toy-rk4 (fixed-step RK4 in NumPy (toy))" in " ".join(capsys.readouterr().out.split())

    common = ["simulate", "acrobot", "--x0", "0.4,0,0,0", "--t1", "5", "--samples", "51", "--json"]
    rk4 = _json(capsys, common + ["--engine", "toy-rk4"])
    ref = _json(capsys, common + ["--engine", "jax"])
    assert rk4["engine"] == "toy-rk4" and rk4["solver_status"] == "success" and rk4["steps"] == 50 * 20
    assert rk4["outcome"]["verdict"] == ref["outcome"]["verdict"]
    np.testing.assert_allclose(rk4["x"], ref["x"], atol=1e-6)
    np.testing.assert_allclose(rk4["Hd"], ref["Hd"], atol=1e-6)
    np.testing.assert_allclose(rk4["u"], ref["u"], atol=1e-5)

    design = acrobot_design()
    ctrl = idapbc.IDAPBC(design)
    far = idapbc.simulate(design.system, ctrl, [0.4, 0, 0, 0], 5.0, engine="toy-rk4", divergence=0.41, samples=11)
    assert far.status is idapbc.Status.DIVERGED and 0 < far.t_final < 5.0 and np.isnan(far.y[-1]).all()
    with pytest.raises(SimulationInputError, match="engine 'toy-rk4' runs continuous-time loops only"):
        idapbc.simulate(design.system, ctrl, [0.4, 0, 0, 0], 1.0, engine="toy-rk4", sample_period=0.01)
    with pytest.raises(SimulationInputError, match="registered single-run engine"):
        idapbc.simulate_batch(design.system, ctrl, [[0.4, 0, 0, 0]], 1.0, engine="toy-rk4")
    with pytest.raises(GainError, match="built in"):
        registry.register_engine("c", object)
