"""Timing helpers shared by the benchmark scripts: medians over repeats, compile excluded."""

from __future__ import annotations

import datetime
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from mars_jax.infra.machine import cpu_name


def time_jax(fn: Callable, *args, repeats: int = 5) -> float:
    """Median wall time (s) of ``fn(*args)`` after one warm-up call (compilation excluded)."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def time_python(fn: Callable, items: list, repeats: int = 3) -> float:
    """Median over repeats of the mean time (s) per item of ``fn(item)``."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for item in items:
            fn(item)
        times.append((time.perf_counter() - start) / len(items))
    return statistics.median(times)


def machine() -> dict:
    """What ran the benchmark."""
    return {
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "jax": jax.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def write_json(path: str | Path, payload: dict) -> Path:
    """Write ``payload`` as JSON via a temporary file (an interrupted run leaves the old file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2) + "\n")
    tmp.replace(path)
    return path


def paired_ratio(ours: list[float], theirs: list[float]) -> float:
    """The median of the per-pair ratios ours / theirs (calls timed one after the other)."""
    return statistics.median(a / b for a, b in zip(ours, theirs, strict=True))


def markdown_table(rows: list[dict], columns: list[tuple[str, str]]) -> str:
    """A Markdown table of ``rows`` with (key, header) columns."""
    head = "| " + " | ".join(h for _, h in columns) + " |"
    rule = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(_fmt(r.get(k)) for k, _ in columns) + " |" for r in rows]
    return "\n".join([head, rule, *body])


def _fmt(x) -> str:
    if isinstance(x, float):
        if x == 0:
            return "0"
        if abs(x) >= 100:
            return f"{x:.0f}"
        if abs(x) >= 1:
            return f"{x:.1f}"
        return f"{x:.3g}"
    return "" if x is None else str(x)


ROOT = Path(__file__).resolve().parent.parent


def check_revision(rev: str) -> bool:
    """Whether ``rev`` names a commit of this repository."""
    import subprocess

    probe = ["git", "-C", str(ROOT), "rev-parse", "--verify", f"{rev}^{{commit}}"]
    return subprocess.run(probe, capture_output=True).returncode == 0


# Where the modules the ``--baseline`` benchmarks borrow lived before the package had subpackages
# (revisions up to f47a558), so that a revision of either layout can be timed beside this tree.
FLAT_LAYOUT = {
    "envs.base": "env",
    "envs.swarm": "env",
    "envs.exploration": "env",
    "envs.rollout": "rollout",
    "envs.policies": "policies",
    "learn.config": "config",
    "learn.dqn": "dqn",
    "learn.checkpoint": "checkpoint",
    "evaluate.evaluation": "evaluation",
    "learn.networks": "networks",
}


def network_of(lib: dict, config):
    """The Q-network of ``config`` in ``lib`` (``load_library``): built by ``networks.from_config``,
    or by the config itself in revisions before it moved there."""
    build = getattr(lib["networks"], "from_config", None)
    return build(config) if build else config.network()


def trained_policy_of(lib: dict, config, params, env):
    """The trained policy of ``config`` in ``lib``: ``networks.trained_policy``, or
    ``policies.trained`` in revisions before it moved there."""
    build = getattr(lib["networks"], "trained_policy", None)
    return build(config, params, env) if build else lib["policies"].trained(config, params, env)


def load_library(rev: str | None, modules: dict[str, str]) -> dict:
    """This tree's ``mars_jax`` modules (``rev`` None), or git revision ``rev``'s (exported by
    ``git archive``), as {role: module} for ``modules`` {role: dotted path below ``mars_jax``
    in this layout}. A revision's modules are imported under their own names and then taken
    out of ``sys.modules``, so that both libraries live in one process and can be timed call by
    call in alternation; a revision of the flat layout lends the module that held the same code
    (``FLAT_LAYOUT``). The export stays on disk until the process ends."""
    import atexit
    import importlib
    import shutil
    import subprocess
    import sys
    import tempfile

    def load(root: Path | None) -> dict:
        lib = {}
        for role, path in modules.items():
            name = path
            if root is not None and not (root / "mars_jax" / f"{path.replace('.', '/')}.py").exists():
                name = FLAT_LAYOUT[path]  # a revision of the flat layout
            module = importlib.import_module(f"mars_jax.{name}")
            if root is not None and root not in Path(module.__file__).parents:
                raise RuntimeError(f"{rev}'s mars_jax.{name} was loaded from {module.__file__}")
            lib[role] = module
        return lib

    if rev is None:
        return load(None)
    tmp = tempfile.mkdtemp(prefix="mars_jax_")
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)  # the modules stay loaded till then
    export = ["git", "-C", str(ROOT), "archive", rev, "mars_jax"]
    archive = subprocess.run(export, capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", tmp], input=archive.stdout, check=True)
    ours = {k: sys.modules.pop(k) for k in list(sys.modules) if k == "mars_jax" or k.startswith("mars_jax.")}
    sys.path.insert(0, tmp)
    try:
        lib = load(Path(tmp))
    finally:
        sys.path.remove(tmp)
        for k in [k for k in sys.modules if k == "mars_jax" or k.startswith("mars_jax.")]:
            del sys.modules[k]
        sys.modules.update(ours)
    return lib


def file_at(rev: str, path: str) -> str | None:
    """The text of ``path`` (from the repository root) at git revision ``rev``; None where
    ``rev`` has no such file."""
    import subprocess

    shown = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:{path}"], capture_output=True, text=True)
    return shown.stdout if shown.returncode == 0 else None


def load_swarm_model(path: str | Path, prog: str):
    """(config, params) of the swarm model in ``path``, checked to be one; a one-line
    ``SystemExit`` naming ``prog`` otherwise (a missing or damaged directory, a single-agent model)."""
    from mars_jax.evaluate import evaluation
    from mars_jax.learn import checkpoint

    try:
        config, params, _ = checkpoint.load_model(path)
        evaluation.check_swarm_model(config)
    except ValueError as e:
        raise SystemExit(f"{prog}: error: {e}") from None
    return config, params
