"""The world families the environments explore, one name each, and one call that draws a
world of any of them: ``generate(key, world, size, ...)`` -> int8[size, size] of FREE / WALL.

- ``"maze"``: the paper's mazes (``maze.generate``): corridors ``width`` wide between walls
  ``thickness`` thick, ``loop_fraction`` of the closed walls opened.
- ``"rooms"``: indoor floor plans (``rooms.generate``): a binary space partition ``room_depth``
  deep, no room split below ``room_min_side``, a door ``door_width`` wide in every wall,
  ``extra_doors`` / ``open_plan`` chances of a second door / of no wall.
- ``"caves"``: a cellular automaton (``caves.generate``): ``cave_fill`` WALL at the start,
  ``cave_steps`` smoothing steps, the largest connected FREE region kept.
- ``"bank"``: maps given by the user (``EnvParams.maze_bank``, loaded from files with
  ``world.bank.load_bank``): nothing is generated.

In every world each FREE cell is reachable from every other, and the same key gives the same
world. Static settings (``size`` and the integer ones) fix shapes; the shares may be traced.
"""

from __future__ import annotations

import difflib

import jax

from mars_jax.world import caves, maze, rooms

WORLDS = ("maze", "rooms", "caves", "bank")


def check(
    world: str,
    size: int,
    width: int = 1,
    thickness: int = 1,
    room_depth: int = 4,
    room_min_side: int = 6,
    door_width: int = 2,
    cave_steps: int = 4,
) -> None:
    """Raise ValueError naming the first bad static setting of ``world``."""
    if world not in WORLDS:
        close = difflib.get_close_matches(str(world), WORLDS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"world must be one of {', '.join(WORLDS)}, got {world!r}{hint}")
    if world == "maze":
        maze.lattice(size, width, thickness)
    elif world == "rooms":
        rooms.check(size, thickness, room_depth, room_min_side, door_width)
    elif world == "caves":
        caves.check(size, cave_steps)


def generate(
    key: jax.Array,
    world: str,
    size: int,
    width: int = 1,
    thickness: int = 1,
    room_depth: int = 4,
    room_min_side: int = 6,
    door_width: int = 2,
    cave_steps: int = 4,
    loop_fraction: float | jax.Array = 0.0,
    extra_doors: float | jax.Array = 0.0,
    open_plan: float | jax.Array = 0.0,
    cave_fill: float | jax.Array = 0.45,
) -> jax.Array:
    """A random world int8[size, size] of the family ``world`` (not ``"bank"``: its maps are
    given). Pure; ``jax.vmap`` over ``key`` batches it."""
    check(world, size, width, thickness, room_depth, room_min_side, door_width, cave_steps)
    if world == "maze":
        return maze.generate(key, size, width, thickness, loop_fraction)
    if world == "rooms":
        return rooms.generate(
            key, size, thickness, room_depth, room_min_side, door_width, extra_doors, open_plan
        )
    if world == "caves":
        return caves.generate(key, size, cave_fill, cave_steps)
    raise ValueError(
        "world 'bank' generates nothing: its maps come from EnvParams.maze_bank (world.bank.load_bank)"
    )
