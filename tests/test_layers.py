"""The package's shape: layers one way, no import cycle, small modules, a small root, no private imports.

The layers contract itself is import-linter's (``lint-imports``, configured in pyproject.toml and run
by ``.ci/run``); these tests check what it does not: cycles inside a layer, the size of modules and
of the package root, and imports of other packages' private modules.
"""

from __future__ import annotations

import ast
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "idapbc"


def _modules() -> dict[str, Path]:
    out = {}
    for path in SRC.rglob("*.py"):
        parts = path.relative_to(SRC.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _resolve(module: str, is_pkg: bool, node: ast.ImportFrom | ast.Import, known: set[str]) -> list[str]:
    if isinstance(node, ast.Import):
        targets = [a.name for a in node.names]
    else:
        if node.level:
            base = module if is_pkg else module.rsplit(".", 1)[0]
            for _ in range(node.level - 1):
                base = base.rsplit(".", 1)[0]
            base = base + ("." + node.module if node.module else "")
        else:
            base = node.module or ""
        targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
    out = []
    for t in targets:
        if not t.startswith("idapbc"):
            continue
        while t not in known and "." in t:
            t = t.rsplit(".", 1)[0]
        out.append(t)
    return out


def import_graph() -> dict[str, set[str]]:
    """Every ``import`` statement of the package, those inside functions included."""
    mods = _modules()
    known = set(mods)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for name, path in mods.items():
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                graph[name].update(t for t in _resolve(name, path.name == "__init__.py", node, known) if t != name)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_at_all():
    found = cycles(import_graph())
    assert not found, f"import cycles (function-local imports included): {found}"


def test_no_module_imports_the_package_root():
    # the root only re-exports; a module importing it would depend on every layer
    graph = import_graph()
    bad = sorted(m for m, deps in graph.items() if "idapbc" in deps and m not in ("idapbc", "idapbc.__main__"))
    assert not bad, f"modules importing the package root instead of the defining module: {bad}"


def test_no_module_over_500_lines():
    long = {str(p.relative_to(SRC)): n for p in SRC.rglob("*.py")
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > 500}
    assert not long, f"modules over 500 lines: {long}"


def test_the_package_root_is_small():
    root = sorted(p.name for p in SRC.glob("*.py") if p.name not in ("__init__.py", "__main__.py"))
    assert len(root) <= 8, f"the package root holds {len(root)} modules: {root}"


def test_no_private_module_of_another_package_is_imported():
    pattern = re.compile(r"\b(diffrax\._\w+|equinox\.internal|jax\._src)\b")
    hits = [f"{p.relative_to(SRC)}:{i}" for p in SRC.rglob("*.py")
            for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
            if pattern.search(line) and re.search(r"^\s*(from|import)\s", line)]
    assert not hits, f"private imports: {hits}"


def test_every_exception_lives_in_errors_and_is_an_idapbc_error():
    import idapbc.errors as errors

    defined = []
    for path in SRC.rglob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef) and any(
                    (isinstance(b, ast.Name) and (b.id.endswith(("Error", "Exception")) or b.id in ("Exception", "ValueError")))
                    for b in node.bases):
                defined.append((path.relative_to(SRC).as_posix(), node.name))
    outside = [d for d in defined if d[0] != "errors.py" and not d[1].startswith("_")]
    assert not outside, f"exception classes outside errors.py: {outside}"
    for name in dir(errors):
        obj = getattr(errors, name)
        if isinstance(obj, type) and issubclass(obj, Exception) and obj.__module__ == errors.__name__:
            assert issubclass(obj, errors.IDAPBCError), name


@pytest.mark.subprocess
def test_import_linter_contracts_hold():
    exe = shutil.which("lint-imports")
    if exe is None:
        pytest.skip("import-linter is not installed (pip install '.[lint]')")
    res = subprocess.run([exe], capture_output=True, text=True, cwd=SRC.parents[1],
                         env={**os.environ, "PYTHONPATH": str(SRC.parent)})
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    assert "0 broken" in res.stdout


def test_import_idapbc_exposes_the_public_api_only():
    import idapbc

    public = set(dir(idapbc))
    assert {"simulate", "Scenario", "run_sweep", "register_estimator", "register_controller", "IDAPBC",
            "AdaptiveFriction", "acrobot_design", "configure", "__version__"} <= public
    assert not {n for n in public if n.startswith("_") and n != "__version__"}
    assert callable(idapbc.simulate)
    assert sys.modules["idapbc"].__class__.__name__ == "module"  # no swapped package class
