"""The package's structure: layers that import only downwards, no import circles, and JAX-free
name modules.

The layers, lowest first (a module may import its own layer and the ones below it):

    infra < world < envs < learn, adapters < evaluate < testing

The imports are read from the source (function-level ones included), so a lazy import inside a
function counts as much as one at the top.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "mars_jax"
LAYERS = {"infra": 0, "world": 1, "envs": 2, "learn": 3, "adapters": 3, "evaluate": 4, "testing": 5}


def _modules() -> dict[str, Path]:
    """Dotted name below ``mars_jax`` (``"envs.swarm"``) -> its file, ``__init__`` files aside."""
    return {
        ".".join(p.relative_to(PACKAGE).with_suffix("").parts): p
        for p in PACKAGE.rglob("*.py")
        if p.name != "__init__.py"
    }


def _imports() -> dict[str, set[str]]:
    """Module -> the package modules it imports anywhere in it (``from mars_jax.envs import
    swarm`` and ``from mars_jax.envs.swarm import SwarmEnv`` both count as ``envs.swarm``)."""
    modules = _modules()
    graph = {}
    for name, path in modules.items():
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("mars_jax"):
                below = node.module.removeprefix("mars_jax").removeprefix(".")
                for alias in node.names:
                    dotted = f"{below}.{alias.name}" if below else alias.name
                    deps |= {dotted} & modules.keys() or ({below} & modules.keys())
            elif isinstance(node, ast.Import):
                for alias in node.names:
                    deps |= {alias.name.removeprefix("mars_jax.")} & modules.keys()
        graph[name] = deps - {name}
    return graph


def test_every_module_sits_in_a_layer():
    strays = sorted(name for name in _modules() if name.split(".")[0] not in LAYERS)
    assert not strays, f"modules outside the layers {sorted(LAYERS)}: {strays}"


def _allowed(importer: str, imported: str) -> bool:
    """A module may import its own subpackage and any lower layer's."""
    own, other = importer.split(".")[0], imported.split(".")[0]
    return own == other or LAYERS[other] < LAYERS[own]


def test_layers_import_only_downwards():
    graph = _imports()
    upward = [
        f"{name} imports {dep}" for name, deps in graph.items() for dep in deps if not _allowed(name, dep)
    ]
    assert not upward, "imports against the layers:\n" + "\n".join(sorted(upward))


def test_the_import_reader_sees_imports():
    """The reader behind the layer checks finds what the envs import (a reader that saw
    nothing would pass every check above)."""
    graph = _imports()
    assert {"envs.types", "envs.base"} <= graph["envs.swarm"]
    assert "world.maps" in graph["world.lidar"] and "learn.checkpoint" in graph["evaluate.evaluation"]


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
    assert "envs.observations" not in reachable("envs.types")
    assert "envs.planners" not in reachable("envs.types")


def test_the_names_modules_are_leaves():
    """``observation_kinds``, ``rule_variants`` and ``cli`` import nothing of the package and
    no JAX, and neither do the ``__init__`` files on their way (the CLIs read them without
    loading JAX)."""
    graph = _imports()
    for leaf in ("envs.observation_kinds", "envs.rule_variants", "infra.cli"):
        assert graph[leaf] == set(), (leaf, graph[leaf])
        text = (PACKAGE / f"{leaf.replace('.', '/')}.py").read_text()
        assert "import jax" not in text
    for init in [PACKAGE / "__init__.py", *PACKAGE.glob("*/__init__.py")]:
        tree = ast.parse(init.read_text())
        eager = [n.module or "" for n in tree.body if isinstance(n, ast.ImportFrom)]
        assert not [m for m in eager if m.startswith(("mars_jax", "jax"))], init


def test_the_top_level_names_still_load():
    """``mars_jax.ExplorationEnv``, ``mars_jax.make`` and ``mars_jax.maze`` keep working."""
    import mars_jax
    from mars_jax.envs.exploration import ExplorationEnv
    from mars_jax.world import maze

    assert mars_jax.ExplorationEnv is ExplorationEnv and mars_jax.maze is maze
    assert callable(mars_jax.make)


def test_the_layer_rule_refuses_upward_and_sideways_imports():
    assert _allowed("envs.swarm", "world.maps") and _allowed("envs.swarm", "envs.base")
    assert not _allowed("world.maze", "envs.types")  # upward
    assert not _allowed("learn.dqn", "adapters.gymnax")  # sideways, between two floors of a layer
    assert not _allowed("infra.cli", "world.maze")


MAX_OWN_LINES = 60
ROOT = PACKAGE.parent


def _own_lines(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """A function's lines less its docstring's and its nested functions' (a factory's closures
    are their own functions)."""
    kinds = ast.FunctionDef | ast.AsyncFunctionDef
    nested = [n for n in ast.walk(fn) if n is not fn and isinstance(n, kinds)]
    inside = lambda n, m: m is not n and m.lineno <= n.lineno <= m.end_lineno  # noqa: E731
    outermost = [n for n in nested if not any(inside(n, m) for m in nested)]
    lines = fn.end_lineno - fn.lineno + 1 - sum(n.end_lineno - n.lineno + 1 for n in outermost)
    first = fn.body[0]
    if isinstance(first, ast.Expr) and isinstance(getattr(first.value, "value", None), str):
        lines -= first.end_lineno - first.lineno + 1
    return lines


def test_no_function_is_over_sixty_lines_of_its_own():
    files = [*PACKAGE.rglob("*.py"), ROOT / "train.py", ROOT / "eval.py"]
    files += [p for d in ("benchmarks", "experiments", "examples") for p in (ROOT / d).glob("*.py")]
    long = [
        f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({_own_lines(node)} lines)"
        for path in files
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and _own_lines(node) > MAX_OWN_LINES
    ]
    assert not long, "functions over 60 lines of their own:\n" + "\n".join(long)
    sample = ast.parse("def f():\n    '''doc'''\n" + "    x = 1\n" * 61).body[0]
    assert _own_lines(sample) == 62  # the def line and 61 of body: the count sees a long function
