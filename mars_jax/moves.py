"""A move and what it earns: walking a path with LiDAR scans, the reward, rendez-vous.

The reward is the paper's Eq. 1 (``reward`` below): -10 for an infeasible action (the agent
stays), otherwise ``new_squares - steps``, where new_squares counts the cells that became known
in the swarm map during the move.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mars_jax import lidar, maps
from mars_jax.types import EnvConfig, EnvParams


def walk(
    truth: jax.Array,
    agent_map: jax.Array,
    swarm_map: jax.Array,
    path: jax.Array,
    steps: jax.Array,
    cfg: EnvConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Walk ``path[0..steps]`` scanning along the way (every ``cfg.scan_stride``-th cell and the
    last); returns (agent map, swarm map, new_squares int32)."""
    agent_map = lidar.reveal_path(
        agent_map, truth, path, steps, cfg.scan_stride, cfg.num_rays, cfg.lidar_range, include_start=False
    )
    new_swarm = maps.merge(swarm_map, agent_map)
    new_squares = jnp.sum(new_swarm != maps.UNKNOWN) - jnp.sum(swarm_map != maps.UNKNOWN)
    return agent_map, new_swarm, new_squares.astype(jnp.int32)


def reward(feasible: jax.Array, new_squares: jax.Array, steps: jax.Array, params: EnvParams) -> jax.Array:
    """Eq. 1: ``infeasible_reward`` (-10) if the action is infeasible, else new_squares - steps."""
    return jnp.where(feasible, (new_squares - steps).astype(jnp.float32), params.infeasible_reward)


def in_range(pos: jax.Array, comm_range: jax.Array) -> jax.Array:
    """bool[k, k]: pairs of agents within Euclidean ``comm_range`` (an agent is in its own)."""
    delta = (pos[:, None, :] - pos[None, :, :]).astype(jnp.float32)
    return jnp.sum(delta * delta, axis=-1) <= comm_range * comm_range


def rendezvous(agent_maps: jax.Array, pos: jax.Array, comm_range: jax.Array) -> jax.Array:
    """Every pair within range merges maps: agent i gets the union of the maps of all agents
    within range of it (maps int8[k, L, L] as they were before this exchange)."""
    near = in_range(pos, comm_range)
    return jnp.max(jnp.where(near[:, :, None, None], agent_maps[None], maps.UNKNOWN), axis=1)
