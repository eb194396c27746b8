"""The layers run one way (train → shields → colav_env) and no module imports itself back.

Every import statement of every module of the three packages counts, at any depth (inside
functions too), as an edge to the module it names; ``from pkg import name`` names the
submodule ``pkg.name`` when there is one.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("colav_env", "shields", "train")
#: which packages each package may import (itself aside)
ALLOWED = {"colav_env": set(), "shields": {"colav_env"}, "train": {"colav_env", "shields"}}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def import_graph() -> dict[str, set[str]]:
    """module → the project modules it imports (any depth)."""
    modules = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:  # relative: resolve against this module's package
                    pkg = name.split(".") if is_pkg else name.split(".")[:-1]
                    pkg = pkg[: len(pkg) - (node.level - 1)]
                    base = ".".join(pkg + ([base] if base else []))
                subs = [f"{base}.{a.name}" for a in node.names]
                targets = [s if s in modules else base for s in subs]
            for t in targets:
                while t and t not in modules:  # a.b.c -> the deepest project module named
                    t = t.rpartition(".")[0]
                if t and t != name:
                    edges.add(t)
        graph[name] = edges
    return graph


def test_the_import_graph_is_read_from_the_sources():
    graph = import_graph()
    assert "colav_env.step" in graph["colav_env.core"]  # an edge the parser must see
    assert "colav_env.core" in graph["shields.shield"]
    assert len(graph) > 30


def test_layers_import_only_downward():
    bad = [
        (m, t)
        for m, targets in import_graph().items()
        for t in targets
        if t.split(".")[0] != m.split(".")[0] and t.split(".")[0] not in ALLOWED[m.split(".")[0]]
    ]
    assert not bad, f"imports against the layering train -> shields -> colav_env: {bad}"


def find_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every cycle a depth-first search meets (empty iff the graph is acyclic)."""
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t) :] + [t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    return cycles


def test_no_import_cycles():
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == [["a", "b", "c", "a"]]
    assert find_cycles({"a": {"b", "c"}, "b": {"c"}, "c": set()}) == []
    cycles = find_cycles(import_graph())
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_the_documented_controller_example_runs():
    """docs/architecture.md's "A controller" example, run as written."""
    import re

    import numpy as np

    text = (ROOT / "docs" / "architecture.md").read_text()
    code = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    scope: dict = {}
    exec(compile(code, "<docs/architecture.md>", "exec"), scope)  # as if typed at a prompt
    env = scope["env"]
    env.reset(options={"q": [[0.0, 0.0], [3.0, 0.0]]})
    _, _, _, _, infos = env.step({a: np.array([1.0, 0.0]) for a in env.agents})
    assert infos["agent_0"]["braking"] == 1.0  # 3 m < 4 m, detected: it brakes
    assert env.info_keys[-1] == "braking" and env.core.controller.name == "brake"
