"""mars_jax: MARS multi-agent maze exploration in JAX.

World: ``maze``, ``lidar``, ``maps``, ``paths``. Environment: ``ExplorationEnv``, ``SwarmEnv``,
``make``; planners in ``planners``, the reward in ``rewards``; whole episodes in ``rollout``.

The names below load on first use, so that a JAX-free module (``mars_jax.cli``) imports
without JAX.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "GREEDY": "mars_jax.env",
    "ExplorationEnv": "mars_jax.env",
    "SwarmEnv": "mars_jax.env",
    "make": "mars_jax.registry",
    "EnvConfig": "mars_jax.types",
    "EnvParams": "mars_jax.types",
    "EnvState": "mars_jax.types",
}
_SUBMODULES = ("lidar", "maps", "maze", "paths")

__all__ = sorted([*_LAZY, *_SUBMODULES])
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if name in _SUBMODULES:
        return importlib.import_module(f"mars_jax.{name}")
    raise AttributeError(f"module 'mars_jax' has no attribute {name!r}")
