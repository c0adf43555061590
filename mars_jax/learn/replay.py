"""A uniform replay buffer in JAX: fixed-size circular arrays, written a batch at a time.

The buffer stores any pytree of arrays (``Transition`` for the Double DQN trainer), one slot
per leading index. Observations go in in their compact forms (``observations.compact``: 2-bit
cell codes packed four a byte with ``pack``, bytes, float16), action masks as bits of one
``uint32`` (``pack_mask``).
"""

from __future__ import annotations

from typing import Any

import chex
import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One (n-step) transition per leading index.

    obs / next_obs: compact observations (``observations.compact``); action int32; reward
    float32: the (n-step) return, unscaled; discount float32: the bootstrap's weight
    gamma^m * (1 - terminal), m the steps the return covers (0 ends the return there);
    next_mask uint32: bits of the actions the target's argmax may take at next_obs (all ones
    when unmasked); mask uint32: those at obs; expert int32: the greedy planner's cluster at
    obs (-1 where it has none: a dead end); next_expert int32: the same at next_obs.
    """

    obs: Any
    action: chex.Array
    reward: chex.Array
    discount: chex.Array
    next_obs: Any
    next_mask: chex.Array
    mask: chex.Array
    expert: chex.Array
    next_expert: chex.Array


@struct.dataclass
class Buffer:
    """``data`` holds ``capacity`` slots (a pytree, leading axis); ``pointer`` is the next slot,
    ``size`` how many slots have been written (at most ``capacity``)."""

    data: Any
    pointer: chex.Array  # int32
    size: chex.Array  # int32

    @property
    def capacity(self) -> int:
        return jax.tree_util.tree_leaves(self.data)[0].shape[0]


def init(capacity: int, example: Any) -> Buffer:
    """An empty buffer of ``capacity`` slots shaped like ``example`` (a pytree of one slot's
    arrays, or of ``jax.ShapeDtypeStruct``)."""
    if capacity < 1:
        raise ValueError(f"buffer capacity must be positive, got {capacity}")
    data = jax.tree_util.tree_map(lambda x: jnp.zeros((capacity, *x.shape), x.dtype), example)
    return Buffer(data=data, pointer=jnp.int32(0), size=jnp.int32(0))


def add(buffer: Buffer, batch: Any) -> Buffer:
    """Write a batch of B slots (leading axis B <= capacity) at the pointer, wrapping around."""
    n = jax.tree_util.tree_leaves(batch)[0].shape[0]
    if n > buffer.capacity:
        raise ValueError(f"a batch of {n} transitions does not fit a buffer of {buffer.capacity}")
    idx = (buffer.pointer + jnp.arange(n, dtype=jnp.int32)) % buffer.capacity
    data = jax.tree_util.tree_map(lambda d, b: d.at[idx].set(b), buffer.data, batch)
    return Buffer(
        data=data,
        pointer=(buffer.pointer + n) % buffer.capacity,
        size=jnp.minimum(buffer.size + n, buffer.capacity),
    )


def sample(buffer: Buffer, key: jax.Array, batch_size: int) -> Any:
    """``batch_size`` slots drawn uniformly (with replacement) from the written ones."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree_util.tree_map(lambda d: d[idx], buffer.data)
