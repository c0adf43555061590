"""Breadth-first search over FREE cells, bit-packed: distance fields, nearest targets, paths.

On a unit grid BFS gives A*'s path cost. The search here is a wavefront: each pass adds the
cells next to the last layer. Rows are packed 32 cells to a ``uint32`` word, so one pass costs
about ``H * ceil(W / 32)`` word operations rather than ``H * W``; a query stops as soon as its
answer is known (nearest target found, layer empty, or the path-length bound reached).

Distances are recovered without storing one integer per cell and pass: the layer index is kept
bit-sliced (bit b of every distance in plane b); paths are traced back from ``d mod 3`` (a
neighbour on a shortest path is exactly the one whose layer is ``d - 1 mod 3``).

All functions are pure and vmap over their array arguments; bounds are static ints.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from mars_jax.maps import crop

UNREACHABLE = -1
_ONES = jnp.uint32(0xFFFFFFFF)


def num_words(width: int) -> int:
    """uint32 words per packed row of ``width`` cells."""
    return -(-width // 32)


def pack(mask: jax.Array) -> jax.Array:
    """Pack bool[H, W] into uint32[H, ceil(W/32)]: column c is bit c % 32 of word c // 32."""
    h, w = mask.shape[-2:]
    nw = num_words(w)
    padded = jnp.pad(mask, [(0, 0)] * (mask.ndim - 1) + [(0, nw * 32 - w)])
    bits = padded.reshape(*mask.shape[:-1], nw, 32).astype(jnp.uint32)
    return jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), axis=-1, dtype=jnp.uint32)


def unpack(words: jax.Array, width: int) -> jax.Array:
    """Inverse of ``pack``: uint32[..., H, nw] -> bool[..., H, width]."""
    bits = (words[..., None] >> jnp.arange(32, dtype=jnp.uint32)) & 1
    return bits.reshape(*words.shape[:-1], words.shape[-1] * 32)[..., :width].astype(bool)


def expand(front: jax.Array) -> jax.Array:
    """Cells 4-adjacent to a packed set (uint32[H, nw]), the set itself included."""
    zero_col = jnp.zeros_like(front[:, :1])
    zero_row = jnp.zeros_like(front[:1])
    from_left = (front << 1) | (jnp.concatenate([zero_col, front[:, :-1]], axis=1) >> 31)
    from_right = (front >> 1) | (jnp.concatenate([front[:, 1:], zero_col], axis=1) << 31)
    from_above = jnp.concatenate([zero_row, front[:-1]], axis=0)
    from_below = jnp.concatenate([front[1:], zero_row], axis=0)
    return front | from_left | from_right | from_above | from_below


def _point(shape: tuple[int, int], cell: jax.Array) -> jax.Array:
    """Packed set holding one cell (empty if the cell lies off the grid)."""
    h, w = shape
    inside = (cell[0] >= 0) & (cell[0] < h) & (cell[1] >= 0) & (cell[1] < w)
    words = jnp.zeros((h, num_words(w)), jnp.uint32)
    bit = jnp.where(inside, jnp.uint32(1) << (cell[1] % 32).astype(jnp.uint32), jnp.uint32(0))
    return words.at[jnp.clip(cell[0], 0, h - 1), jnp.clip(cell[1], 0, w - 1) // 32].set(bit)


def _get_bit(words: jax.Array, cell: jax.Array) -> jax.Array:
    h = words.shape[0]
    w = words.shape[1] * 32
    inside = (cell[0] >= 0) & (cell[0] < h) & (cell[1] >= 0) & (cell[1] < w)
    word = words[jnp.clip(cell[0], 0, h - 1), jnp.clip(cell[1], 0, w - 1) // 32]
    return inside & (((word >> (cell[1] % 32).astype(jnp.uint32)) & 1) == 1)


def _first_cell(words: jax.Array) -> jax.Array:
    """Row-major first set cell of a non-empty packed set, int32[2]."""
    nw = words.shape[1]
    flat = words.reshape(-1)
    i = jnp.argmax(flat != 0)
    word = flat[i]
    low_bit = word & (~word + jnp.uint32(1))
    col_in_word = jax.lax.population_count(low_bit - jnp.uint32(1)).astype(jnp.int32)
    return jnp.stack([i // nw, (i % nw) * 32 + col_in_word]).astype(jnp.int32)


@functools.partial(jax.jit, static_argnames=("max_dist",))
def bfs_distances(free: jax.Array, source: jax.Array, max_dist: int) -> jax.Array:
    """BFS distance from ``source`` to every cell, through 4-connected FREE cells.

    Args:
      free: bool[H, W] passable cells.
      source: int32[2] (row, col); if it is not FREE nothing is reachable.
      max_dist: static bound on the path length.
    Returns:
      int32[H, W]: the distance, or UNREACHABLE (-1) where no path of length <= max_dist exists.
    """
    h, w = free.shape
    nbits = max(1, int(max_dist).bit_length())
    passable = pack(free)
    start = _point((h, w), source) & passable
    bit_of = jnp.arange(nbits, dtype=jnp.int32)

    def cond(s):
        d, front, _, _ = s
        return (d < max_dist) & jnp.any(front != 0)

    def body(s):
        d, front, seen, planes = s
        d = d + 1
        new = expand(front) & passable & ~seen
        mask = jnp.where(((d >> bit_of) & 1) == 1, _ONES, jnp.uint32(0))
        return d, new, seen | new, planes | (new[None] & mask[:, None, None])

    planes0 = jnp.zeros((nbits, h, num_words(w)), jnp.uint32)
    _, _, seen, planes = jax.lax.while_loop(cond, body, (jnp.int32(0), start, start, planes0))
    bits = unpack(planes, w).astype(jnp.int32)
    dist = jnp.sum(bits << bit_of[:, None, None], axis=0)
    return jnp.where(unpack(seen, w), dist, UNREACHABLE)


@functools.partial(jax.jit, static_argnames=("max_dist",))
def nearest_target(
    free: jax.Array, target: jax.Array, source: jax.Array, max_dist: int
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The target cell nearest to ``source`` by BFS, stopping at the first layer that has one.

    Args:
      free: bool[H, W] passable cells; target: bool[H, W] (only FREE targets count).
      source: int32[2]; max_dist: static bound on the path length.
    Returns:
      (found bool, cell int32[2], dist int32). Among targets at the same distance the first in
      row-major order is returned. When none is reachable: (False, source, UNREACHABLE).
    """
    h, w = free.shape
    passable = pack(free)
    goal = pack(target) & passable
    start = _point((h, w), source) & passable

    def cond(s):
        d, front, _, hit = s
        return (d < max_dist) & jnp.any(front != 0) & ~jnp.any(hit != 0)

    def body(s):
        d, front, seen, _ = s
        new = expand(front) & passable & ~seen
        return d + 1, new, seen | new, new & goal

    d, _, _, hit = jax.lax.while_loop(cond, body, (jnp.int32(0), start, start, start & goal))
    found = jnp.any(hit != 0)
    cell = jnp.where(found, _first_cell(hit), source.astype(jnp.int32))
    return found, cell, jnp.where(found, d, UNREACHABLE)


@functools.partial(jax.jit, static_argnames=("max_len",))
def shortest_path(
    free: jax.Array, source: jax.Array, target: jax.Array, max_len: int
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """A shortest 4-connected path over FREE cells from ``source`` to ``target``.

    Returns:
      (path int32[max_len + 1, 2], length int32, found bool). ``path[0]`` is the source,
      ``path[length]`` the target, and entries past ``length`` repeat the target. ``length`` is
      the number of steps. When no path of at most ``max_len`` steps exists: found is False,
      length is UNREACHABLE and the path holds the source. Among shortest paths, the trace back
      from the target prefers the neighbour above, then left, right, below.
    """
    h, w = free.shape
    passable = pack(free)
    start = _point((h, w), source) & passable
    goal = _point((h, w), target) & passable

    def cond(s):
        d, front, seen, _, _ = s
        return (d < max_len) & jnp.any(front != 0) & ~jnp.any(seen & goal != 0)

    def body(s):
        d, front, seen, lo, hi = s
        d = d + 1
        new = expand(front) & passable & ~seen
        m = d % 3  # layer index mod 3, two bit planes
        lo = lo | jnp.where(m == 1, new, jnp.uint32(0))
        hi = hi | jnp.where(m == 2, new, jnp.uint32(0))
        return d, new, seen | new, lo, hi

    zeros = jnp.zeros_like(start)
    d, _, seen, lo, hi = jax.lax.while_loop(cond, body, (jnp.int32(0), start, start, zeros, zeros))
    found = jnp.any(seen & goal != 0)
    length = jnp.where(found, d, 0)
    moves = jnp.array([[-1, 0], [0, -1], [0, 1], [1, 0]], jnp.int32)

    def layer(cell):
        return _get_bit(lo, cell).astype(jnp.int32) + 2 * _get_bit(hi, cell).astype(jnp.int32)

    def back(i, s):
        path, cell = s
        step = length - i  # ``cell`` is at distance ``step``; write it, then move one closer
        path = path.at[step].set(cell)
        nbrs = cell[None] + moves
        want = (step - 1) % 3
        ok = jax.vmap(lambda c: _get_bit(seen, c) & (layer(c) == want))(nbrs)
        nxt = nbrs[jnp.argmax(ok)]
        return path, jnp.where(step > 0, nxt, cell)

    tgt = jnp.where(found, target, source).astype(jnp.int32)
    path0 = jnp.broadcast_to(tgt, (max_len + 1, 2))
    path, _ = jax.lax.fori_loop(0, length + 1, back, (path0, tgt))
    return path, jnp.where(found, length, UNREACHABLE), found


@functools.partial(jax.jit, static_argnames=("size", "max_dist"))
def local_distances(free: jax.Array, source: jax.Array, size: int, max_dist: int) -> jax.Array:
    """BFS distances inside the ``size`` x ``size`` box centred on ``source`` (size odd).

    Paths may only use FREE cells inside the box (the box is the search region); cells outside
    the grid are not passable. Returns int32[size, size], UNREACHABLE (-1) where none of length
    <= max_dist exists. Cheap: the box, not the grid, sets the cost of each BFS pass.
    """
    box = crop(free, source, size, False)
    centre = jnp.array([size // 2, size // 2], jnp.int32)
    return bfs_distances(box, centre, max_dist)
