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


def sliced_crop(grid: jax.Array, center: jax.Array, size: int, fill: int = WALL) -> jax.Array:
    """``crop``, made as one slice of the grid padded with ``fill``: under ``jax.vmap`` that is
    one window copied per item instead of one gathered index per cell (a 65x65 int8 crop of
    512 maps of 100x100: 1.9 -> 0.7 ms in a probe), for crops whose every cell is read."""
    if size % 2 != 1:
        raise ValueError(f"crop size must be odd, got {size}")
    half = size // 2
    padded = jnp.pad(grid, half, constant_values=jnp.asarray(fill, grid.dtype))
    start = jnp.asarray(center, jnp.int32)
    return jax.lax.dynamic_slice(padded, (start[0], start[1]), (size, size))


def box_sums(mask: jax.Array, radius: int) -> jax.Array:
    """int32[H - 2 radius, W - 2 radius]: how many cells of ``mask`` (bool[H, W]) lie in the
    (2 radius + 1)^2 square centred on each cell at least ``radius`` from the border. Separable
    sums of widths 1, 2, 4, ... (shifted adds; no reduce-window or matmul)."""
    width = 2 * radius + 1
    out = mask.astype(jnp.int32)
    for axis in (0, 1):
        n = out.shape[axis]
        sums, k = {1: out}, 1
        while 2 * k <= width:  # sums[2k][i] = sum over cells i .. i + 2k - 1
            prev, m = sums[k], sums[k].shape[axis]
            sums[2 * k] = _shift(prev, 0, m - k, axis) + _shift(prev, k, m, axis)
            k *= 2
        total, done = None, 0
        for k in sorted(sums, reverse=True):  # width in binary: widest pieces first
            if width - done >= k:
                part = _shift(sums[k], done, done + n - width + 1, axis)
                total = part if total is None else total + part
                done += k
        out = total
    return out


def _shift(x: jax.Array, start: int, stop: int, axis: int) -> jax.Array:
    return jax.lax.slice_in_dim(x, start, stop, axis=axis)


def known_cells(grid: jax.Array) -> jax.Array:
    """int32: the cells of ``grid`` (int8[H, W] codes) that are not UNKNOWN. With W a multiple
    of 4 the codes are read four to a uint32 word (a code is 0, 1 or 2, so a byte is known when
    it or its half is odd): a quarter of the reduction, and no float copy of the map."""
    h, w = grid.shape
    if w % 4:
        return jnp.sum(grid != UNKNOWN, dtype=jnp.int32)
    words = jax.lax.bitcast_convert_type(grid.reshape(h, w // 4, 4), jnp.uint32)
    ones = (words | (words >> 1)) & jnp.uint32(0x01010101)  # one bit per known byte
    per_word = (ones * jnp.uint32(0x01010101)) >> 24  # the four bytes summed into the top one
    return jnp.sum(per_word.astype(jnp.int32))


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
