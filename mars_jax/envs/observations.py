"""What an agent sees: the observation kinds of ``EnvConfig.observation``, the networks' float
input made from them, and their replay forms.

The environment hands out what it knows, in its own small types; a network turns that into
floats itself (``network_input``, called inside ``networks.QNetwork`` and ``ClusterQNetwork``):

- ``"map"`` (the paper's): int8[45, 45], the cell codes of the local window (UNKNOWN 0, FREE 1,
  WALL 2; outside the grid is WALL). Network input float32[45, 45, 4]: the codes one-hot plus
  the agent's own cell (constant: the window is centred on the agent).
- ``"distance"``: uint8[45, 45, 2], the cell codes (channel 0) and the BFS path length from the
  agent over FREE cells of its map (the local plan's distance field; ``UNREACHABLE_BYTE`` 255
  where unreachable; exact while ``path_bound < 255``). Network input float32[45, 45, 4]: the
  one-hot codes and ``1 - d / (path_bound + 1)`` where reachable, 0 where not (the agent's own
  cell reads 1).
- ``"features"``: float32[25, NUM_FEATURES], one row per cluster action: what the planner knows
  about it (``cluster_features``); the network input is the observation itself.
- ``"team"`` (the swarm's): float32[25, NUM_FEATURES + 4], the features and per-cluster
  teammate numbers from the agent's table (``teammates.COLUMNS``: how near the goal the nearest
  known teammate stands, the coordinated rule's repulsion there, how old that knowledge is, how
  many teammates it knows of); with no teammate known they read as far, 0, old and none.

Every kind is computed from the agent's map, its position and its ``types.LocalPlan`` (and
``"team"`` from its ``teammates.Team``), so an
environment that already planned the next decision pays nothing more for it. ``compact`` /
``expand`` give the replay buffer's small form of each kind (2-bit cell codes, bytes, float16)
and back.

Each kind is one record of ``KIND`` (``Kind``: its shapes, dtype, bounds and functions); the
environments, the adapters, the networks and the trainer ask the record, so a new kind is one
entry here (and its name in ``kinds.KINDS``). The module-level functions (``shape``,
``observe``, ``compact``, ...) look the record up by name.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from mars_jax.envs import teammates
from mars_jax.envs.observation_kinds import DISTANCE_BYTE, KINDS, check_kind
from mars_jax.envs.types import LocalPlan
from mars_jax.world import maps, packing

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


def window_distances(plan: LocalPlan, window: int) -> jax.Array:
    """int16[window, window]: the plan's BFS distances over the local window (-1 unreachable)."""
    box = plan.field.shape[-1]
    off = (box - window) // 2
    return plan.field[off : off + window, off : off + window]


UNREACHABLE_BYTE = DISTANCE_BYTE  # the ``"distance"`` observation's path length where unreachable


def distance_bytes(plan: LocalPlan, window: int) -> jax.Array:
    """uint8[window, window]: the plan's path lengths over the window, ``UNREACHABLE_BYTE``
    where unreachable (``EnvConfig`` keeps ``path_bound`` below 255)."""
    d = window_distances(plan, window)
    return jnp.where(d >= 0, d, UNREACHABLE_BYTE).astype(jnp.uint8)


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
    One crop serves the window and every goal's square (a goal lies in the window, so its square
    lies in the window widened by ``radius``); ``maps.sliced_crop``, ``maps.box_sums`` and
    ``maps.known_cells`` keep it to a few passes over small arrays (docs/benchmarks.md).
    """
    a = per_side * per_side
    cells = (window // per_side) ** 2
    around = maps.sliced_crop(grid, pos, window + 2 * radius, maps.WALL)
    win = around[radius : radius + window, radius : radius + window]
    dist = window_distances(plan, window)
    front = maps.frontier(win) & (dist >= 0)
    unknown = maps.cluster_sum(win == maps.UNKNOWN, per_side)
    free = maps.cluster_sum(win == maps.FREE, per_side)
    wall = cells - unknown - free  # outside the grid reads WALL
    bound = jnp.float32(path_bound)
    gd = plan.goal_dist.astype(jnp.float32)
    nearest = jnp.min(jnp.where(plan.frontier, gd, jnp.inf))
    excess = jnp.where(plan.frontier, (gd - nearest) / bound, 1.0)
    # Unknown cells in the square around every window cell, read at each goal (a window cell:
    # an infeasible cluster's goal too, whose feature is 0 below).
    near = maps.box_sums(around == maps.UNKNOWN, radius)  # int32[window, window]
    local = plan.goal - pos + window // 2
    near_goal = near[local[:, 0], local[:, 1]].astype(jnp.float32) / (2 * radius + 1) ** 2
    idx = jnp.arange(a)
    centre = (per_side - 1) / 2
    rel = lambda v: (v - centre) / max(centre, 1.0)  # noqa: E731
    known = maps.known_cells(grid).astype(jnp.float32) / grid.size
    share = lambda n: n.astype(jnp.float32) / cells  # noqa: E731
    columns = [
        plan.feasible.astype(jnp.float32),
        plan.frontier.astype(jnp.float32),
        jnp.where(plan.feasible, gd / bound, 0.0),
        excess,
        share(unknown),
        share(free),
        share(wall),
        share(maps.cluster_sum(front, per_side)),
        jnp.where(plan.feasible, near_goal, 0.0),
        rel((idx // per_side).astype(jnp.float32)),
        rel((idx % per_side).astype(jnp.float32)),
        jnp.broadcast_to(known, (a,)),
    ]
    return jnp.stack(columns, axis=-1)


def team_features(
    grid: jax.Array,
    pos: jax.Array,
    plan: LocalPlan,
    window: int,
    per_side: int,
    path_bound: int,
    radius: int,
    team: teammates.Team | None = None,
) -> jax.Array:
    """float32[per_side**2, NUM_FEATURES + len(teammates.COLUMNS)]: ``cluster_features`` and the
    teammate numbers of each cluster's goal (``teammates.columns``; ``team`` None: none known)."""
    own = cluster_features(grid, pos, plan, window, per_side, path_bound, radius)
    return jnp.concatenate([own, teammates.columns(plan.goal, team)], axis=-1)


def _features_view(grid, pos, plan, window, per_side, path_bound, radius, team=None) -> jax.Array:
    return cluster_features(grid, pos, plan, window, per_side, path_bound, radius)


def _map_view(grid, pos, plan, window, per_side, path_bound, radius, team=None) -> jax.Array:
    return maps.local_window(grid, pos, window)


def _distance_view(grid, pos, plan, window, per_side, path_bound, radius, team=None) -> jax.Array:
    codes = maps.local_window(grid, pos, window).astype(jnp.uint8)
    return jnp.stack([codes, distance_bytes(plan, window)], axis=-1)


def _distance_input(obs: jax.Array, path_bound: int) -> jax.Array:
    onehot = jax.nn.one_hot(obs[..., 0].astype(jnp.int32), 3, dtype=jnp.float32)
    d = obs[..., 1]
    dist = jnp.where(d == UNREACHABLE_BYTE, 0.0, 1.0 - d.astype(jnp.float32) / (path_bound + 1))
    return jnp.concatenate([onehot, dist[..., None]], -1)


def _map_input_shape(window: int, per_side: int) -> tuple[int, ...]:
    return (window, window, maps.NUM_CHANNELS)


def _cluster_shape(window: int, per_side: int) -> tuple[int, ...]:
    return (per_side * per_side, NUM_FEATURES)  # the features are their own network input


def _team_shape(window: int, per_side: int) -> tuple[int, ...]:
    return (per_side * per_side, NUM_FEATURES + len(teammates.COLUMNS))


@dataclasses.dataclass(frozen=True)
class Kind:
    """One observation kind. ``shape(window, per_side)`` / ``input_shape(...)``: one agent's
    observation and network input; ``dtype``: the observation's; ``bounds``: the env's
    ``observation_space`` Box, ``input_bounds`` the float input's (the gymnax adapter's Box);
    ``needs_plan``: ``observe`` reads the local plan; ``needs_team``: it reads the agent's
    ``teammates.Team``; ``spatial``: the input is a map a CNN can read;
    ``observe(grid, pos, plan, window, per_side, path_bound, radius, team=None)``;
    ``network_input(obs, path_bound)``; ``compact(obs) -> dict`` / ``expand(dict)``: the replay
    forms (``compact`` in the module docstring)."""

    name: str
    dtype: jnp.dtype
    bounds: tuple[float, float]
    input_bounds: tuple[float, float]
    needs_plan: bool
    spatial: bool
    shape: Callable[[int, int], tuple[int, ...]]
    input_shape: Callable[[int, int], tuple[int, ...]]
    observe: Callable[..., jax.Array]
    network_input: Callable[[jax.Array, int], jax.Array]
    compact: Callable[[jax.Array], dict[str, jax.Array]]
    expand: Callable[[dict[str, jax.Array]], jax.Array]
    needs_team: bool = False


def _per_cluster(name: str, shape: Callable, observe: Callable, needs_team: bool = False) -> Kind:
    """A kind of float32 rows per cluster in [-1, 1], its own network input, stored as float16
    (a relative error below 1e-3): ``"features"`` and ``"team"``."""
    return Kind(
        name=name,
        dtype=jnp.dtype(jnp.float32),
        bounds=(-1.0, 1.0),
        input_bounds=(-1.0, 1.0),
        needs_plan=True,
        needs_team=needs_team,
        spatial=False,
        shape=shape,
        input_shape=shape,
        observe=observe,
        network_input=lambda obs, path_bound: obs,
        compact=lambda obs: {"features": obs.astype(jnp.float16)},
        expand=lambda stored: stored["features"].astype(jnp.float32),
    )


KIND: dict[str, Kind] = {
    "map": Kind(
        name="map",
        dtype=jnp.dtype(maps.CELL_DTYPE),
        bounds=(0, maps.WALL),
        input_bounds=(0.0, 1.0),
        needs_plan=False,
        spatial=True,
        shape=lambda window, per_side: (window, window),
        input_shape=_map_input_shape,
        observe=_map_view,
        network_input=lambda obs, path_bound: maps.encode_observation(obs),
        compact=lambda obs: {"codes": packing.pack_codes(obs)},  # 507 bytes for 45x45
        expand=lambda stored: packing.unpack_codes(stored["codes"]),
    ),
    "distance": Kind(
        name="distance",
        dtype=jnp.dtype(jnp.uint8),
        bounds=(0, DISTANCE_BYTE),  # codes in [0, 2], path lengths up to path_bound or 255: one box
        input_bounds=(0.0, 1.0),
        needs_plan=True,
        spatial=True,
        shape=lambda window, per_side: (window, window, 2),
        input_shape=_map_input_shape,
        observe=_distance_view,
        network_input=_distance_input,
        compact=lambda obs: {"codes": packing.pack_codes(obs[..., 0]), "dist": obs[..., 1]},
        expand=lambda stored: jnp.stack(
            [packing.unpack_codes(stored["codes"]).astype(jnp.uint8), stored["dist"]], axis=-1
        ),
    ),
    "features": _per_cluster("features", _cluster_shape, _features_view),
    "team": _per_cluster("team", _team_shape, team_features, needs_team=True),
}
assert tuple(KIND) == KINDS, "kinds.KINDS names every record of KIND"


def kind(name: str) -> Kind:
    """The record of observation kind ``name`` (``ValueError`` naming the kinds if unknown)."""
    check_kind(name)
    return KIND[name]


def shape(name: str, window: int = maps.WINDOW_SIZE, per_side: int = maps.CLUSTERS_PER_SIDE):
    """The observation's shape for one agent."""
    return kind(name).shape(window, per_side)


def dtype(name: str) -> jnp.dtype:
    """The observation's dtype: int8 cell codes (``"map"``), uint8 codes and path lengths
    (``"distance"``), float32 (``"features"``, ``"team"``)."""
    return kind(name).dtype


def input_shape(name: str, window: int = maps.WINDOW_SIZE, per_side: int = maps.CLUSTERS_PER_SIDE):
    """The shape of ``network_input`` for one agent."""
    return kind(name).input_shape(window, per_side)


def observe(
    name: str,
    grid: jax.Array,
    pos: jax.Array,
    plan: LocalPlan | None,
    window: int,
    per_side: int,
    path_bound: int,
    radius: int,
    team: teammates.Team | None = None,
) -> jax.Array:
    """One agent's observation of kind ``name`` (``plan`` may be None for ``"map"``; ``team``
    is read by ``"team"`` only, None: no teammate known)."""
    return kind(name).observe(grid, pos, plan, window, per_side, path_bound, radius, team)


def network_input(name: str, obs: jax.Array, path_bound: int) -> jax.Array:
    """float32[..., *input_shape(name)]: what a network reads from observations ``obs``
    [..., *shape(name)] (the module docstring says what each kind becomes). Raises ValueError
    for an observation of another kind (its dtype)."""
    k = kind(name)
    if obs.dtype != k.dtype:
        raise ValueError(
            f"a {name!r} observation is {k.dtype.name}, got {obs.dtype.name} "
            "(a network encodes the environment's observations itself)"
        )
    return k.network_input(obs, path_bound)


# --------------------------------------------------------------------------- replay forms


def compact(name: str, obs: jax.Array) -> dict[str, Any]:
    """The replay form of observations ``obs`` [..., *shape(name)]: ``"map"`` 2-bit cell codes
    (507 bytes for 45x45, ``packing.pack_codes``), ``"distance"`` those codes and the path-length
    bytes as they are, ``"features"`` float16 (a relative error below 1e-3)."""
    return kind(name).compact(obs)


def expand(name: str, stored: dict[str, Any]) -> jax.Array:
    """The inverse of ``compact``: the observations again (exact for ``"map"`` and
    ``"distance"``; ``"features"`` back to float32)."""
    return kind(name).expand(stored)
