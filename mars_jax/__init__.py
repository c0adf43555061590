"""mars_jax: MARS multi-agent maze exploration in JAX.

World: ``maze``, ``lidar``, ``maps``, ``paths``. Environment: ``ExplorationEnv``, ``SwarmEnv``,
``make``; planners in ``planners``, the reward in ``moves.reward``; whole episodes in ``rollout``.
"""

from mars_jax import lidar, maps, maze, paths
from mars_jax.env import GREEDY, ExplorationEnv, SwarmEnv
from mars_jax.registry import make
from mars_jax.types import EnvConfig, EnvParams, EnvState

__all__ = [
    "GREEDY",
    "EnvConfig",
    "EnvParams",
    "EnvState",
    "ExplorationEnv",
    "SwarmEnv",
    "lidar",
    "make",
    "maps",
    "maze",
    "paths",
]
__version__ = "0.1.0"
