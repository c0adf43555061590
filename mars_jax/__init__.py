"""mars_jax: MARS multi-agent maze exploration in JAX.

The package is built in layers, each importing only the ones below it:

- ``mars_jax.infra``: the command lines' errors, multi-process runs, sharding, the machine;
- ``mars_jax.world``: mazes, LiDAR, maps, path searches (the ground truth and what sensing does);
- ``mars_jax.envs``: the environments (``ExplorationEnv``, ``SwarmEnv``, ``make``), planners,
  observations, the reward (``envs/rewards.py``), policies and rollouts;
- ``mars_jax.learn``: the Double DQN trainer, its configuration, networks, replay, checkpoints;
- ``mars_jax.adapters``: the gymnax and JaxMARL interfaces;
- ``mars_jax.evaluate``: the paper's comparison, the privileged oracle, rendering, plots.

The names below load on first use, so that a JAX-free module (``mars_jax.infra.cli``) imports
without JAX.
"""

from __future__ import annotations

import importlib
from typing import Any

_LAZY = {
    "GREEDY": "mars_jax.envs.base",
    "ExplorationEnv": "mars_jax.envs.exploration",
    "SwarmEnv": "mars_jax.envs.swarm",
    "make": "mars_jax.envs.registry",
    "EnvConfig": "mars_jax.envs.types",
    "EnvParams": "mars_jax.envs.types",
    "EnvState": "mars_jax.envs.types",
}
_SUBMODULES = {
    "lidar": "mars_jax.world.lidar",
    "maps": "mars_jax.world.maps",
    "maze": "mars_jax.world.maze",
    "paths": "mars_jax.world.paths",
}

__all__ = sorted([*_LAZY, *_SUBMODULES])
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if name in _SUBMODULES:
        return importlib.import_module(_SUBMODULES[name])
    raise AttributeError(f"module 'mars_jax' has no attribute {name!r}")
