"""The lattice search: BFS on the maze-cell graph of a perfect lattice maze.

In a maze of corridor width 1 and wall thickness 1 (the default), FREE cells sit on a
lattice: maze cells ("nodes") at odd (row, col), the openings between them at (odd, even) or
(even, odd), and the cells at (even, even) are always WALL. A FREE path alternates node,
opening, node, so the grid distance between nodes is twice their distance in the node graph.
Searching the node graph is exact and costs a quarter of the cells per pass and half the
passes. Openings need no search of their own: one is reached one step after the first of its
two nodes, so a target opening next to the layer at distance d lies at distance d + 1, and
one next to an earlier layer would have ended the search there.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mars_jax.world import batching, packing
from mars_jax.world.maps import crop

# The grid search's machinery (packed sets, batching, the field bound), shared with it.
from mars_jax.world.paths import (  # noqa: F401
    _ONES,
    FIELD_DTYPE,
    MAX_FIELD_DISTANCE,
    UNREACHABLE,
    _batched,
    _box_field,
    _cols_down,
    _cols_up,
    _field_bound,
    _first_cells,
    _items,
    _nonempty,
    _packed,
    _points,
    _rows_down,
    _rows_up,
)


class _Lattice(NamedTuple):
    """The maze-cell graph of a batch of maps bool[B, H, W] and each item's start."""

    nr: int  # node rows
    nc: int  # node columns
    node_free: jax.Array  # bool[B, nr, nc]
    p_right: jax.Array  # packed [nr, nwc, B]: the edge from node (i, j) to (i, j + 1) is open
    p_down: jax.Array  # packed: the edge from node (i, j) to (i + 1, j) is open
    start: jax.Array  # packed: the first node layer (the source's node, or both ends of its opening)
    base: jax.Array  # int32[B]: grid distance of the first node layer (0 node, 1 opening)
    src_free: jax.Array  # bool[B]: the source is a FREE cell on the grid


def _lattice_nodes(x: jax.Array, nr: int, nc: int) -> jax.Array:
    return x[:, 1 : 2 * nr : 2, 1 : 2 * nc : 2]


def _lattice_pad(x: jax.Array, nr: int, nc: int) -> jax.Array:
    """Opening sets to the node grid's shape: row i / bit j names the opening after node (i, j)."""
    return jnp.pad(x, ((0, 0), (0, nr - x.shape[1]), (0, nc - x.shape[2])))


def _h_openings(x: jax.Array, nr: int, nc: int) -> jax.Array:  # between node (i, j) and (i, j + 1)
    return _lattice_pad(x[:, 1 : 2 * nr : 2, 2 : 2 * nc - 1 : 2], nr, nc)


def _v_openings(x: jax.Array, nr: int, nc: int) -> jax.Array:  # between node (i, j) and (i + 1, j)
    return _lattice_pad(x[:, 2 : 2 * nr - 1 : 2, 1 : 2 * nc : 2], nr, nc)


def _lattice(free: jax.Array, source: jax.Array) -> _Lattice:
    b, h, w = free.shape
    nr, nc = (h - 1) // 2, (w - 1) // 2
    node_free = _lattice_nodes(free, nr, nc)
    right_ok = _h_openings(free, nr, nc) & node_free & jnp.pad(node_free[:, :, 1:], ((0, 0), (0, 0), (0, 1)))
    down_ok = _v_openings(free, nr, nc) & node_free & jnp.pad(node_free[:, 1:], ((0, 0), (0, 1), (0, 0)))
    sr, sc = source[:, 0], source[:, 1]
    on_grid = (sr >= 0) & (sr < h) & (sc >= 0) & (sc < w)
    src_free = on_grid & free[jnp.arange(b), jnp.clip(sr, 0, h - 1), jnp.clip(sc, 0, w - 1)]
    is_node = (sr % 2 == 1) & (sc % 2 == 1)
    is_h, is_v = (sr % 2 == 1) & (sc % 2 == 0), (sr % 2 == 0) & (sc % 2 == 1)
    i1 = jnp.where(is_v, sr // 2 - 1, (sr - 1) // 2)  # the node at, or above / left of, the source
    j1 = jnp.where(is_h, sc // 2 - 1, (sc - 1) // 2)
    i2, j2 = i1 + is_v, j1 + is_h  # the other end of an opening (the node itself for a node)

    def node_set(i, j):
        return _points((nr, nc), jnp.stack([jnp.where(src_free, i, -1), j], -1))

    start = (node_set(i1, j1) | node_set(i2, j2)) & _packed(node_free)
    base = jnp.where(is_node, 0, 1).astype(jnp.int32)
    return _Lattice(nr, nc, node_free, _packed(right_ok), _packed(down_ok), start, base, src_free)


def _lattice_step(lat: _Lattice, front: jax.Array) -> jax.Array:
    """The nodes one edge from a packed node set."""
    right = _cols_up(front & lat.p_right)
    left = _cols_down(front) & lat.p_right
    down = _rows_down(front & lat.p_down)
    up = _rows_up(front) & lat.p_down
    return right | left | down | up


def _lattice_nearest_core(free, target, source, max_dist: int):
    b, h, w = free.shape
    target = target & free
    lat = _lattice(free, source)
    nr, nc, start, base = lat.nr, lat.nc, lat.start, lat.base
    t_node = _packed(_lattice_nodes(target, nr, nc))
    t_h, t_v = _packed(_h_openings(target, nr, nc)), _packed(_v_openings(target, nr, nc))
    sr, sc = source[:, 0], source[:, 1]
    found0 = lat.src_free & target[jnp.arange(b), jnp.clip(sr, 0, h - 1), jnp.clip(sc, 0, w - 1)]

    def beside_h(x):  # horizontal openings next to a node set
        return x | _cols_down(x)

    def beside_v(x):  # vertical openings next to a node set
        return x | _rows_up(x)

    def cond(s):
        k, _, _, _, _, _, found, _, _, alive = s
        return jnp.any(alive & ~found) & (2 * k <= max_dist)

    def body(s):
        # ``front``: the nodes at grid distance base + 2k.
        k, front, seen, hit_n, hit_h, hit_v, found, dist, kind, _ = s
        d_node = base + 2 * k
        new_n = front & t_node
        now_n = _nonempty(new_n) & ~found & (d_node <= max_dist)
        found = found | now_n
        new_h, new_v = beside_h(front) & t_h, beside_v(front) & t_v
        now_o = _nonempty(new_h | new_v) & ~found & (d_node + 1 <= max_dist)
        found = found | now_o
        nxt = _lattice_step(lat, front) & ~seen
        return (
            k + 1,
            nxt,
            seen | nxt,
            hit_n | (new_n & _items(now_n)),
            hit_h | (new_h & _items(now_o)),
            hit_v | (new_v & _items(now_o)),
            found,
            jnp.where(now_n, d_node, jnp.where(now_o, d_node + 1, dist)),
            jnp.where(now_n, 1, jnp.where(now_o, 2, kind)),
            _nonempty(nxt),
        )

    zeros = jnp.zeros_like(start)
    dist0 = jnp.where(found0, 0, UNREACHABLE).astype(jnp.int32)
    kind0 = jnp.zeros(b, jnp.int32)  # what was hit: 0 the source itself, 1 a node, 2 an opening
    init = (jnp.int32(0), start, start, zeros, zeros, zeros, found0, dist0, kind0, _nonempty(start))
    _, _, _, hit_n, hit_h, hit_v, found, dist, kind, _ = jax.lax.while_loop(cond, body, init)

    node_cell = _first_cells(hit_n) * 2 + 1
    h_cell = _first_cells(hit_h) * 2 + jnp.array([1, 2])
    v_cell = _first_cells(hit_v) * 2 + jnp.array([2, 1])
    h_key = jnp.where(_nonempty(hit_h), h_cell[:, 0] * w + h_cell[:, 1], h * w)
    v_key = jnp.where(_nonempty(hit_v), v_cell[:, 0] * w + v_cell[:, 1], h * w)
    open_cell = jnp.where((h_key <= v_key)[:, None], h_cell, v_cell)
    cell = jnp.where((kind == 1)[:, None], node_cell, jnp.where((kind == 2)[:, None], open_cell, source))
    return found, jnp.where(found[:, None], cell, source), dist


def _lattice_distances_core(free, source, max_dist: int):
    """``_distances_core`` by the node search, for maps of odd height and width; distances as
    ``FIELD_DTYPE`` (``max_dist`` at most ``MAX_FIELD_DISTANCE``)."""
    assert max_dist <= MAX_FIELD_DISTANCE, max_dist  # callers bound it (``_field_bound``)
    b, h, w = free.shape
    lat = _lattice(free, source)
    nr, nc = lat.nr, lat.nc
    max_k = max_dist // 2  # node layers base + 2k <= max_dist
    nbits = max(1, max_k.bit_length())
    bit_of = jnp.arange(nbits, dtype=jnp.int32)
    dt = FIELD_DTYPE

    def cond(s):
        k, front, _, _ = s
        return (k < max_k) & jnp.any(_nonempty(front))

    def body(s):
        k, front, seen, planes = s
        k = k + 1
        nxt = _lattice_step(lat, front) & ~seen
        mask = jnp.where(((k >> bit_of) & 1) == 1, _ONES, jnp.uint32(0))
        return k, nxt, seen | nxt, planes | (nxt[None] & mask[:, None, None, None])

    planes0 = jnp.zeros((nbits, *lat.start.shape), jnp.uint32)
    _, _, seen, planes = jax.lax.while_loop(cond, body, (jnp.int32(0), lat.start, lat.start, planes0))
    bits = packing.unpack_rows(jnp.moveaxis(planes, -1, 0), nc).astype(dt)
    layer = jnp.sum(bits << bit_of.astype(dt)[None, :, None, None], 1, dtype=dt)
    big = dt(MAX_FIELD_DISTANCE + 1)  # not reached (big + 1 still fits)
    reached = packing.unpack_rows(jnp.moveaxis(seen, -1, 0), nc)
    node = jnp.where(reached, lat.base.astype(dt)[:, None, None] + 2 * layer, big)
    # An opening lies one step past the nearer of its (one or two) nodes.
    rows = jnp.pad(node, ((0, 0), (1, 1), (0, 0)), constant_values=big)
    cols = jnp.pad(node, ((0, 0), (0, 0), (1, 1)), constant_values=big)
    v_open = jnp.minimum(rows[:, :-1], rows[:, 1:]) + 1  # [B, nr + 1, nc]: even row 2m, odd column
    h_open = jnp.minimum(cols[:, :, :-1], cols[:, :, 1:]) + 1  # [B, nr, nc + 1]: odd row, even column 2m
    corner = jnp.full((b, nr + 1, nc + 1), big)
    even = jnp.stack([corner[:, :, :nc], v_open], -1).reshape(b, nr + 1, 2 * nc)
    even = jnp.concatenate([even, corner[:, :, nc:]], 2)
    odd = jnp.stack([h_open[:, :, :nc], node], -1).reshape(b, nr, 2 * nc)
    odd = jnp.concatenate([odd, h_open[:, :, nc:]], 2)
    dist = jnp.stack([even[:, :nr], odd], 2).reshape(b, 2 * nr, 2 * nc + 1)
    dist = jnp.concatenate([dist, even[:, nr:]], 1)
    at_source = jnp.where(lat.src_free, 0, big).astype(dt)
    dist = dist.at[jnp.arange(b), source[:, 0], source[:, 1]].min(at_source, mode="drop")
    return (jnp.where(free & (dist <= max_dist), dist, dt(UNREACHABLE)),)


@functools.partial(jax.jit, static_argnames=("size", "max_dist"))
def local_distances_lattice(free: jax.Array, source: jax.Array, size: int, max_dist: int) -> jax.Array:
    """``local_distances`` by the node search where it is exact, for mazes of corridor width 1
    and wall thickness 1; returns ``FIELD_DTYPE`` [size, size] as ``local_distances``, on any map.

    The node search needs the lattice (no FREE cell of the box at an even row and even column,
    true of every map of a ``maze.generate(..., width=1, thickness=1)`` maze); a box that breaks
    it is searched by ``local_distances`` instead (under ``jax.vmap`` only those items pay for
    it: ``batching.where_needed``, from the cropped region, so that no whole map is handed to
    the branch). The node search runs on the box widened by one row and
    column where needed so that it starts on an even grid row and column (the lattice's
    parity), with the cells outside the box made impassable.
    """
    bound = _field_bound(size, max_dist)
    half = size // 2
    source = jnp.asarray(source, jnp.int32)
    corner = source - half  # the box's top-left cell
    shift = corner % 2  # 0 or 1: the aligned region starts one cell earlier on an odd corner
    region = size + 2
    box = crop(free, corner - shift + region // 2, region, False)
    inside = (jnp.arange(region)[:, None] >= shift[0]) & (jnp.arange(region)[:, None] < shift[0] + size)
    inside = (
        inside & (jnp.arange(region)[None, :] >= shift[1]) & (jnp.arange(region)[None, :] < shift[1] + size)
    )
    box = box & inside
    on_lattice = ~jnp.any(box[::2, ::2])
    dist = _batched(_lattice_distances_core, bound)(box, shift + half)[0]
    dist = jax.lax.dynamic_slice(dist, (shift[0], shift[1]), (size, size))

    def grid_search(box, shift):  # ``local_distances`` from the region: no whole-map argument
        return _box_field(jax.lax.dynamic_slice(box, (shift[0], shift[1]), (size, size)), bound)

    return batching.where_needed(grid_search, ~on_lattice, dist, box, shift)


def nearest_target_lattice(
    free: jax.Array, target: jax.Array, source: jax.Array, max_dist: int
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """``nearest_target`` on a maze of corridor width 1 and wall thickness 1, searching the
    graph of maze cells.

    Exact when ``free`` has no FREE cell at an (even row, even column), which holds for any
    map of a ``maze.generate(..., width=1, thickness=1)`` maze. Same arguments and results as
    ``nearest_target``; each pass covers a quarter of the cells and half the distance.
    """
    return _batched(_lattice_nearest_core, int(max_dist))(free, target, jnp.asarray(source, jnp.int32))
