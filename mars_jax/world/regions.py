"""Connected FREE regions of a grid (4-neighbour moves, as the agents walk): each FREE cell's
region and the largest region, for the worlds whose generators can leave pockets (caves, maps
from files)."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def labels(free: jax.Array) -> jax.Array:
    """int32[H, W]: each FREE cell's region, named by its smallest row-major cell index; H * W
    on the other cells.

    Min-label propagation with pointer jumping: a cell takes the least label of itself and its
    FREE neighbours, then the label of the cell its label names (a cell of the same region, so
    labels only fall and stay within their region). Pure; ``jax.vmap`` batches it.
    """
    h, w = free.shape
    n = h * w
    none = jnp.int32(n)
    start = jnp.where(free, jnp.arange(n, dtype=jnp.int32).reshape(h, w), none)

    def spread(lab):
        pad = jnp.pad(lab, 1, constant_values=n)
        near = jnp.minimum(
            jnp.minimum(pad[:-2, 1:-1], pad[2:, 1:-1]), jnp.minimum(pad[1:-1, :-2], pad[1:-1, 2:])
        )
        return jnp.where(free, jnp.minimum(lab, near), none)

    def jump(lab):
        table = jnp.concatenate([lab.reshape(-1), none[None]])
        return table[lab.reshape(-1)].reshape(h, w)

    def body(state):
        lab, _ = state
        new = jump(jump(spread(lab)))
        return new, jnp.any(new != lab)

    lab, _ = jax.lax.while_loop(lambda s: s[1], body, (start, jnp.bool_(True)))
    return lab


def largest(free: jax.Array) -> jax.Array:
    """bool[H, W]: the FREE cells of the largest connected FREE region (of equal ones, the one
    holding the first cell in row-major order); all False where nothing is FREE."""
    lab = labels(free)
    n = free.size
    counts = jnp.zeros(n + 1, jnp.int32).at[lab.reshape(-1)].add(1)[:n]
    return free & (lab == jnp.argmax(counts))
