"""Occupancy maps: cell codes, merging, frontiers, the local window and its one-hot encoding.

Every map in mars_jax is an ``int8[H, W]`` array of cell codes. Ground truth holds only
``FREE`` and ``WALL``; an agent's map also holds ``UNKNOWN``. Because a known cell always
carries its ground-truth code, merging two maps is the element-wise maximum.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

UNKNOWN = 0
FREE = 1
WALL = 2
CELL_DTYPE = jnp.int8

WINDOW_SIZE = 45
CLUSTERS_PER_SIDE = 5
CLUSTER_SIZE = WINDOW_SIZE // CLUSTERS_PER_SIDE
NUM_CHANNELS = 4  # one-hot UNKNOWN / FREE / WALL, and the agent's own cell


def merge(a: jax.Array, b: jax.Array) -> jax.Array:
    """Union of two maps of the same world (codes int8[..., H, W]).

    Symmetric, idempotent and monotone: a known cell never becomes UNKNOWN.
    """
    return jnp.maximum(a, b)


def frontier(grid: jax.Array) -> jax.Array:
    """Frontier mask bool[H, W]: FREE cells with at least one UNKNOWN 4-neighbour.

    Cells outside the grid do not count as UNKNOWN.
    """
    unknown = grid == UNKNOWN
    pad = jnp.pad(unknown, 1, constant_values=False)
    near_unknown = pad[:-2, 1:-1] | pad[2:, 1:-1] | pad[1:-1, :-2] | pad[1:-1, 2:]
    return (grid == FREE) & near_unknown


def crop(grid: jax.Array, center: jax.Array, size: int, fill: int = WALL) -> jax.Array:
    """The ``size`` x ``size`` crop of ``grid`` centred on ``center`` (int32[2], row/col).

    Cells outside the grid read as ``fill``. ``size`` must be odd. Returns grid.dtype[size, size].
    """
    if size % 2 != 1:
        raise ValueError(f"crop size must be odd, got {size}")
    half = size // 2
    h, w = grid.shape
    rows = center[0] - half + jnp.arange(size)
    cols = center[1] - half + jnp.arange(size)
    inside = ((rows >= 0) & (rows < h))[:, None] & ((cols >= 0) & (cols < w))[None, :]
    vals = grid[jnp.clip(rows, 0, h - 1)[:, None], jnp.clip(cols, 0, w - 1)[None, :]]
    return jnp.where(inside, vals, jnp.asarray(fill, grid.dtype))


def local_window(grid: jax.Array, pos: jax.Array, size: int = WINDOW_SIZE) -> jax.Array:
    """The agent's local map: int8[size, size] centred on ``pos``; outside the grid is WALL."""
    return crop(grid, pos, size, WALL)


def clusters(window: jax.Array, per_side: int = CLUSTERS_PER_SIDE) -> jax.Array:
    """Split a square window [S, S] into its clusters [per_side**2, S/per_side, S/per_side].

    Cluster ``a`` is row ``a // per_side``, column ``a % per_side`` (row-major); with the
    defaults cluster 12 holds the agent.
    """
    s = window.shape[-1]
    if s % per_side:
        raise ValueError(f"window size {s} is not a multiple of {per_side} clusters per side")
    c = s // per_side
    blocks = window.reshape(*window.shape[:-2], per_side, c, per_side, c)
    blocks = jnp.swapaxes(blocks, -3, -2)
    return blocks.reshape(*window.shape[:-2], per_side * per_side, c, c)


def cluster_min(window: jax.Array, per_side: int = CLUSTERS_PER_SIDE) -> jax.Array:
    """Per cluster, the minimum of a square window [S, S]: [per_side**2] (as ``clusters(window)
    .reshape(per_side**2, -1).min(1)``, without materialising the clusters)."""
    return _per_cluster(window, per_side).min(axis=(1, 3)).reshape(per_side * per_side)


def cluster_sum(window: jax.Array, per_side: int = CLUSTERS_PER_SIDE) -> jax.Array:
    """Per cluster, the int32 sum of a square window [S, S] (bool or integer): [per_side**2]."""
    return _per_cluster(window.astype(jnp.int32), per_side).sum(axis=(1, 3)).reshape(per_side * per_side)


def _per_cluster(window: jax.Array, per_side: int) -> jax.Array:
    s = window.shape[-1]
    if s % per_side:
        raise ValueError(f"window size {s} is not a multiple of {per_side} clusters per side")
    return window.reshape(per_side, s // per_side, per_side, s // per_side)


def cluster_index_map(size: int = WINDOW_SIZE, per_side: int = CLUSTERS_PER_SIDE) -> jax.Array:
    """int32[size, size]: the cluster (action) index of each window cell."""
    c = size // per_side
    idx = jnp.arange(size) // c
    return idx[:, None] * per_side + idx[None, :]


def encode_observation(window: jax.Array) -> jax.Array:
    """The networks' float input float32[S, S, 4] of a local window int8[S, S] centred on the
    agent (the ``"map"`` observation; ``observations.network_input``).

    Channels: UNKNOWN, FREE, WALL (one-hot) and the agent's own cell (the centre).
    """
    s = window.shape[-1]
    onehot = jax.nn.one_hot(window.astype(jnp.int32), 3, dtype=jnp.float32)
    agent = jnp.zeros((s, s), jnp.float32).at[s // 2, s // 2].set(1.0)
    agent = jnp.broadcast_to(agent, window.shape)[..., None]
    return jnp.concatenate([onehot, agent], axis=-1)


def coverage(grid: jax.Array, truth: jax.Array) -> jax.Array:
    """Fraction (float32) of the ground truth's FREE cells that ``grid`` knows."""
    free = truth == FREE
    known = free & (grid != UNKNOWN)
    return known.sum() / jnp.maximum(free.sum(), 1)
