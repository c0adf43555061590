"""A uniform replay buffer in JAX: fixed-size circular arrays, written a batch at a time.

Observations are stored as int8 cell codes (``networks.decode``), 16x smaller than the float32
observation; ``networks.encode`` restores them exactly.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One transition per leading index: obs / next_obs int8[..., S, S], action int32, reward
    float32, terminal bool (no bootstrap)."""

    obs: chex.Array
    action: chex.Array
    reward: chex.Array
    next_obs: chex.Array
    terminal: chex.Array


@struct.dataclass
class Buffer:
    """``data`` holds ``capacity`` transitions; ``pointer`` is the next slot, ``size`` how many
    slots have been written (at most ``capacity``)."""

    data: Transition
    pointer: chex.Array  # int32
    size: chex.Array  # int32

    @property
    def capacity(self) -> int:
        return self.data.action.shape[0]


def init(capacity: int, window: int) -> Buffer:
    """An empty buffer of ``capacity`` transitions of ``window`` x ``window`` observations."""
    if capacity < 1:
        raise ValueError(f"buffer capacity must be positive, got {capacity}")
    data = Transition(
        obs=jnp.zeros((capacity, window, window), jnp.int8),
        action=jnp.zeros(capacity, jnp.int32),
        reward=jnp.zeros(capacity, jnp.float32),
        next_obs=jnp.zeros((capacity, window, window), jnp.int8),
        terminal=jnp.zeros(capacity, bool),
    )
    return Buffer(data=data, pointer=jnp.int32(0), size=jnp.int32(0))


def add(buffer: Buffer, batch: Transition) -> Buffer:
    """Write a batch of B transitions (B <= capacity) at the pointer, wrapping around."""
    n = batch.action.shape[0]
    if n > buffer.capacity:
        raise ValueError(f"a batch of {n} transitions does not fit a buffer of {buffer.capacity}")
    idx = (buffer.pointer + jnp.arange(n, dtype=jnp.int32)) % buffer.capacity
    data = jax.tree_util.tree_map(lambda d, b: d.at[idx].set(b), buffer.data, batch)
    return Buffer(
        data=data,
        pointer=(buffer.pointer + n) % buffer.capacity,
        size=jnp.minimum(buffer.size + n, buffer.capacity),
    )


def sample(buffer: Buffer, key: jax.Array, batch_size: int) -> Transition:
    """``batch_size`` transitions drawn uniformly (with replacement) from the written slots."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return jax.tree_util.tree_map(lambda d: d[idx], buffer.data)
