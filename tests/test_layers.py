"""The package's layers: records and the graph import without OpenCL, and no module of
``ssr_cl`` imports, at any depth or inside a function, a module that imports it back."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "ssr_cl"

# modules that must import (and work) on a machine without pyopencl
PURE = ("ssr_cl.graph", "ssr_cl.graph.describe", "ssr_cl.graph.placement", "ssr_cl.graph.packing", "ssr_cl.adapt",
        "ssr_cl.mode_choice", "ssr_cl.settings", "ssr_cl.aov", "ssr_cl.ssr_params", "ssr_cl.ssr_methods",
        "ssr_cl.overrides", "ssr_cl.bvh", "ssr_cl.bvh_build")


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph() -> dict[str, set[str]]:
    """module -> the ssr_cl modules it imports (anywhere in its body)."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            for t in targets:
                if t in modules and t != name and not name.startswith(t + "."):
                    graph[name].add(t)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state and (cycle := visit(n)):
                return cycle
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (cycle := visit(m)):
            return cycle
    return None


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle_in_the_package():
    graph = import_graph()
    assert "ssr_cl.executor" in graph and "ssr_cl.graph.plan" in graph
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph))


def test_graph_and_records_do_not_import_the_device_layers():
    graph = import_graph()
    low = [m for m in graph if m.startswith("ssr_cl.graph") or m in PURE]
    device_side = {"ssr_cl.executor", "ssr_cl.stage", "ssr_cl.transfer", "ssr_cl.pipeline",
                   "ssr_cl.devices", "ssr_cl.renderer", "ssr_cl.programs"}
    for m in low:
        reach, todo = set(), [m]
        while todo:
            for n in graph[todo.pop()]:
                if n not in reach:
                    reach.add(n)
                    todo.append(n)
        assert not reach & device_side, f"{m} reaches {sorted(reach & device_side)}"
        assert not any(r.startswith("ssr_cl.passes") for r in reach), m


@pytest.mark.parametrize("module", PURE)
def test_imports_without_pyopencl(module):
    code = ("import sys; sys.modules['pyopencl'] = None\n"
            f"import {module}\n"
            "assert 'pyopencl' not in sys.modules or sys.modules['pyopencl'] is None\n")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
