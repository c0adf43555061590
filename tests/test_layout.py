"""The package's structure: no module imports one that imports it back (the structure drawn
from the imports, function-level ones included, has no circle), and the leaves stay leaves."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "mars_jax"


def _imports() -> dict[str, set[str]]:
    """Module name -> the package modules it imports (anywhere in it)."""
    modules = {p.stem for p in PACKAGE.glob("*.py")} - {"__init__"}
    graph = {}
    for name in modules:
        deps = set()
        for node in ast.walk(ast.parse((PACKAGE / f"{name}.py").read_text())):
            if isinstance(node, ast.ImportFrom) and node.module == "mars_jax":
                deps |= {a.name for a in node.names} & modules
            elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("mars_jax."):
                deps |= {node.module.split(".")[1]} & modules
        graph[name] = deps - {name}
    return graph


def test_no_import_circles():
    graph = _imports()

    def reachable(start: str) -> set[str]:
        seen, stack = set(), [start]
        while stack:
            for dep in graph[stack.pop()]:
                if dep not in seen:
                    seen.add(dep)
                    stack.append(dep)
        return seen

    circles = sorted(name for name in graph if name in reachable(name))
    assert not circles, f"modules on an import circle: {circles}"
    assert "observations" not in reachable("types") and "planners" not in reachable("types")


def test_the_names_modules_are_leaves():
    """``kinds``, ``readings`` and ``cli`` import nothing of the package (the CLIs read them
    without loading JAX)."""
    graph = _imports()
    for leaf in ("kinds", "readings", "cli"):
        assert graph[leaf] == set(), (leaf, graph[leaf])
        text = (PACKAGE / f"{leaf}.py").read_text()
        assert "import jax" not in text
