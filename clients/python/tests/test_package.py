"""Package hygiene: heavy frameworks are imported only by their own adapter modules, and the
client's modules import each other without circles."""

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_core_and_gym_import_no_heavy_framework():
    code = (
        "import sys, uav_env, uav_env.gym, uav_env.render\n"
        "heavy = {'torch', 'torchrl', 'tensordict', 'stable_baselines3', 'pettingzoo', "
        "'matplotlib'} & set(sys.modules)\n"
        "assert not heavy, heavy\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_public_api():
    import uav_env

    for name in uav_env.__all__:
        assert hasattr(uav_env, name), name
    assert issubclass(uav_env.NotFound, uav_env.UavEnvError)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(package: str = "uav_env", skip: tuple[str, ...] = ()) -> dict[str, set[str]]:
    """Module -> the modules of `package` it imports anywhere in its source (lazy and
    TYPE_CHECKING imports included), for modules not under a `skip` prefix. `from . import m`
    of a submodule depends on `m`, not on the package's __init__."""
    files = {_module_name(p): p for p in (ROOT / package).rglob("*.py") if "_proto" not in p.parts}
    modules = {m: p for m, p in files.items() if not m.startswith(skip)}
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        here = module if path.name == "__init__.py" else module.rpartition(".")[0]
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = (
                    here.split(".")[: len(here.split(".")) - node.level + 1] if node.level else []
                )
                target = ".".join([*base, *([node.module] if node.module else [])])
                subs = [f"{target}.{a.name}" for a in node.names]
                names = subs if all(n in files for n in subs) else [target, *subs]
            else:
                continue
            deps |= {n for n in names if n in modules and n != module}
        graph[module] = deps
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = [stack.pop()]
            while component[-1] != v:
                component.append(stack.pop())
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return cycles


def test_the_cycle_finder_finds_a_circle():
    assert import_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert import_cycles({"a": {"b"}, "b": set()}) == []


def test_client_modules_import_without_circles():
    """Every module of the client package (the training application is its own package)."""
    graph = import_graph()
    assert {"uav_env.vector", "uav_env.connection", "uav_env.retry"} <= set(graph)
    assert "uav_env.connection" in graph["uav_env.vector"]
    assert import_cycles(graph) == []
