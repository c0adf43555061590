"""The swarm's exploration metrics the field reports beside the paper's reward:
how soon the swarm map covers the maze, and how much of what the agents sensed was sensed twice.

- ``LEVELS``: the coverage levels tracked, 5%, 10%, ..., 100% of the maze's FREE cells.
- ``Metrics.coverage_makespan`` int32[len(LEVELS)]: the swarm's makespan (most steps any agent
  has walked) after the move that first took the swarm map U to each level, 0 for levels the
  first scans reach, -1 for levels not reached (yet). ``reached`` updates it after a move.
- ``Metrics.first_scan`` int32[k]: the cells each agent's first scan revealed (its map before
  the first rendez-vous); with ``Metrics.new_own`` (cells its later scans made known in its own
  map) it gives what each agent revealed with its own scans. ``overlap`` = that summed over the
  agents / the cells U knows: 1.0 when no cell was revealed twice (always, for one agent).
- ``makespan_at(coverage_makespan, level)``: the makespan at a level (a multiple of 5%).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

STEPS = 20  # levels 1/20, 2/20, ..., 20/20 of the FREE cells
LEVELS = tuple((i + 1) / STEPS for i in range(STEPS))


def reached(at: jax.Array, free_known: jax.Array, free_total: jax.Array, makespan: jax.Array) -> jax.Array:
    """int32[STEPS]: ``at`` (``coverage_makespan``) with every level that ``free_known`` of
    ``free_total`` FREE cells reaches for the first time set to ``makespan``. Exact integer
    comparison: level i is reached when ``free_known * STEPS >= (i + 1) * free_total``."""
    levels = jnp.arange(1, STEPS + 1, dtype=jnp.int32)
    now = free_known * STEPS >= levels * free_total
    return jnp.where((at < 0) & now, makespan.astype(jnp.int32), at).astype(jnp.int32)


def unreached() -> jax.Array:
    """int32[STEPS]: no level reached."""
    return jnp.full((STEPS,), -1, jnp.int32)


def overlap(first_scan: jax.Array, new_own: jax.Array, known_cells: jax.Array) -> jax.Array:
    """float32: the cells the agents revealed with their own scans (``first_scan`` + ``new_own``,
    int32[k] each), summed over agents, per cell the swarm map knows (``known_cells``)."""
    own = jnp.sum(first_scan) + jnp.sum(new_own)
    return own.astype(jnp.float32) / jnp.maximum(known_cells, 1).astype(jnp.float32)


def level_index(level: float) -> int:
    """The index of ``level`` (a fraction, a multiple of 1/STEPS) in ``LEVELS``; ValueError otherwise."""
    i = round(level * STEPS) - 1
    if not 0 <= i < STEPS or abs((i + 1) / STEPS - level) > 1e-9:
        raise ValueError(f"coverage levels are multiples of {1 / STEPS:g} in (0, 1], got {level}")
    return i


def makespan_at(coverage_makespan, level: float):
    """The makespan at ``level`` from ``coverage_makespan`` [..., STEPS] (NumPy or JAX); -1 where
    the level was not reached."""
    return coverage_makespan[..., level_index(level)]


def curve(coverage_makespan: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(levels, mean makespan) over the mazes of ``coverage_makespan`` [n, STEPS], for the levels
    every maze reached (the coverage-vs-makespan figure)."""
    at = np.asarray(coverage_makespan)
    every = np.all(at >= 0, axis=0)
    return np.asarray(LEVELS)[every], at[:, every].mean(axis=0)
