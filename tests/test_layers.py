"""The architecture rules, checked on the source: layers point one way, no import cycles,
functions fit on a screen.

Layers: engine -> data -> collect/agents/envs -> runs -> train -> sweep -> report -> cli. ``errors``, ``fs``,
``flags`` and ``_version`` sit below everything; the top-level package (the public API) above all but
the CLI. Every import counts, including the lazy ones inside functions: a cycle through a
function-level import is still a cycle.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "offbench"
RANK = {"errors": 0, "fs": 0, "flags": 0, "_version": 0, "engine": 0.5, "data": 1, "collect": 2,
        "agents": 2, "envs": 2, "runs": 2.5, "train": 3, "sweep": 3.5, "ope": 3.7, "report": 4,
        "": 5, "api": 5, "cli": 6}
MAX_FUNCTION_LINES = 80


def _module_name(path: Path) -> str:
    parts = ("offbench", *path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in ROOT.rglob("*.py")}


def _imports(name: str) -> set[str]:
    """The offbench modules ``name`` imports (a ``from pkg import sub`` names the submodule)."""
    tree = ast.parse(MODULES[name].read_text())
    package = name if MODULES[name].name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1]
                                + ([base] if base else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in MODULES else base)
    return {m for m in found if m in MODULES and m != name}


GRAPH = {name: _imports(name) for name in MODULES}


def _layer(name: str) -> str:
    parts = name.split(".")
    return parts[1] if len(parts) > 1 else ""


def test_layers_point_one_way():
    wrong = sorted(f"{a} imports {b}" for a, deps in GRAPH.items() for b in deps
                   if RANK[_layer(b)] > RANK[_layer(a)])
    assert not wrong, wrong


def test_collect_agents_envs_do_not_import_each_other_upwards():
    # Peers on one layer: collect may use agents and envs; agents and envs use neither collect.
    wrong = sorted(f"{a} imports {b}" for a, deps in GRAPH.items() for b in deps
                   if _layer(a) in ("agents", "envs") and _layer(b) == "collect")
    assert not wrong, wrong


def test_no_import_cycles():
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in GRAPH:
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_the_checker_sees_a_cycle(monkeypatch):
    # The cycle test above must be able to fail: a two-module cycle is found.
    fake = {**GRAPH, "offbench.fs": GRAPH["offbench.fs"] | {"offbench.errors"},
            "offbench.errors": GRAPH["offbench.errors"] | {"offbench.fs"}}
    monkeypatch.setattr(f"{__name__}.GRAPH", fake)
    with pytest.raises(AssertionError):
        test_no_import_cycles()


def test_functions_fit_on_a_screen():
    # The package and its tests (bench/ and scripts/ are allowed longer scripts).
    paths = [*MODULES.values(), *Path(__file__).resolve().parent.rglob("*.py")]
    long = []
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{path.name}:{node.name}: {lines} lines")
    assert not long, long
