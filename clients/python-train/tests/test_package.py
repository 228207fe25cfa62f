"""Package hygiene: the import graph of the training package has no circles, and the client
never imports the training package (the dependency points one way)."""

from __future__ import annotations

import ast
from pathlib import Path

import uav_env

import uav_env_train

PACKAGE = Path(uav_env_train.__file__).parent
CLIENT = Path(uav_env.__file__).parent


def imported_modules(path: Path, package: str) -> set[str]:
    """Every module of `package` that the file at `path` imports, anywhere in it (module level,
    inside functions and under TYPE_CHECKING alike), as dotted names."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: from .x import y, from . import x
                base = f"{package}.{base}" if base else package
            names.add(base)
            names |= {f"{base}.{a.name}" for a in node.names}
    return names


def import_graph() -> dict[str, set[str]]:
    modules = {f"uav_env_train.{p.stem}": p for p in PACKAGE.glob("*.py")}
    return {
        name: imported_modules(path, "uav_env_train") & set(modules) - {name}
        for name, path in modules.items()
    }


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle of `graph` (depth-first search), or None."""
    state: dict[str, str] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = "open"
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == "open":
                return [*stack[stack.index(nxt) :], nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        state[node] = "done"
        stack.pop()
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_cycle_finder_finds_circles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_the_training_package_has_no_import_circles():
    graph = import_graph()
    assert "uav_env_train.plots" in graph["uav_env_train.evaluation"]  # the graph sees lazy imports
    assert find_cycle(graph) is None, " -> ".join(find_cycle(graph) or [])


def test_the_client_never_imports_the_training_package():
    for path in CLIENT.rglob("*.py"):
        imported = imported_modules(path, "uav_env")
        assert not {m for m in imported if m.split(".")[0] == "uav_env_train"}, path
