"""Indoor floor plans: rooms from a binary space partition, a door in every wall it draws.

The plan starts as one room inside the outer wall. ``depth`` times, every room that can be
split in two (both halves at least ``min_side`` cells across) is: a wall of the grid's
thickness across its longer side (its shorter side one time in four), at a random place, with
a door ``door_width`` cells wide at a random place along it. Every room is reachable: a wall
never ends in front of a door of the walls around its room (its place is drawn among those
that avoid them, and the place of a possible second door), so the cells on both sides of
every door are FREE and each split joins two connected halves. With chance ``extra_doors`` a
wall gets that second door (loops), and with chance ``open_plan`` it is not built at all (open
plans); both only add FREE cells to the same partition.

Shapes are static (a plan has at most 2**depth rooms); the shares may be traced.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mars_jax.world.maps import CELL_DTYPE, FREE, WALL
from mars_jax.world.settings import check_share

MAX_DEPTH = 8
MIN_SIZE = 15


class _Room(NamedTuple):
    """One room of the partition (int32 scalars; leading axis: the rooms of a level)."""

    box: jax.Array  # int32[4] (row0, row1, col0, col1), half-open: its FREE cells
    # int32[4, 2, 2]: per side (top, bottom, left, right) two door spans (lo, hi); lo == hi: none
    doors: jax.Array
    live: jax.Array  # bool: a room (False: the unused half of a room that was not split)


class _Wall(NamedTuple):
    """What one split draws: the wall, its doors (boxes as ``_Room.box``; empty: nothing)."""

    wall: jax.Array  # int32[4]
    door: jax.Array  # int32[4]
    extra: jax.Array  # int32[4]


def check(size: int, thickness: int, depth: int, min_side: int, door_width: int) -> None:
    """Raise ValueError naming the first bad floor-plan setting (static values)."""
    checks = [
        (thickness >= 1, f"rooms: wall thickness must be at least 1, got {thickness}"),
        (0 <= depth <= MAX_DEPTH, f"rooms: room_depth must lie in [0, {MAX_DEPTH}], got {depth}"),
        (min_side >= 2, f"rooms: room_min_side must be at least 2, got {min_side}"),
        (
            1 <= door_width <= min_side,
            f"rooms: door_width must lie in [1, room_min_side={min_side}], got {door_width}",
        ),
        (size >= MIN_SIZE, f"rooms: size must be at least {MIN_SIZE}, got {size}"),
        (
            size - 2 * thickness >= min_side,
            f"rooms: size {size} leaves no room of room_min_side {min_side} inside walls {thickness} thick",
        ),
    ]
    for ok, message in checks:
        if not ok:
            raise ValueError(message)


def _pick(key: jax.Array, ok: jax.Array) -> jax.Array:
    """A uniformly random index where ``ok`` (bool[n]) holds (0 where none does)."""
    return jnp.argmax(jnp.where(ok, jax.random.uniform(key, ok.shape), -1.0)).astype(jnp.int32)


def _clear(p: jax.Array, span: jax.Array, t: int) -> jax.Array:
    """bool[n]: a wall of thickness ``t`` at each position ``p`` misses the door spans [2, 2]."""
    lo, hi = span[:, 0][:, None], span[:, 1][:, None]
    return jnp.all((p + t <= lo) | (p >= hi) | (lo >= hi), axis=0)


def _within(span: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """The door spans [2, 2] that lie in [lo, hi); the others emptied."""
    inside = (span[:, 0] >= lo) & (span[:, 1] <= hi) & (span[:, 0] < span[:, 1])
    return jnp.where(inside[:, None], span, 0)


def _split(key, room: _Room, extra_doors, open_plan, size: int, t: int, min_side: int, door: int):
    """Split one room: (first half, second half, what was drawn)."""
    k_dir, k_pos, k_door, k_extra, k_has, k_open = jax.random.split(key, 6)
    r0, r1, c0, c1 = room.box
    h, w = r1 - r0, c1 - c0
    can_h = room.live & (h >= 2 * min_side + t)  # a wall across the columns, splitting the rows
    can_v = room.live & (w >= 2 * min_side + t)
    longer = jax.random.uniform(k_dir) < 0.75
    prefer_h = jnp.where(h == w, jax.random.uniform(k_dir, ()) < 0.5, (h > w) == longer)
    horiz = can_h & (~can_v | prefer_h)
    p = jnp.arange(size, dtype=jnp.int32)
    lo, hi = jnp.where(horiz, r0, c0), jnp.where(horiz, r1, c1)
    # The wall's two ends meet the sides across it (left and right for a horizontal wall).
    ends = jnp.where(horiz, room.doors[2:], room.doors[:2])
    place = (p >= lo + min_side) & (p + t <= hi - min_side) & _clear(p, ends[0], t) & _clear(p, ends[1], t)
    split = (can_h | can_v) & place.any()
    s = _pick(k_pos, place)
    alo, ahi = jnp.where(horiz, c0, r0), jnp.where(horiz, c1, r1)  # along the wall
    fits = (p >= alo) & (p + door <= ahi)
    d = _pick(k_door, fits)
    other = fits & ((p + door <= d) | (p >= d + door))
    e = jnp.where(other.any(), _pick(k_extra, other), d)
    has_extra = jax.random.uniform(k_has) < extra_doors
    open_ = jax.random.uniform(k_open) < open_plan

    def across(a, b):  # the box of rows/cols [a, b) along the wall, through its thickness
        return jnp.where(horiz, jnp.stack([s, s + t, a, b]), jnp.stack([a, b, s, s + t]))

    nothing = jnp.zeros(4, jnp.int32)
    drawn = _Wall(
        wall=jnp.where(split & ~open_, across(alo, ahi), nothing),
        door=jnp.where(split, across(d, d + door), nothing),
        extra=jnp.where(split & has_extra, across(e, e + door), nothing),
    )
    # Walls to come avoid both door places, built or not: a second door changes no wall.
    new = jnp.stack([jnp.stack([d, d + door]), jnp.stack([e, e + door])])
    first_box = jnp.where(horiz, jnp.stack([r0, s, c0, c1]), jnp.stack([r0, r1, c0, s]))
    second_box = jnp.where(horiz, jnp.stack([s + t, r1, c0, c1]), jnp.stack([r0, r1, s + t, c1]))
    top, bottom, left, right = room.doors

    def half(box, before: bool):
        b0, b1 = jnp.where(horiz, box[0], box[2]), jnp.where(horiz, box[1], box[3])
        # Horizontal wall: the new door is the first half's bottom, the second's top; the left
        # and right sides keep the doors within the half's rows. Vertical: likewise turned.
        h_doors = jnp.stack(
            [top if before else new, new if before else bottom, _within(left, b0, b1), _within(right, b0, b1)]
        )
        v_doors = jnp.stack(
            [_within(top, b0, b1), _within(bottom, b0, b1), left if before else new, new if before else right]
        )
        return jnp.where(horiz, h_doors, v_doors)

    first = _Room(
        box=jnp.where(split, first_box, room.box),
        doors=jnp.where(split, half(first_box, True), room.doors),
        live=room.live,
    )
    second = _Room(box=second_box, doors=half(second_box, False), live=split)
    return first, second, drawn


def _render(size: int, t: int, drawn: _Wall) -> jax.Array:
    rows = jnp.arange(size)[:, None]
    cols = jnp.arange(size)[None, :]

    def cells(boxes):  # [S, 4] -> bool[L, L]: the union of the boxes
        inside = (
            (rows[None] >= boxes[:, 0, None, None])
            & (rows[None] < boxes[:, 1, None, None])
            & (cols[None] >= boxes[:, 2, None, None])
            & (cols[None] < boxes[:, 3, None, None])
        )
        return jnp.any(inside, axis=0)

    interior = (rows >= t) & (rows < size - t) & (cols >= t) & (cols < size - t)
    free = interior & (~cells(drawn.wall) | cells(drawn.door) | cells(drawn.extra))
    return jnp.where(free, FREE, WALL).astype(CELL_DTYPE)


@functools.partial(jax.jit, static_argnames=("size", "thickness", "depth", "min_side", "door_width"))
def _generate(key, extra_doors, open_plan, size, thickness, depth, min_side, door_width):
    t = thickness
    room = _Room(
        box=jnp.array([[t, size - t, t, size - t]], jnp.int32),
        doors=jnp.zeros((1, 4, 2, 2), jnp.int32),
        live=jnp.ones(1, bool),
    )
    split = jax.vmap(lambda k, r: _split(k, r, extra_doors, open_plan, size, t, min_side, door_width))
    drawn = []
    for level in range(depth):
        key, sub = jax.random.split(key)
        first, second, walls = split(jax.random.split(sub, 2**level), room)
        room = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), first, second)
        drawn.append(walls)
    if not drawn:
        drawn = [_Wall(*(jnp.zeros((1, 4), jnp.int32),) * 3)]
    return _render(size, t, jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs), *drawn))


def generate(
    key: jax.Array,
    size: int,
    thickness: int = 1,
    depth: int = 4,
    min_side: int = 6,
    door_width: int = 2,
    extra_doors: float | jax.Array = 0.0,
    open_plan: float | jax.Array = 0.0,
) -> jax.Array:
    """A random floor plan int8[size, size] of FREE (1) and WALL (2) cells.

    Args:
      key: PRNG key; the same key gives the same plan.
      size: side L (static, >= 15); thickness: wall thickness in cells (static, >= 1).
      depth: rounds of splitting (static, 0-8): at most 2**depth rooms.
      min_side: no room is split into halves narrower than this (static, >= 2).
      door_width: cells across each door (static, 1 to min_side).
      extra_doors / open_plan: chance that a wall gets a second door / is left out (may be
        traced; a concrete value outside [0, 1] raises ValueError).

    Pure and jit-compiled once per static setting; ``jax.vmap`` batches it.
    """
    check(size, thickness, depth, min_side, door_width)
    check_share(extra_doors, "rooms: extra_doors")
    check_share(open_plan, "rooms: open_plan")
    return _generate(
        key,
        jnp.asarray(extra_doors, jnp.float32),
        jnp.asarray(open_plan, jnp.float32),
        size,
        thickness,
        depth,
        min_side,
        door_width,
    )
