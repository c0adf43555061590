"""What an agent sees: the observation kinds of ``EnvConfig.observation`` and their replay forms.

- ``"map"`` (the paper's): float32[45, 45, 4], the local window one-hot (UNKNOWN, FREE, WALL)
  plus the agent's own cell (constant: the window is centred on the agent).
- ``"distance"``: float32[45, 45, 4], the same one-hot channels and, in place of the constant
  agent channel, the BFS path length from the agent over FREE cells of its map (the local
  plan's distance field): ``1 - d / (path_bound + 1)`` where reachable, 0 where not (the
  agent's own cell reads 1).
- ``"features"``: float32[25, NUM_FEATURES], one row per cluster action: what the planner knows
  about it (``cluster_features``).

Every kind is computed from the agent's map, its position and its ``planners.LocalPlan``, so an
environment that already planned the next decision pays nothing more for it. ``compact`` /
``expand`` give the replay buffer's small form of each kind (2-bit cell codes, bytes, float16)
and back.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from mars_jax import maps, replay

if TYPE_CHECKING:  # planners imports types, which checks kinds here
    from mars_jax.planners import LocalPlan

KINDS = ("map", "distance", "features")

FEATURES = (
    "feasible",  # 1 if the cluster holds a reachable FREE cell
    "frontier",  # 1 if it holds a reachable frontier cell (its goal is one): the action mask
    "goal_dist",  # path length to the goal / path_bound (0 where infeasible)
    "excess",  # (goal_dist - nearest frontier goal's) / path_bound for frontier clusters, else 1
    "unknown",  # share of the cluster's cells that are UNKNOWN
    "free",  # ... FREE
    "wall",  # ... WALL (outside the grid counts as WALL)
    "frontier_cells",  # reachable frontier cells in the cluster / cells of the cluster
    "unknown_near_goal",  # share of UNKNOWN cells within lidar_range of the goal (a square)
    "row",  # the cluster's row relative to the agent's: (r - centre) / centre, in [-1, 1]
    "col",  # the cluster's column, likewise
    "known",  # share of the agent's whole map that is known (how far the maze has come)
)
NUM_FEATURES = len(FEATURES)


def check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise ValueError(f"observation must be one of {KINDS}, got {kind!r}")


def shape(kind: str, window: int = maps.WINDOW_SIZE, per_side: int = maps.CLUSTERS_PER_SIDE):
    """The observation's shape for one agent."""
    check_kind(kind)
    if kind == "features":
        return (per_side * per_side, NUM_FEATURES)
    return (window, window, maps.NUM_CHANNELS)


def window_distances(plan: LocalPlan, window: int) -> jax.Array:
    """int32[window, window]: the plan's BFS distances over the local window (-1 unreachable)."""
    box = plan.field.shape[-1]
    off = (box - window) // 2
    return plan.field[off : off + window, off : off + window]


def distance_channel(plan: LocalPlan, window: int, path_bound: int) -> jax.Array:
    """float32[window, window]: ``1 - d / (path_bound + 1)`` where reachable, else 0."""
    d = window_distances(plan, window)
    return jnp.where(d >= 0, 1.0 - d.astype(jnp.float32) / (path_bound + 1), 0.0)


def _square_counts(mask: jax.Array, centres: jax.Array, radius: int) -> jax.Array:
    """int32[G]: how many cells of ``mask`` (bool[H, W]) lie in the (2 radius + 1)^2 square
    around each of ``centres`` int32[G, 2] (off the array counts as 0): two indicator matmuls,
    exact in float32 for counts below 2**24."""
    h, w = mask.shape
    rows = jnp.abs(jnp.arange(h)[None, :] - centres[:, :1]) <= radius  # [G, H]
    cols = jnp.abs(jnp.arange(w)[None, :] - centres[:, 1:]) <= radius  # [G, W]
    per_col = rows.astype(jnp.float32) @ mask.astype(jnp.float32)  # [G, W]
    return jnp.sum(per_col * cols, axis=-1).astype(jnp.int32)


def cluster_features(
    grid: jax.Array,
    pos: jax.Array,
    plan: LocalPlan,
    window: int,
    per_side: int,
    path_bound: int,
    radius: int,
) -> jax.Array:
    """float32[per_side**2, NUM_FEATURES]: the ``FEATURES`` of every cluster action.

    ``grid`` int8[L, L] is the agent's map, ``pos`` int32[2] its cell, ``plan`` its local plan;
    ``radius`` (the LiDAR range) sets the square around a goal whose unknown cells are counted.
    """
    a = per_side * per_side
    cells = (window // per_side) ** 2
    win = maps.local_window(grid, pos, window)
    dist = window_distances(plan, window)
    front = maps.frontier(win) & (dist >= 0)
    counts = lambda m: maps.cluster_sum(m, per_side).astype(jnp.float32)  # noqa: E731
    bound = jnp.float32(path_bound)
    gd = plan.goal_dist.astype(jnp.float32)
    nearest = jnp.min(jnp.where(plan.frontier, gd, jnp.inf))
    excess = jnp.where(plan.frontier, (gd - nearest) / bound, 1.0)
    # Unknown cells near each goal, counted on a crop that holds every goal's square.
    half = window // 2 + radius
    around = maps.crop(grid, pos, 2 * half + 1, maps.WALL) == maps.UNKNOWN
    local = plan.goal - pos + half  # goal cells in the crop's coordinates
    near_goal = _square_counts(around, local, radius).astype(jnp.float32) / (2 * radius + 1) ** 2
    idx = jnp.arange(a)
    centre = (per_side - 1) / 2
    rel = lambda v: (v - centre) / max(centre, 1.0)  # noqa: E731
    known = jnp.mean((grid != maps.UNKNOWN).astype(jnp.float32))
    columns = [
        plan.feasible.astype(jnp.float32),
        plan.frontier.astype(jnp.float32),
        jnp.where(plan.feasible, gd / bound, 0.0),
        excess,
        counts(win == maps.UNKNOWN) / cells,
        counts(win == maps.FREE) / cells,
        counts(win == maps.WALL) / cells,
        counts(front) / cells,
        jnp.where(plan.feasible, near_goal, 0.0),
        rel((idx // per_side).astype(jnp.float32)),
        rel((idx % per_side).astype(jnp.float32)),
        jnp.broadcast_to(known, (a,)),
    ]
    return jnp.stack(columns, axis=-1)


def observe(
    kind: str,
    grid: jax.Array,
    pos: jax.Array,
    plan: LocalPlan | None,
    window: int,
    per_side: int,
    path_bound: int,
    radius: int,
) -> jax.Array:
    """One agent's observation of kind ``kind`` (``plan`` may be None for ``"map"``)."""
    if kind == "map":
        return maps.encode_observation(maps.local_window(grid, pos, window))
    if kind == "distance":
        win = maps.local_window(grid, pos, window)
        onehot = jax.nn.one_hot(win.astype(jnp.int32), 3, dtype=jnp.float32)
        return jnp.concatenate([onehot, distance_channel(plan, window, path_bound)[..., None]], -1)
    if kind == "features":
        return cluster_features(grid, pos, plan, window, per_side, path_bound, radius)
    raise ValueError(f"observation must be one of {KINDS}, got {kind!r}")


# --------------------------------------------------------------------------- replay forms


UNREACHABLE_BYTE = 255


def compact(kind: str, obs: jax.Array, path_bound: int) -> dict[str, jax.Array]:
    """The replay form of observations ``obs`` [..., *shape(kind)]: ``"map"`` 2-bit cell codes
    (507 bytes for 45x45, ``replay.pack``), ``"distance"`` those codes and the path length in
    one byte a cell (255 where unreachable; exact while path_bound < 255), ``"features"``
    float16 (a relative error below 1e-3)."""
    if kind == "features":
        return {"features": obs.astype(jnp.float16)}
    codes = jnp.argmax(obs[..., :3], axis=-1).astype(jnp.int8)
    out = {"codes": replay.pack(codes)}
    if kind == "distance":
        d = jnp.round((1.0 - obs[..., 3]) * (path_bound + 1))
        out["dist"] = jnp.where(obs[..., 3] > 0, d, UNREACHABLE_BYTE).astype(jnp.uint8)
    return out


def expand(kind: str, stored: dict[str, jax.Array], path_bound: int) -> jax.Array:
    """The inverse of ``compact`` (float32 observations)."""
    if kind == "features":
        return stored["features"].astype(jnp.float32)
    codes = replay.unpack(stored["codes"])
    if kind == "map":
        return maps.encode_observation(codes)
    onehot = jax.nn.one_hot(codes.astype(jnp.int32), 3, dtype=jnp.float32)
    d = stored["dist"]
    dist = jnp.where(d == UNREACHABLE_BYTE, 0.0, 1.0 - d.astype(jnp.float32) / (path_bound + 1))
    return jnp.concatenate([onehot, dist[..., None]], -1)
