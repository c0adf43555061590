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


def _batched(core, num_out: int):
    """Wrap ``core`` (arrays with a leading batch axis) as a per-item function whose
    ``jax.vmap`` calls ``core`` on the whole batch.

    A vmapped ``while_loop`` keeps every carried array of finished items with a select each
    pass; the cores instead stop finished items by masking, so the batch rule skips that work.
    """

    @jax.custom_batching.custom_vmap
    def single(*args):
        out = core(*(a[None] for a in args))
        return tuple(o[0] for o in out)

    @single.def_vmap
    def _rule(axis_size, in_batched, *args):
        args = [a if b else jnp.broadcast_to(a, (axis_size, *a.shape)) for a, b in zip(args, in_batched)]
        return tuple(core(*args)), (True,) * num_out

    return single


def _items(flags: jax.Array, ndim: int = 2) -> jax.Array:
    """Per-item flags bool[B] as all-ones / zero uint32 words, shaped to mask [B, H, nw]."""
    return jnp.where(flags, _ONES, jnp.uint32(0)).reshape(-1, *(1,) * ndim)


def _distances_core(free, source, max_dist: int):
    b, h, w = free.shape
    nbits = max(1, int(max_dist).bit_length())
    passable = jax.vmap(pack)(free)
    start = jax.vmap(_point, in_axes=(None, 0))((h, w), source) & passable
    bit_of = jnp.arange(nbits, dtype=jnp.int32)

    def cond(s):
        d, _, _, _, alive = s
        return (d < max_dist) & alive

    def body(s):
        d, front, seen, planes, _ = s
        d = d + 1
        new = jax.vmap(expand)(front) & passable & ~seen
        mask = jnp.where(((d >> bit_of) & 1) == 1, _ONES, jnp.uint32(0))
        planes = planes | (new[:, None] & mask[None, :, None, None])
        return d, new, seen | new, planes, jnp.any(new != 0)

    planes0 = jnp.zeros((b, nbits, h, num_words(w)), jnp.uint32)
    init = (jnp.int32(0), start, start, planes0, jnp.any(start != 0))
    _, _, seen, planes, _ = jax.lax.while_loop(cond, body, init)
    bits = unpack(planes, w).astype(jnp.int32)
    dist = jnp.sum(bits << bit_of[None, :, None, None], axis=1)
    return (jnp.where(unpack(seen, w), dist, UNREACHABLE),)


@functools.cache
def _distances_fn(max_dist: int):
    return jax.jit(_batched(lambda f, s: _distances_core(f, s, max_dist), 1))


def bfs_distances(free: jax.Array, source: jax.Array, max_dist: int) -> jax.Array:
    """BFS distance from ``source`` to every cell, through 4-connected FREE cells.

    Args:
      free: bool[H, W] passable cells.
      source: int32[2] (row, col); if it is not FREE nothing is reachable.
      max_dist: static bound on the path length.
    Returns:
      int32[H, W]: the distance, or UNREACHABLE (-1) where no path of length <= max_dist exists.
    """
    return _distances_fn(int(max_dist))(free, jnp.asarray(source, jnp.int32))[0]


def _nearest_core(free, target, source, max_dist: int):
    b, h, w = free.shape
    passable = jax.vmap(pack)(free)
    goal = jax.vmap(pack)(target) & passable
    start = jax.vmap(_point, in_axes=(None, 0))((h, w), source) & passable
    hit0 = start & goal
    found0 = jnp.any(hit0 != 0, axis=(1, 2))

    def cond(s):
        d, _, _, _, found, _, alive = s
        return (d < max_dist) & jnp.any(alive & ~found)

    def body(s):
        d, front, seen, hit, found, dist, _ = s
        new = jax.vmap(expand)(front) & passable & ~seen
        new_hit = new & goal
        now = jnp.any(new_hit != 0, axis=(1, 2)) & ~found
        # An item's first hit is kept; its later layers are ignored (cheaper than stopping it).
        return (
            d + 1,
            new,
            seen | new,
            hit | (new_hit & _items(now)),
            found | now,
            jnp.where(now, d + 1, dist),
            jnp.any(new != 0, axis=(1, 2)),
        )

    init = (
        jnp.int32(0),
        start,
        start,
        hit0,
        found0,
        jnp.where(found0, 0, UNREACHABLE).astype(jnp.int32),
        jnp.any(start != 0, axis=(1, 2)),
    )
    _, _, _, hit, found, dist, _ = jax.lax.while_loop(cond, body, init)
    cell = jnp.where(found[:, None], jax.vmap(_first_cell)(hit), source.astype(jnp.int32))
    return found, cell, dist


@functools.cache
def _nearest_fn(max_dist: int):
    return jax.jit(_batched(lambda f, t, s: _nearest_core(f, t, s, max_dist), 3))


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
    return _nearest_fn(int(max_dist))(free, target, jnp.asarray(source, jnp.int32))


_MOVES = ((-1, 0), (0, -1), (0, 1), (1, 0))  # trace-back preference: up, left, right, down


def _path_core(free, source, target, max_len: int):
    b, h, w = free.shape
    passable = jax.vmap(pack)(free)
    start = jax.vmap(_point, in_axes=(None, 0))((h, w), source) & passable
    goal = jax.vmap(_point, in_axes=(None, 0))((h, w), target) & passable
    found0 = jnp.any(start & goal != 0, axis=(1, 2))

    def cond(s):
        d, *_, alive = s
        return (d < max_len) & alive

    def body(s):
        d, front, seen, lo, hi, found, length, _ = s
        d = d + 1
        new = jax.vmap(expand)(front) & passable & ~seen
        m = d % 3  # the layer index mod 3, in two bit planes
        lo = lo | jnp.where(m == 1, new, jnp.uint32(0))
        hi = hi | jnp.where(m == 2, new, jnp.uint32(0))
        now = jnp.any(new & goal != 0, axis=(1, 2))
        front = new & ~_items(found | now)  # an item stops once it reaches its target
        alive = jnp.any(front != 0)
        return d, front, seen | new, lo, hi, found | now, jnp.where(now, d, length), alive

    zeros = jnp.zeros_like(start)
    front0 = start & ~_items(found0)
    init = (jnp.int32(0), front0, start, zeros, zeros, found0, jnp.zeros(b, jnp.int32), jnp.any(front0 != 0))
    _, _, seen, lo, hi, found, length, _ = jax.lax.while_loop(cond, body, init)
    moves = jnp.array(_MOVES, jnp.int32)

    def trace(seen, lo, hi, found, length, source, target):
        def layer(cell):
            return _get_bit(lo, cell).astype(jnp.int32) + 2 * _get_bit(hi, cell).astype(jnp.int32)

        def back(i, s):
            path, cell = s
            step = length - i  # ``cell`` lies at distance ``step``: write it, move one closer
            path = path.at[step].set(cell)
            nbrs = cell[None] + moves
            want = (step - 1) % 3
            ok = jax.vmap(lambda c: _get_bit(seen, c) & (layer(c) == want))(nbrs)
            return path, jnp.where(step > 0, nbrs[jnp.argmax(ok)], cell)

        end = jnp.where(found, target, source).astype(jnp.int32)
        path0 = jnp.broadcast_to(end, (max_len + 1, 2))
        path, _ = jax.lax.fori_loop(0, jnp.where(found, length, 0) + 1, back, (path0, end))
        return path

    path = jax.vmap(trace)(seen, lo, hi, found, length, source, target)
    return path, jnp.where(found, length, UNREACHABLE), found


@functools.cache
def _path_fn(max_len: int):
    return jax.jit(_batched(lambda f, s, t: _path_core(f, s, t, max_len), 3))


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
    src = jnp.asarray(source, jnp.int32)
    return _path_fn(int(max_len))(free, src, jnp.asarray(target, jnp.int32))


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
