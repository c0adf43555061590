"""Breadth-first search over FREE cells, bit-packed: distance fields, nearest targets, paths.

On a unit grid BFS gives A*'s path cost. The search here is a wavefront: each pass adds the
cells next to the last layer. Rows are packed 32 cells to a ``uint32`` word, so one pass costs
about ``H * ceil(W / 32)`` word operations rather than ``H * W``; a query stops as soon as its
answer is known (nearest target found, layer empty, or the path-length bound reached).

Distances are recovered without storing one integer per cell and pass: the layer index is kept
bit-sliced (bit b of every distance in plane b); paths are traced back from ``d mod 3`` (a
neighbour on a shortest path is exactly the one whose layer is ``d - 1 mod 3``).

All functions are pure and vmap over their array arguments; bounds are static ints. Under
``jax.vmap`` a custom batching rule runs the whole batch in one loop with the items on the last
axis (so XLA vectorises across items, not across the few words of a row) and stops finished
items by masking rather than by the per-item selects a vmapped ``while_loop`` would add.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mars_jax.world import batching, packing
from mars_jax.world.maps import sliced_crop

UNREACHABLE = -1
_ONES = np.uint32(0xFFFFFFFF)  # NumPy: a module constant must not start the JAX backend
# The local searches' distance fields (``local_distances``, ``local_distances_lattice``): two
# bytes a cell halve the memory traffic of building and reading them. Paths inside a box of
# S x S cells have fewer than S * S steps, so a bound past that changes nothing.
FIELD_DTYPE = jnp.int16
MAX_FIELD_DISTANCE = 2**14 - 1  # leaves room for the search's "not reached" value and + 1


def field_bound(size: int, max_dist: int) -> int:
    """The longest path a local search in a ``size`` x ``size`` box with bound ``max_dist`` can
    find (``EnvConfig`` keeps it within ``MAX_FIELD_DISTANCE``)."""
    return min(int(max_dist), size * size - 1)


def _field_bound(size: int, max_dist: int) -> int:
    """``field_bound``, or a ValueError where the field's dtype cannot hold it."""
    bound = field_bound(size, max_dist)
    if bound > MAX_FIELD_DISTANCE:
        raise ValueError(
            f"local searches hold distances up to {MAX_FIELD_DISTANCE}: a {size}x{size} box with "
            f"max_dist {max_dist} needs more; use a smaller box or bound"
        )
    return bound


# Packed sets below are uint32[H, nw, *items]: rows on axis 0, words on axis 1.


def _cols_up(x: jax.Array) -> jax.Array:
    """Move every cell from column c to column c + 1."""
    carry = jnp.concatenate([jnp.zeros_like(x[:, :1]), x[:, :-1]], axis=1) >> 31
    return (x << 1) | carry


def _cols_down(x: jax.Array) -> jax.Array:
    """Move every cell from column c + 1 to column c."""
    carry = jnp.concatenate([x[:, 1:], jnp.zeros_like(x[:, :1])], axis=1) << 31
    return (x >> 1) | carry


def _rows_up(x: jax.Array) -> jax.Array:
    """Move every cell from row r + 1 to row r."""
    return jnp.concatenate([x[1:], jnp.zeros_like(x[:1])], axis=0)


def _rows_down(x: jax.Array) -> jax.Array:
    """Move every cell from row r to row r + 1."""
    return jnp.concatenate([jnp.zeros_like(x[:1]), x[:-1]], axis=0)


def expand(front: jax.Array) -> jax.Array:
    """Cells 4-adjacent to a packed set (uint32[H, nw, ...]), the set itself included."""
    return front | _cols_up(front) | _cols_down(front) | _rows_up(front) | _rows_down(front)


def _point(shape: tuple[int, int], cell: jax.Array) -> jax.Array:
    """Packed set uint32[H, nw] holding one cell (empty if the cell lies off the grid)."""
    h, w = shape
    inside = (cell[0] >= 0) & (cell[0] < h) & (cell[1] >= 0) & (cell[1] < w)
    words = jnp.zeros((h, packing.words_per_row(w)), jnp.uint32)
    bit = jnp.where(inside, jnp.uint32(1) << (cell[1] % 32).astype(jnp.uint32), jnp.uint32(0))
    return words.at[jnp.clip(cell[0], 0, h - 1), jnp.clip(cell[1], 0, w - 1) // 32].set(bit)


def _points(shape: tuple[int, int], cells: jax.Array) -> jax.Array:
    """One cell per item: int32[B, 2] -> uint32[H, nw, B]."""
    return jnp.moveaxis(jax.vmap(_point, in_axes=(None, 0))(shape, cells), 0, -1)


def _get_bit(words: jax.Array, cell: jax.Array) -> jax.Array:
    """Whether ``cell`` is in a packed set uint32[H, nw] (False off the grid)."""
    h = words.shape[0]
    w = words.shape[1] * 32
    inside = (cell[0] >= 0) & (cell[0] < h) & (cell[1] >= 0) & (cell[1] < w)
    word = words[jnp.clip(cell[0], 0, h - 1), jnp.clip(cell[1], 0, w - 1) // 32]
    return inside & (((word >> (cell[1] % 32).astype(jnp.uint32)) & 1) == 1)


def _first_cell(words: jax.Array) -> jax.Array:
    """Row-major first cell of a packed set uint32[H, nw], int32[2] (garbage if empty)."""
    nw = words.shape[1]
    flat = words.reshape(-1)
    i = jnp.argmax(flat != 0)
    word = flat[i]
    low_bit = word & (~word + jnp.uint32(1))
    col_in_word = jax.lax.population_count(low_bit - jnp.uint32(1)).astype(jnp.int32)
    return jnp.stack([i // nw, (i % nw) * 32 + col_in_word]).astype(jnp.int32)


def _first_cells(words: jax.Array) -> jax.Array:
    """_first_cell per item: uint32[H, nw, B] -> int32[B, 2]."""
    return jax.vmap(_first_cell)(jnp.moveaxis(words, -1, 0))


def _packed(mask: jax.Array) -> jax.Array:
    """bool[B, H, W] -> uint32[H, nw, B]."""
    return jnp.moveaxis(packing.pack_rows(mask), 0, -1)


def _items(flags: jax.Array) -> jax.Array:
    """Per-item flags bool[B] as all-ones / zero words shaped [1, 1, B]."""
    return jnp.where(flags, _ONES, jnp.uint32(0))[None, None, :]


def _fold_or(x: jax.Array, axis: int) -> jax.Array:
    """OR-reduce ``axis`` by halving (element-wise ops vectorise across items; XLA's CPU
    reductions over leading axes were several times slower here)."""
    while x.shape[axis] > 1:
        k = x.shape[axis] // 2
        lo = jax.lax.slice_in_dim(x, 0, k, axis=axis)
        hi = jax.lax.slice_in_dim(x, k, 2 * k, axis=axis)
        rest = jax.lax.slice_in_dim(x, 2 * k, x.shape[axis], axis=axis)
        x = jnp.concatenate([lo | hi, rest], axis=axis)
    return jnp.squeeze(x, axis)


def _nonempty(x: jax.Array) -> jax.Array:
    """Per item: does the packed set uint32[H, nw, B] hold a cell? bool[B]."""
    return _fold_or(_fold_or(x, 1), 0) != 0


# --------------------------------------------------------------------------- distance field


@functools.cache
def _batched(core: Callable[..., tuple], *static: Any) -> Callable[..., tuple]:
    """``core(*arrays, *static)`` (arrays with a leading batch axis) as one jitted per-item
    function whose ``vmap`` runs the whole batch at once (``batching.whole_batch``); one per
    core and static bounds, so every query of a kind shares its compiled function."""
    return jax.jit(batching.whole_batch(lambda *arrays: core(*arrays, *static)))


def _distances_core(free, source, max_dist: int):
    b, h, w = free.shape
    nbits = max(1, int(max_dist).bit_length())
    passable = _packed(free)
    start = _points((h, w), source) & passable
    bit_of = jnp.arange(nbits, dtype=jnp.int32)

    def cond(s):
        d, _, _, _, alive = s
        return (d < max_dist) & alive

    def body(s):
        d, front, seen, planes, _ = s
        d = d + 1
        new = expand(front) & passable & ~seen
        mask = jnp.where(((d >> bit_of) & 1) == 1, _ONES, jnp.uint32(0))
        planes = planes | (new[None] & mask[:, None, None, None])
        return d, new, seen | new, planes, jnp.any(_nonempty(new))

    planes0 = jnp.zeros((nbits, *start.shape), jnp.uint32)
    init = (jnp.int32(0), start, start, planes0, jnp.any(_nonempty(start)))
    _, _, seen, planes, _ = jax.lax.while_loop(cond, body, init)
    bits = packing.unpack_rows(jnp.moveaxis(planes, -1, 0), w).astype(jnp.int32)  # [B, nbits, H, W]
    dist = jnp.sum(bits << bit_of[None, :, None, None], axis=1)
    return (jnp.where(packing.unpack_rows(jnp.moveaxis(seen, -1, 0), w), dist, UNREACHABLE),)


def bfs_distances(free: jax.Array, source: jax.Array, max_dist: int) -> jax.Array:
    """BFS distance from ``source`` to every cell, through 4-connected FREE cells.

    Args:
      free: bool[H, W] passable cells.
      source: int32[2] (row, col); if it is not FREE nothing is reachable.
      max_dist: static bound on the path length.
    Returns:
      int32[H, W]: the distance, or UNREACHABLE (-1) where no path of length <= max_dist exists.
    """
    return _batched(_distances_core, int(max_dist))(free, jnp.asarray(source, jnp.int32))[0]


@functools.partial(jax.jit, static_argnames=("size", "max_dist"))
def local_distances(free: jax.Array, source: jax.Array, size: int, max_dist: int) -> jax.Array:
    """BFS distances inside the ``size`` x ``size`` box centred on ``source`` (size odd).

    Paths may only use FREE cells inside the box (the box is the search region); cells outside
    the grid are not passable. Returns ``FIELD_DTYPE`` (int16) [size, size], UNREACHABLE (-1)
    where none of length <= max_dist exists (``max_dist`` and the box must keep path lengths
    within ``MAX_FIELD_DISTANCE``: ValueError otherwise). Cheap: the box, not the grid, sets the
    cost of each BFS pass.

    The box is one slice of the padded grid (``maps.sliced_crop``): gathered cell by cell inside
    this function, XLA fused the gather into the search's packing and the whole query took
    1.3-1.5x as long (512 floor plans of 100x100, a 63-cell box; 2026-12-21).
    """
    h, w = free.shape
    inside = (source[0] >= 0) & (source[0] < h) & (source[1] >= 0) & (source[1] < w)
    field = _box_field(sliced_crop(free, source, size, False), _field_bound(size, max_dist))
    # A slice clamps a source off the grid: nothing is reachable from there. (Masking the box
    # instead cost more than the search: XLA fused the mask into the packing.)
    return jnp.where(inside, field, jnp.asarray(UNREACHABLE, FIELD_DTYPE))


def _box_field(box: jax.Array, bound: int) -> jax.Array:
    """BFS distances from the centre of a square box bool[S, S], as ``FIELD_DTYPE``."""
    centre = jnp.array([box.shape[0] // 2, box.shape[1] // 2], jnp.int32)
    return bfs_distances(box, centre, bound).astype(FIELD_DTYPE)


# --------------------------------------------------------------------------- nearest target


def _search_start(free, target, source):
    """(passable, goal, start, hit0, found0): the packed sets a search toward ``target`` begins
    with (FREE cells, FREE targets, the source if FREE, the source if a target) and per item
    whether the source is a target."""
    h, w = free.shape[1:]
    passable = _packed(free)
    goal = _packed(target) & passable
    start = _points((h, w), source) & passable
    hit0 = start & goal
    return passable, goal, start, hit0, _nonempty(hit0)


def _nearest_core(free, target, source, max_dist: int):
    passable, goal, start, hit0, found0 = _search_start(free, target, source)

    def cond(s):
        d, _, _, _, found, _, alive = s
        return (d < max_dist) & jnp.any(alive & ~found)

    def body(s):
        d, front, seen, hit, found, dist, _ = s
        new = expand(front) & passable & ~seen
        new_hit = new & goal
        now = _nonempty(new_hit) & ~found
        # An item's first hit is kept; its later layers are ignored (cheaper than stopping it).
        return (
            d + 1,
            new,
            seen | new,
            hit | (new_hit & _items(now)),
            found | now,
            jnp.where(now, d + 1, dist),
            _nonempty(new),
        )

    dist0 = jnp.where(found0, 0, UNREACHABLE).astype(jnp.int32)
    init = (jnp.int32(0), start, start, hit0, found0, dist0, _nonempty(start))
    _, _, _, hit, found, dist, _ = jax.lax.while_loop(cond, body, init)
    cell = jnp.where(found[:, None], _first_cells(hit), source)
    return found, cell, dist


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
    return _batched(_nearest_core, int(max_dist))(free, target, jnp.asarray(source, jnp.int32))


# --------------------------------------------------------------------------- shortest path

_NEIGHBOURS = ((-1, 0), (0, -1), (0, 1), (1, 0))  # trace-back preference: up, left, right, down


def _path_core(free, source, goal_mask, max_len: int, keep: int | None = None):
    """Shortest path from ``source`` to the nearest cell of ``goal_mask`` (row-major ties).
    The search goes up to ``max_len`` steps; the first ``keep`` steps of the path are returned."""
    keep = max_len if keep is None else keep
    b = free.shape[0]
    passable, goal, start, hit0, found0 = _search_start(free, goal_mask, source)

    def cond(s):
        d, *_, alive = s
        return (d < max_len) & alive

    def body(s):
        d, front, seen, lo, hi, hit, found, length, _ = s
        d = d + 1
        new = expand(front) & passable & ~seen
        m = d % 3  # the layer index mod 3, in two bit planes
        lo = lo | jnp.where(m == 1, new, jnp.uint32(0))
        hi = hi | jnp.where(m == 2, new, jnp.uint32(0))
        new_hit = new & goal
        now = _nonempty(new_hit) & ~found
        hit = hit | (new_hit & _items(now))
        found = found | now
        front = new & ~_items(found)  # an item stops once it reaches a goal
        return d, front, seen | new, lo, hi, hit, found, jnp.where(now, d, length), jnp.any(_nonempty(front))

    zeros = jnp.zeros_like(start)
    front0 = start & ~_items(found0)
    alive0 = jnp.any(_nonempty(front0))
    init = (jnp.int32(0), front0, start, zeros, zeros, hit0, found0, jnp.zeros(b, jnp.int32), alive0)
    _, _, seen, lo, hi, hit, found, length, _ = jax.lax.while_loop(cond, body, init)
    target = jnp.where(found[:, None], _first_cells(hit), source)
    moves = jnp.array(_NEIGHBOURS, jnp.int32)

    def trace(seen, lo, hi, found, length, source, target):
        def layer(cell):
            return _get_bit(lo, cell).astype(jnp.int32) + 2 * _get_bit(hi, cell).astype(jnp.int32)

        def back(i, s):
            path, cell = s
            step = length - i  # ``cell`` lies at distance ``step``: write it, move one closer
            path = path.at[step].set(cell, mode="drop")
            nbrs = cell[None] + moves
            want = (step - 1) % 3
            ok = jax.vmap(lambda c: _get_bit(seen, c) & (layer(c) == want))(nbrs)
            return path, jnp.where(step > 0, nbrs[jnp.argmax(ok)], cell)

        path0 = jnp.broadcast_to(target, (keep + 1, 2))
        path, _ = jax.lax.fori_loop(0, jnp.where(found, length, 0) + 1, back, (path0, target))
        return path

    first = lambda x: jnp.moveaxis(x, -1, 0)
    path = jax.vmap(trace)(first(seen), first(lo), first(hi), found, length, source, target)
    return path, jnp.where(found, length, UNREACHABLE), found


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
    target = jnp.asarray(target, jnp.int32)
    h, w = free.shape
    goal = (jnp.arange(h)[:, None] == target[0]) & (jnp.arange(w)[None, :] == target[1])
    return _batched(_path_core, int(max_len), None)(free, jnp.asarray(source, jnp.int32), goal)


def nearest_path(
    free: jax.Array, target: jax.Array, source: jax.Array, max_len: int, keep: int | None = None
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """A shortest path to the nearest ``target`` cell (``nearest_target``'s cell): one search.

    Returns (path int32[keep + 1, 2], length int32, found bool) as ``shortest_path``, with
    ``keep`` (default ``max_len``) bounding the steps returned: when ``length > keep`` only the
    first ``keep + 1`` cells of the path come back (the search itself still goes to
    ``max_len``), else ``path[length]`` is the target ``nearest_target`` returns.
    """
    keep = None if keep is None or keep >= max_len else int(keep)
    return _batched(_path_core, int(max_len), keep)(free, jnp.asarray(source, jnp.int32), target)


def trace_field(field: jax.Array, goal: jax.Array, max_len: int) -> jax.Array:
    """Trace a shortest path back through a BFS distance field int[S, S] (as
    ``bfs_distances`` returns) from ``goal`` (int32[2], reachable) to the source.

    Returns int32[max_len + 1, 2] in the field's coordinates: entry 0 the source, entry
    ``field[goal]`` the goal, later entries repeat the goal. Same neighbour preference as
    ``shortest_path`` (up, left, right, down), hence the same path. Under ``jax.vmap`` the batch
    is traced in one loop as long as its longest path; an item whose path is traced writes
    nothing more (a vmapped loop would select the whole path buffer at every step).
    """
    return _batched(_trace_field_core, int(max_len))(field, jnp.asarray(goal, jnp.int32))[0]


def _trace_field_core(field, goal, max_len: int):
    b, s0, s1 = field.shape
    items = jnp.arange(b)
    moves = jnp.array(_NEIGHBOURS, jnp.int32)
    # Clamped like the per-item read it replaces (a plain index would fill off the field).
    length = field.at[items, goal[:, 0], goal[:, 1]].get(mode="clip").astype(jnp.int32)  # -1: nothing

    def dist_at(c):  # [b, 4, 2] -> [b, 4]; off the field -2
        inside = (c[..., 0] >= 0) & (c[..., 0] < s0) & (c[..., 1] >= 0) & (c[..., 1] < s1)
        at = field[items[:, None], jnp.clip(c[..., 0], 0, s0 - 1), jnp.clip(c[..., 1], 0, s1 - 1)]
        return jnp.where(inside, at.astype(jnp.int32), -2)

    def body(s):
        i, path, cell = s
        step = length - i  # ``cell`` lies at distance ``step``: write it, move one closer
        slot = jnp.where(step >= 0, step, max_len + 1)  # past the buffer: dropped
        path = path.at[items, slot].set(cell, mode="drop")
        nbrs = cell[:, None, :] + moves
        ok = dist_at(nbrs) == (step - 1)[:, None]
        nxt = nbrs[items, jnp.argmax(ok, axis=1)]
        return i + 1, path, jnp.where((step > 0)[:, None], nxt, cell)

    path0 = jnp.broadcast_to(goal[:, None, :], (b, max_len + 1, 2))
    last = jnp.max(length, initial=0)
    _, path, _ = jax.lax.while_loop(lambda s: s[0] <= last, body, (jnp.int32(0), path0, goal))
    return (path,)
