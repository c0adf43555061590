"""The planners of Algorithm 1: cluster actions, greedy local, greedy global, dead end, loops.

A decision starts from ``local_plan``: one bounded BFS in a box around the agent over the FREE
cells of its map gives, for each of the 25 clusters of the local window, whether it is feasible
and its goal, plus the dead-end test and the greedy local goal.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mars_jax.envs.types import AgentState, EnvConfig, LocalPlan
from mars_jax.world import batching, lattice, maps, paths


def local_plan(grid: jax.Array, pos: jax.Array, cfg: EnvConfig) -> LocalPlan:
    """Feasibility and goal of every cluster action, the dead-end test and the greedy local goal.

    Ties between cells at the same distance go to the first in row-major order.
    """
    w, box = cfg.window, cfg.search_box
    distances = lattice.local_distances_lattice if cfg.lattice_maze else paths.local_distances
    field = distances(grid == maps.FREE, pos, box, cfg.path_bound)
    off = (box - w) // 2
    dist = field[off : off + w, off : off + w].astype(jnp.int32)
    reach = dist >= 0  # reachable cells are FREE
    # Where reachable, the window's frontier is its cells with an UNKNOWN 4-neighbour (off the
    # grid is not UNKNOWN): from a bool crop with a one-cell border (XLA gathers a bool crop
    # about 3x faster than an int8 one with a WALL fill). The pad looks redundant but is
    # deliberate: with plain slices of the crop XLA built [47, 47, 3] index arrays and fused the
    # gather into each reader (the local plan twice as slow; docs/benchmarks.md).
    unknown = jnp.pad(maps.crop(grid == maps.UNKNOWN, pos, w + 2, False), 1)
    front = (unknown[:-2, 1:-1] | unknown[2:, 1:-1] | unknown[1:-1, :-2] | unknown[1:-1, 2:])[1:-1, 1:-1]
    big = jnp.int32(jnp.iinfo(jnp.int32).max)
    cell_id = jnp.arange(w * w, dtype=jnp.int32).reshape(w, w)
    key_front = jnp.where(reach & front, dist * (w * w) + cell_id, big)
    key_free = jnp.where(reach, dist * (w * w) + cell_id, big)
    per_side = cfg.clusters_per_side
    best_front = maps.cluster_min(key_front, per_side)
    best_free = maps.cluster_min(key_free, per_side)
    best = jnp.where(best_front < big, best_front, best_free)
    top_left = pos - w // 2

    def to_grid(key):
        cell = key % (w * w)
        return top_left + jnp.stack([cell // w, cell % w], axis=-1)

    greedy_key = key_front.min()
    greedy_cell = greedy_key % (w * w)
    greedy_action = maps.cluster_index_map(w, per_side)[greedy_cell // w, greedy_cell % w]
    return LocalPlan(
        feasible=best_free < big,
        frontier=best_front < big,
        goal=to_grid(best).astype(jnp.int32),
        goal_dist=jnp.where(best < big, best // (w * w), paths.UNREACHABLE).astype(jnp.int32),
        dead_end=greedy_key == big,
        greedy_goal=to_grid(greedy_key).astype(jnp.int32),
        greedy_action=greedy_action.astype(jnp.int32),
        field=field,
        origin=(pos - box // 2).astype(jnp.int32),
    )


def expert(plan: LocalPlan) -> jax.Array:
    """int32[...]: the greedy local planner's cluster of ``plan`` (-1 at a dead end): the
    demonstrations' action and ``info["final_greedy_action"]``."""
    return jnp.where(plan.dead_end, -1, plan.greedy_action).astype(jnp.int32)


def local_path(plan: LocalPlan, goal: jax.Array, cfg: EnvConfig) -> tuple[jax.Array, jax.Array]:
    """Shortest path (grid coordinates, int32[max_path + 1, 2]) and its length to a local goal."""
    box_goal = goal - plan.origin
    path = paths.trace_field(plan.field, box_goal, cfg.path_bound) + plan.origin
    length = plan.field[box_goal[0], box_goal[1]].astype(jnp.int32)
    pad = cfg.max_path - cfg.path_bound
    if pad > 0:
        path = jnp.concatenate([path, jnp.broadcast_to(path[-1], (pad, 2))])
    return path[: cfg.max_path + 1], length


def greedy_global(grid: jax.Array, pos: jax.Array, cfg: EnvConfig):
    """Path to the nearest frontier cell of the agent's whole map (BFS distance).

    Returns (path int32[max_path + 1, 2], steps int32, found bool). A path longer than
    ``cfg.max_path`` is cut there: the agent walks that far and plans again. A ``pos`` off the
    grid (-1) asks for no search: (``pos`` repeated, 0, False). Under ``jax.vmap`` only the
    items that search pay for the search (``batching.where_needed``, with its fine branch in
    large batches): dead ends are rare.
    """
    pos = jnp.asarray(pos, jnp.int32)

    def search(grid, pos):
        free = grid == maps.FREE
        path, length, found = paths.nearest_path(
            free, maps.frontier(grid), pos, cfg.size * cfg.size, cfg.max_path
        )
        return path, jnp.where(found, jnp.minimum(length, cfg.max_path), 0), found

    idle = (jnp.broadcast_to(pos, (cfg.max_path + 1, 2)), jnp.int32(0), jnp.bool_(False))
    return batching.where_needed(search, jnp.all(pos >= 0), idle, grid, pos, fine=True)


def replan(need: jax.Array, grid: jax.Array, pos: jax.Array, plan: LocalPlan, cfg: EnvConfig) -> LocalPlan:
    """``local_plan(grid, pos, cfg)`` where ``need``, else ``plan`` (under ``jax.vmap`` only the
    items that need a new plan make one: ``batching.where_needed``)."""
    return batching.where_needed(lambda g, p: local_plan(g, p, cfg), need, plan, grid, pos)


def was_here(agent: AgentState, pos: jax.Array) -> jax.Array:
    """Whether ``pos`` is in the agent's positions since its last move that found new squares."""
    used = jnp.arange(agent.visited.shape[0]) < agent.num_visited  # all slots once it wrapped
    return jnp.any(used & jnp.all(agent.visited == pos, axis=-1))


def remember(agent: AgentState, pos: jax.Array) -> AgentState:
    """Append ``pos`` to the ring buffer (``num_visited`` counts appends; the oldest goes)."""
    slot = agent.num_visited % agent.visited.shape[0]
    return agent.replace(visited=agent.visited.at[slot].set(pos), num_visited=agent.num_visited + 1)
