"""The 2D LiDAR: rays cast on the ground-truth grid reveal FREE cells up to the first WALL.

``num_rays`` rays leave the centre of the agent's cell at angles ``2*pi*(k + 0.5)/num_rays``
(evenly spread). A ray from a cell centre passes exactly through a cell corner only at a
diagonal (45 degrees plus a multiple of 90), and ``2*pi*(k + 0.5)/num_rays`` is such an angle
for some k exactly when ``num_rays`` is 4 modulo 8 (4, 12, 20, ..., 60): those counts are
rejected, so no ray passes through a corner or runs along a grid line and the cells a ray
crosses are unambiguous (mirror-symmetric scans). A ray crosses, in order, every
cell it enters at a distance below ``max_range``. It reveals those cells up to and including
the first WALL, which it reveals as WALL; nothing behind a wall is revealed. Outside the grid
reads as WALL.

The cells each ray crosses do not depend on where the agent stands, so they are tabulated once
(in NumPy, per ``(num_rays, max_range)``) and a scan is a few gathers on a small patch.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mars_jax.world.maps import CELL_DTYPE, UNKNOWN, WALL, crop

NUM_RAYS = 64
MAX_RANGE = 10


def ray_cells(angle: float, max_range: float) -> list[tuple[int, int]]:
    """Cells (row, col offsets) crossed by one ray from the centre of cell (0, 0), in order.

    Grid traversal (Amanatides and Woo): the ray enters a new cell at each grid line it
    crosses; cells entered at a distance below ``max_range`` are kept.
    """
    dy, dx = math.sin(angle), math.cos(angle)
    step_y, step_x = (1 if dy > 0 else -1), (1 if dx > 0 else -1)
    t_dy = abs(1.0 / dy) if dy != 0 else math.inf
    t_dx = abs(1.0 / dx) if dx != 0 else math.inf
    t_y, t_x = 0.5 * t_dy, 0.5 * t_dx  # distance to the first horizontal / vertical grid line
    row = col = 0
    cells = [(0, 0)]
    while True:
        if t_x < t_y:
            t, col, t_x = t_x, col + step_x, t_x + t_dx
        else:
            t, row, t_y = t_y, row + step_y, t_y + t_dy
        if t >= max_range:
            return cells
        cells.append((row, col))


class RayTable(NamedTuple):
    """Static description of the rays, shared by every scan with the same settings."""

    radius: int  # patch half-size: every crossed cell has |offset| <= radius
    cell: np.ndarray  # int32[R, M] flat index of the m-th cell of ray k in the patch
    valid: np.ndarray  # bool[R, M] False past the end of a ray
    occurrences: np.ndarray  # int32[P*P, K] entries (k*M + m) of each patch cell; R*M pads


@functools.cache
def ray_table(num_rays: int = NUM_RAYS, max_range: int = MAX_RANGE) -> RayTable:
    """Tabulate the cells each ray crosses. Raises ValueError for a bad setting."""
    if int(num_rays) != num_rays or num_rays < 1:
        raise ValueError(f"LiDAR num_rays must be a positive integer, got {num_rays!r}")
    if num_rays % 8 == 4:
        raise ValueError(
            f"LiDAR num_rays {num_rays} is 4 modulo 8, so some rays pass exactly through cell "
            f"corners (45 degrees); use one that is not, e.g. {num_rays - 1}, {num_rays + 1}, "
            f"{num_rays + 4} (valid: any positive count except 4, 12, 20, ...)"
        )
    if not (max_range > 0):
        raise ValueError(f"LiDAR max_range must be positive, got {max_range!r}")
    rays = [ray_cells(2 * math.pi * (k + 0.5) / num_rays, max_range) for k in range(num_rays)]
    radius = max(max(abs(r), abs(c)) for cells in rays for r, c in cells)
    side = 2 * radius + 1
    m = max(len(cells) for cells in rays)
    cell = np.zeros((num_rays, m), np.int32)
    valid = np.zeros((num_rays, m), bool)
    where: list[list[int]] = [[] for _ in range(side * side)]
    for k, cells in enumerate(rays):
        flat = [(r + radius) * side + (c + radius) for r, c in cells]
        cell[k, : len(flat)] = flat
        cell[k, len(flat) :] = flat[-1]
        valid[k, : len(flat)] = True
        for i, f in enumerate(flat):
            if i > 0 or k == 0:  # the agent's own cell is always seen: keep one entry
                where[f].append(k * m + i)
    width = max(len(w) for w in where)
    occurrences = np.full((side * side, width), num_rays * m, np.int32)
    for f, w in enumerate(where):
        occurrences[f, : len(w)] = w
    return RayTable(radius, cell, valid, occurrences)


def patch(truth: jax.Array, pos: jax.Array, radius: int) -> jax.Array:
    """The (2*radius+1)^2 patch of ``truth`` centred on ``pos``; outside the grid is WALL."""
    return crop(truth, pos, 2 * radius + 1, WALL)


def _occurrence_groups(table: RayTable) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """The patch cells grouped by how many ray entries they have (1, 2, 4, 8, ... at most),
    each group with its entries trimmed to its width; cells no ray reaches form no group.

    Returns ([(cells int32[n], entries int32[n, width]), ...], position int32[P*P]): cell c's
    result is entry ``position[c]`` of the groups' results concatenated, followed by one False.
    Most cells have one or two entries and a few beside the agent sixteen, so a scan gathers
    905 entries instead of P*P times the widest count (7,056 with the defaults).
    """
    pad = table.cell.size
    counts = np.sum(table.occurrences != pad, axis=1)
    groups, place, done = [], np.full(counts.shape, -1, np.int64), 0
    width, lo = 1, 1
    while lo <= counts.max(initial=0):
        cells = np.flatnonzero((counts >= lo) & (counts <= width)).astype(np.int32)
        if cells.size:
            groups.append((cells, table.occurrences[cells, :width]))
            place[cells] = done + np.arange(cells.size)
            done += cells.size
        lo, width = width + 1, 2 * width
    place[place < 0] = done  # the trailing False
    return groups, place.astype(np.int32)


def _seen(local: jax.Array, table: RayTable) -> jax.Array:
    """Which patch cells the rays reach: local int8[P*P, *batch] -> bool[P*P, *batch].

    Batch axes come last, so every gather below moves whole rows of agents.
    """
    extra = (1,) * (local.ndim - 1)
    wall = local[table.cell] == WALL  # [R, M, *batch]
    blocked = jnp.zeros(wall[:, 0].shape, bool)
    visible = []
    for m in range(wall.shape[1]):  # a ray sees a cell unless a wall stands before it
        visible.append(table.valid[:, m].reshape(-1, *extra) & ~blocked)
        blocked = blocked | wall[:, m]
    visible = jnp.stack(visible, axis=1).reshape(-1, *wall.shape[2:])
    visible = jnp.concatenate([visible, jnp.zeros((1, *wall.shape[2:]), bool)])
    groups, place = _occurrence_groups(table)
    parts = [jnp.any(visible[entries], axis=1) for _, entries in groups]
    parts.append(jnp.zeros((1, *wall.shape[2:]), bool))
    return jnp.concatenate(parts)[place]


@functools.cache
def _seen_fn(num_rays: int, max_range: int):
    """``_seen`` for one setting, with a batching rule that puts the agents on the last axis."""
    table = ray_table(num_rays, max_range)

    @jax.custom_batching.custom_vmap
    def seen(local: jax.Array) -> jax.Array:  # int8[P*P] -> bool[P*P]
        return _seen(local, table)

    @seen.def_vmap
    def _rule(axis_size, in_batched, local):  # local: [B, P*P]
        return jnp.moveaxis(_seen(jnp.moveaxis(local, 0, -1), table), -1, 0), True

    return seen


def scan_patch(
    truth: jax.Array, pos: jax.Array, num_rays: int = NUM_RAYS, max_range: int = MAX_RANGE
) -> jax.Array:
    """What one scan from ``pos`` (int32[2]) reveals, as a patch centred on ``pos``.

    Returns int8[2p+1, 2p+1] with p = ``ray_table(num_rays, max_range).radius``: the ground-truth
    code (FREE or WALL) of every revealed cell and UNKNOWN elsewhere. Cells outside the grid
    may show as WALL; ``reveal`` drops them. Under ``jax.vmap`` the agents are moved to the
    last axis (a custom batching rule), which makes the ray gathers contiguous.
    """
    return scan_of_patch(patch(truth, pos, ray_table(num_rays, max_range).radius), num_rays, max_range)


def scan_of_patch(local: jax.Array, num_rays: int = NUM_RAYS, max_range: int = MAX_RANGE) -> jax.Array:
    """``scan_patch`` from the ground truth's patch around the agent: ``local`` int8[2p+1, 2p+1]
    (``patch``: WALL outside the grid) -> the revealed codes, int8[2p+1, 2p+1]."""
    side = local.shape[-1]
    flat = local.reshape(-1)
    seen = _seen_fn(num_rays, max_range)(flat)
    return jnp.where(seen, flat, UNKNOWN).reshape(side, side).astype(CELL_DTYPE)


def merge_patch(grid: jax.Array, codes: jax.Array, pos: jax.Array) -> jax.Array:
    """Merge a scan patch centred on ``pos`` into ``grid`` (element-wise max); off-grid cells drop."""
    h, w = grid.shape
    radius = codes.shape[0] // 2
    rows = pos[0] - radius + jnp.arange(codes.shape[0])
    cols = pos[1] - radius + jnp.arange(codes.shape[1])
    rows = jnp.where((rows >= 0) & (rows < h), rows, h)  # h is out of bounds: dropped
    cols = jnp.where((cols >= 0) & (cols < w), cols, w)
    return grid.at[rows[:, None], cols[None, :]].max(codes, mode="drop")


def reveal(
    grid: jax.Array,
    truth: jax.Array,
    pos: jax.Array,
    num_rays: int = NUM_RAYS,
    max_range: int = MAX_RANGE,
) -> jax.Array:
    """``grid`` (int8[H, W]) with one scan from ``pos`` merged in."""
    return merge_patch(grid, scan_patch(truth, pos, num_rays, max_range), pos)


def scan(truth: jax.Array, pos: jax.Array, num_rays: int = NUM_RAYS, max_range: int = MAX_RANGE) -> jax.Array:
    """One scan from ``pos`` as a full map int8[H, W]: revealed FREE/WALL cells, UNKNOWN elsewhere."""
    return reveal(jnp.zeros_like(truth), truth, pos, num_rays, max_range)


def reveal_path(
    grid: jax.Array,
    truth: jax.Array,
    path: jax.Array,
    length: jax.Array,
    stride: int = 1,
    num_rays: int = NUM_RAYS,
    max_range: int = MAX_RANGE,
    include_start: bool = True,
) -> jax.Array:
    """``grid`` with the scans along a path merged in.

    Args:
      path: int32[P, 2] cells in order; entries past ``length`` are ignored.
      length: int32 number of steps; the path's cells are path[0..length].
      stride: scan at every ``stride``-th cell of the path; the last cell is always scanned.
      include_start: scan at path[0] too (a moving agent already scanned there on arrival).
    The loop runs ``length`` scans (the longest path of a batch, under vmap).
    """
    if stride < 1:
        raise ValueError(f"LiDAR path stride must be at least 1, got {stride}")
    length = jnp.minimum(length, path.shape[0] - 1)

    def body(s):
        i, g = s
        here = (i % stride == 0) | (i == length)
        codes = scan_patch(truth, path[i], num_rays, max_range)
        return i + 1, merge_patch(g, jnp.where(here, codes, UNKNOWN).astype(CELL_DTYPE), path[i])

    start = jnp.where(include_start, 0, 1)
    return jax.lax.while_loop(lambda s: s[0] <= length, body, (start, grid))[1]
