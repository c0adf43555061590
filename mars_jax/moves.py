"""A move and what it earns: walking a path with LiDAR scans, the reward, rendez-vous.

The reward is the paper's Eq. 1 (``reward`` below): -10 for an infeasible action (the agent
stays), otherwise ``new_squares - steps``, where new_squares counts the cells that became known
in the swarm map during the move.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mars_jax import lidar, maps
from mars_jax.types import EnvConfig, EnvParams


class Walk(NamedTuple):
    """What a walk leaves behind (``walk``)."""

    agent_map: jax.Array  # int8[L, L] the agent's map G_i after the walk's scans
    scanned: jax.Array  # bool[L, L] cells it has scanned from
    swarm_map: jax.Array  # int8[L, L] the swarm map U
    new: jax.Array  # int32 cells that became known in U (Eq. 1's new squares, SPEC's reading)
    new_free: jax.Array  # int32 how many of them are FREE (U's coverage count)
    new_own: jax.Array  # int32 cells that became known in G_i (with ``count_own``; else ``new``)


def walk(
    truth: jax.Array,
    agent_map: jax.Array,
    scanned: jax.Array,
    swarm_map: jax.Array,
    path: jax.Array,
    steps: jax.Array,
    cfg: EnvConfig,
    count_own: bool = False,
) -> Walk:
    """Walk ``path[0..steps]`` scanning along the way (every ``cfg.scan_stride``-th cell and the
    last), merging each scan into the agent's map and the swarm map.

    A cell the agent has scanned from before cannot show it anything new, so only the other
    scan cells are scanned (exactly the same maps, fewer scans). ``count_own`` (static) also
    counts the cells new to the agent's own map (with one agent G_i is U and the two agree).
    """
    n = path.shape[0]
    idx = jnp.arange(n)
    stops = (idx >= 1) & (idx <= steps) & ((idx % cfg.scan_stride == 0) | (idx == steps))
    todo = stops & ~scanned[path[:, 0], path[:, 1]]
    rank = jnp.cumsum(todo) - 1
    order = jnp.zeros(n, jnp.int32).at[jnp.where(todo, rank, n)].set(idx, mode="drop")
    radius = lidar.ray_table(cfg.num_rays, cfg.lidar_range).radius

    def fresh_in(grid, codes, cell):
        before = maps.crop(grid, cell, 2 * radius + 1, maps.WALL)  # off the grid: not new
        return (codes != maps.UNKNOWN) & (before == maps.UNKNOWN)

    def body(s):
        j, agent_map, swarm_map, new, new_free, new_own = s
        cell = path[order[j]]
        codes = lidar.scan_patch(truth, cell, cfg.num_rays, cfg.lidar_range)
        fresh = fresh_in(swarm_map, codes, cell)
        new = new + jnp.sum(fresh, dtype=jnp.int32)
        new_free = new_free + jnp.sum(fresh & (codes == maps.FREE), dtype=jnp.int32)
        if count_own:
            new_own = new_own + jnp.sum(fresh_in(agent_map, codes, cell), dtype=jnp.int32)
        agent_map = lidar.merge_patch(agent_map, codes, cell)
        swarm_map = lidar.merge_patch(swarm_map, codes, cell)
        return j + 1, agent_map, swarm_map, new, new_free, new_own

    zero = jnp.int32(0)
    count = jnp.sum(todo)
    _, agent_map, swarm_map, new, new_free, new_own = jax.lax.while_loop(
        lambda s: s[0] < count, body, (zero, agent_map, swarm_map, zero, zero, zero)
    )
    scanned = scanned.at[path[:, 0], path[:, 1]].max(stops)
    return Walk(agent_map, scanned, swarm_map, new, new_free, new_own if count_own else new)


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
