"""Caves: a cellular automaton's smoothed noise, with only its largest connected FREE region.

Each cell starts as WALL with chance ``fill``; then ``steps`` times every cell becomes WALL
where at least 5 of the 9 cells of its 3x3 neighbourhood are (cells beyond the grid count as
WALL), else FREE. The outer ring stays WALL, and FREE cells outside the largest connected FREE
region become WALL (``regions.largest``), so every FREE cell is reachable.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from mars_jax.world import regions
from mars_jax.world.maps import CELL_DTYPE, FREE, WALL
from mars_jax.world.settings import check_share

MIN_SIZE = 15
MAX_STEPS = 16


def check(size: int, steps: int) -> None:
    """Raise ValueError naming the first bad cave setting (static values)."""
    if size < MIN_SIZE:
        raise ValueError(f"caves: size must be at least {MIN_SIZE}, got {size}")
    if not 0 <= steps <= MAX_STEPS:
        raise ValueError(f"caves: cave_steps must lie in [0, {MAX_STEPS}], got {steps}")


def _smooth(wall: jax.Array) -> jax.Array:
    """One automaton step: WALL where at least 5 of the 3x3 neighbourhood are WALL."""
    pad = jnp.pad(wall.astype(jnp.int32), 1, constant_values=1)
    h, w = wall.shape
    count = sum(pad[i : i + h, j : j + w] for i in range(3) for j in range(3))
    return count >= 5


@functools.partial(jax.jit, static_argnames=("size", "steps"))
def _generate(key, fill, size, steps):
    ring = jnp.zeros((size, size), bool).at[1:-1, 1:-1].set(True)
    wall = (jax.random.uniform(key, (size, size)) < fill) | ~ring
    wall = jax.lax.fori_loop(0, steps, lambda _, x: _smooth(x) | ~ring, wall)
    free = regions.largest(~wall)
    return jnp.where(free, FREE, WALL).astype(CELL_DTYPE)


def generate(key: jax.Array, size: int, fill: float | jax.Array = 0.45, steps: int = 4) -> jax.Array:
    """A random cave int8[size, size] of FREE (1) and WALL (2) cells.

    Args:
      key: PRNG key; the same key gives the same cave.
      size: side L (static, >= 15).
      fill: chance that a cell starts as WALL (may be traced; a concrete value outside [0, 1]
        raises ValueError). Near 0.5 and above, the caves break into pockets and the largest
        region shrinks.
      steps: automaton steps (static, 0-16): more steps, smoother walls.

    Pure and jit-compiled once per static setting; ``jax.vmap`` batches it.
    """
    check(size, steps)
    check_share(fill, "caves: cave_fill")
    return _generate(key, jnp.asarray(fill, jnp.float32), size, steps)
