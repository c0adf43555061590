"""A uniform replay buffer in JAX: fixed-size circular arrays, written a batch at a time.

Observations go in as int8 cell codes (``networks.decode``: UNKNOWN, FREE, WALL) and are stored
bit-packed, four 2-bit codes a byte (``pack``): 507 bytes for a 45x45 window, 64x smaller than
the float32 observation. ``sample`` unpacks them, and ``networks.encode`` restores the
observation exactly.
"""

from __future__ import annotations

import math

import chex
import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """One transition per leading index: obs / next_obs int8[..., S, S] (in a ``Buffer``: packed,
    uint8[..., ceil(S * S / 4)]), action int32, reward float32, terminal bool (no bootstrap)."""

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


def pack(codes: jax.Array) -> jax.Array:
    """int8[..., S, S] cell codes in 0..3 -> uint8[..., ceil(S * S / 4)], four codes a byte."""
    *lead, s, _ = codes.shape
    flat = codes.reshape(*lead, s * s).astype(jnp.uint8)
    pad = -(s * s) % 4
    flat = jnp.pad(flat, [(0, 0)] * len(lead) + [(0, pad)])
    quads = flat.reshape(*lead, -1, 4)
    return (quads[..., 0] | quads[..., 1] << 2 | quads[..., 2] << 4 | quads[..., 3] << 6).astype(jnp.uint8)


def unpack(packed: jax.Array) -> jax.Array:
    """The inverse of ``pack``: uint8[..., n] -> int8[..., S, S] with S = isqrt(4 n)."""
    *lead, n = packed.shape
    s = math.isqrt(4 * n)
    shifts = jnp.array([0, 2, 4, 6], jnp.uint8)
    codes = (packed[..., None] >> shifts) & 3
    return codes.reshape(*lead, 4 * n)[..., : s * s].reshape(*lead, s, s).astype(jnp.int8)


def init(capacity: int, window: int) -> Buffer:
    """An empty buffer of ``capacity`` transitions of ``window`` x ``window`` observations."""
    if capacity < 1:
        raise ValueError(f"buffer capacity must be positive, got {capacity}")
    packed = -(-(window * window) // 4)
    data = Transition(
        obs=jnp.zeros((capacity, packed), jnp.uint8),
        action=jnp.zeros(capacity, jnp.int32),
        reward=jnp.zeros(capacity, jnp.float32),
        next_obs=jnp.zeros((capacity, packed), jnp.uint8),
        terminal=jnp.zeros(capacity, bool),
    )
    return Buffer(data=data, pointer=jnp.int32(0), size=jnp.int32(0))


def add(buffer: Buffer, batch: Transition) -> Buffer:
    """Write a batch of B transitions (B <= capacity) at the pointer, wrapping around."""
    n = batch.action.shape[0]
    if n > buffer.capacity:
        raise ValueError(f"a batch of {n} transitions does not fit a buffer of {buffer.capacity}")
    idx = (buffer.pointer + jnp.arange(n, dtype=jnp.int32)) % buffer.capacity
    batch = batch.replace(obs=pack(batch.obs), next_obs=pack(batch.next_obs))
    data = jax.tree_util.tree_map(lambda d, b: d.at[idx].set(b), buffer.data, batch)
    return Buffer(
        data=data,
        pointer=(buffer.pointer + n) % buffer.capacity,
        size=jnp.minimum(buffer.size + n, buffer.capacity),
    )


def sample(buffer: Buffer, key: jax.Array, batch_size: int) -> Transition:
    """``batch_size`` transitions drawn uniformly (with replacement) from the written slots."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    batch = jax.tree_util.tree_map(lambda d: d[idx], buffer.data)
    return batch.replace(obs=unpack(batch.obs), next_obs=unpack(batch.next_obs))
