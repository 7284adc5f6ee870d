"""Scenario: serialisation, realisation, bit-identical re-runs; import hygiene of the package."""

import ast
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cli_helpers import run_json as _simulate_json
from idapbc import SimulationInputError
from idapbc.runs.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "idapbc"
ACROBOT_TOML = str(SRC / "data" / "acrobot.toml")


def test_round_trip_json_and_toml(tmp_path):
    sc = Scenario("acrobot", controller="adaptive-friction", gains={"gamma": [[2.0]], "psi1_gain": 0.5},
                  params={"c1": 2.5}, friction=1.5, x0=[3.0, 0, 0, 0], t1=4, samples=11, rtol=1e-7)
    d = sc.to_dict()
    assert json.loads(json.dumps(d)) == d  # plain JSON types
    assert Scenario.from_dict(d) == sc and Scenario.from_dict(json.loads(sc.to_json())) == sc
    assert d["friction"] == [1.5] and d["t1"] == 4.0 and d["gains"]["gamma"] == [[2.0]]
    with pytest.raises(TypeError):  # frozen, including its mappings
        sc.gains["gamma"] = 3.0
    toml = tmp_path / "run.toml"
    toml.write_text('system = "acrobot"\ncontroller = "adaptive-friction"\nfriction = [1.5]\nx0 = [3.0, 0, 0, 0]\n'
                    't1 = 4.0\nsamples = 11\nrtol = 1e-7\nparams = { c1 = 2.5 }\n'
                    '[gains]\ngamma = [[2.0]]\npsi1_gain = 0.5\n')
    assert Scenario.from_file(str(toml)) == sc
    out = tmp_path / "out.json"
    out.write_text(json.dumps({"status": "success", "x": [[0.0]], "scenario": d}))
    assert Scenario.from_file(str(out)) == sc
    out.write_text(json.dumps({"status": "success"}))
    with pytest.raises(SimulationInputError, match="scenario"):
        Scenario.from_file(str(out))


@pytest.mark.parametrize("kw,field", [
    ({"t1": 0}, "t1"), ({"t1": float("nan")}, "t1"), ({"x0": [float("inf"), 0, 0, 0]}, "x0"),
    ({"samples": 1}, "samples"), ({"rtol": -1.0}, "rtol"), ({"max_steps": 0}, "max_steps"),
    ({"params": {"c1": "a"}}, "params"), ({"friction": "abc"}, "friction"),
])
def test_bad_fields_are_named(kw, field):
    with pytest.raises(SimulationInputError) as info:
        Scenario("acrobot", **kw)
    assert str(info.value).startswith(f"{field}: ")


def test_unknown_fields_and_format_are_refused():
    with pytest.raises(SimulationInputError, match="unknown field"):
        Scenario.from_dict({"system": "acrobot", "tl": 3})
    with pytest.raises(SimulationInputError, match="format"):
        Scenario.from_dict({"system": "acrobot", "format": 99})


def test_realise_fills_every_default():
    r = Scenario("disk-on-disk", controller="adaptive-potential-st").realise()
    full = r.scenario
    assert full.t1 == 100.0 and full.x0 == (0.0, 0.1, 0.0, 0.0)
    assert full.xi0 == tuple(np.ravel(r.controller.default_xi0()))
    from idapbc.control.controllers.gains import damping_matched_psi1_gain

    # the disk-on-disk's registered default for Psi1, evaluated on its design
    assert full.gains["psi1_gain"] == damping_matched_psi1_gain(r.design)
    assert tuple(full.gains["uncertain"]) == ("theta",) and full.gains["gamma"] == 1.0
    again = Scenario.from_dict(json.loads(full.to_json())).realise()
    assert again.scenario == full  # a realised scenario is a fixed point


def test_changed_model_file_is_refused(tmp_path):
    path = tmp_path / "acrobot.toml"
    shutil.copy(ACROBOT_TOML, path)
    sc = Scenario.from_model_file(str(path), t1=1.0)
    assert len(sc.system_hash) == 64
    sc.load_system()  # unchanged: fine
    path.write_text(path.read_text() + "\n# an edit\n")
    with pytest.raises(SimulationInputError, match="system_hash.*changed"):
        sc.realise()


def test_json_output_reruns_bit_identically(tmp_path, capsys):
    """The done-when check of issue 9 (the disk-on-disk's derived defaults: the fixed point above)."""
    argv = ["simulate", "acrobot", "--controller", "adaptive-friction", "--friction", "2", "--gamma", "1.5",
            "--x0", "3,0.1,0,0", "--t1", "2", "--samples", "21", "--json"]
    first = _simulate_json(capsys, argv)
    assert first["scenario"]["system"] == argv[1]
    path = tmp_path / "first.json"
    path.write_text(json.dumps(first))
    second = _simulate_json(capsys, ["simulate", "--scenario", str(path), "--json"])
    assert second["scenario"] == first["scenario"]
    a, b = np.array(first["x"]), np.array(second["x"])
    assert a.shape == b.shape and np.array_equal(a, b)  # bit for bit
    assert a.tobytes() == b.tobytes()
    # a flag overrides a field of the scenario file, the others stay
    from idapbc.cli import build_parser
    from idapbc.cli.scenario_args import scenario_from_args

    args = build_parser().parse_args(["simulate", "--scenario", str(path), "--t1", "1"])
    sc = scenario_from_args(args)
    assert sc == Scenario.from_dict(first["scenario"]).replace(t1=1.0)


def test_model_file_scenario_carries_its_hash(capsys):
    out = _simulate_json(capsys, ["simulate", ACROBOT_TOML, "--t1", "1", "--samples", "5", "--json"])
    import hashlib

    assert out["scenario"]["system_hash"] == hashlib.sha256(Path(ACROBOT_TOML).read_bytes()).hexdigest()


# --------------------------------------------------------------------------- import hygiene

def _module_imports() -> dict[str, set[str]]:
    """Module-level idapbc imports of every module of src/idapbc (function bodies excluded)."""
    graph = {}
    for path in SRC.rglob("*.py"):
        rel = path.relative_to(SRC.parent).with_suffix("")
        parts = list(rel.parts)
        is_pkg = parts[-1] == "__init__"
        if is_pkg:
            parts = parts[:-1]
        name = ".".join(parts)
        package = name if is_pkg else ".".join(parts[:-1])
        tree = ast.parse(path.read_text(), str(path))
        deps = set()
        for node in tree.body:  # module level only (also inside if/try at top level)
            stack = [node]
            while stack:
                n = stack.pop()
                if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef, ast.Lambda)):
                    continue
                if isinstance(n, ast.Import):
                    deps |= {a.name for a in n.names if a.name.split(".")[0] == "idapbc"}
                elif isinstance(n, ast.ImportFrom):
                    if n.level:
                        base = package.split(".")
                        base = base[:len(base) - (n.level - 1)]
                        mod = ".".join(base + ([n.module] if n.module else []))
                    else:
                        mod = n.module or ""
                    if mod.split(".")[0] != "idapbc":
                        continue
                    deps.add(mod)
                    for a in n.names:  # "from . import x" may import a submodule
                        deps.add(f"{mod}.{a.name}")
                else:
                    stack.extend(ast.iter_child_nodes(n))
        graph[name] = deps
    return {m: {d for d in deps if d in graph and d != m} for m, deps in graph.items()}


def test_no_module_outside_cli_imports_cli():
    graph = _module_imports()
    assert "idapbc.cli" in graph and "idapbc.runs.scenario" in graph
    offenders = {m: sorted(d for d in deps if d == "idapbc.cli" or d.startswith("idapbc.cli."))
                 for m, deps in graph.items()
                 if not (m == "idapbc.cli" or m.startswith("idapbc.cli.") or m == "idapbc.__main__")}
    assert not {m: d for m, d in offenders.items() if d}


def test_import_graph_has_no_cycles():
    graph = _module_imports()
    # importing a module first imports its parent packages: a package importing its child
    # is not a cycle, but a child importing back into a module that imports it is.
    state: dict[str, int] = {}
    cycles = []

    def visit(m, path):
        state[m] = 1
        for d in sorted(graph[m]):
            if state.get(d) == 1:
                cycles.append(path[path.index(d):] + [d] if d in path else [m, d])
            elif d not in state:
                visit(d, path + [d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, cycles


def _run_python(code: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(SRC.parent))
    env.pop("MPLBACKEND", None)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)


def test_import_changes_no_global_state():
    code = """
import matplotlib, jax
backend = dict.__getitem__(matplotlib.rcParams, "backend")
devices = jax.config.jax_num_cpu_devices
import idapbc, idapbc.analysis.plotting, idapbc.sim.runner, idapbc.sim.batch, idapbc.experiments.report
assert not jax.config.jax_enable_x64, "x64 turned on at import"
assert jax.config.jax_num_cpu_devices == devices, "cpu devices changed at import"
assert dict.__getitem__(matplotlib.rcParams, "backend") == backend, "backend changed at import"
assert "matplotlib.pyplot" not in __import__("sys").modules, "pyplot imported"
from idapbc import simulate  # the function
assert callable(simulate) and simulate.__module__ == "idapbc.sim.runner", simulate
print("ok")
"""
    r = _run_python(code)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr


def test_numerics_without_x64_say_the_line_to_add():
    code = """
import idapbc
try:
    idapbc.simulate(None, None, [0.0], 1.0)
except idapbc.IDAPBCError as exc:
    print(type(exc).__name__, "|", exc)
idapbc.configure()
idapbc.require_x64()
print("configured")
"""
    r = _run_python(code)
    assert r.returncode == 0, r.stderr
    first, second = r.stdout.strip().split("\n")
    assert first.startswith("PrecisionError |") and "idapbc.configure()" in first and "jax_enable_x64" in first
    assert second == "configured"
