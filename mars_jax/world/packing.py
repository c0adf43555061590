"""Bit packers: boolean rows into uint32 words (the path searches' sets), cell codes four to a
byte and action masks into one word (the replay buffer's observations and masks).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def words_per_row(width: int) -> int:
    """uint32 words per packed row of ``width`` cells."""
    return -(-width // 32)


def pack_rows(mask: jax.Array) -> jax.Array:
    """Pack bool[..., H, W] into uint32[..., H, ceil(W/32)]: column c is bit c % 32 of word c // 32."""
    w = mask.shape[-1]
    nw = words_per_row(w)
    padded = jnp.pad(mask, [(0, 0)] * (mask.ndim - 1) + [(0, nw * 32 - w)])
    bits = padded.reshape(*mask.shape[:-1], nw, 32).astype(jnp.uint32)
    return jnp.sum(bits << jnp.arange(32, dtype=jnp.uint32), axis=-1, dtype=jnp.uint32)


def unpack_rows(words: jax.Array, width: int) -> jax.Array:
    """Inverse of ``pack_rows``: uint32[..., H, nw] -> bool[..., H, width]."""
    bits = (words[..., None] >> jnp.arange(32, dtype=jnp.uint32)) & 1
    return bits.reshape(*words.shape[:-1], words.shape[-1] * 32)[..., :width].astype(bool)


def pack_codes(codes: jax.Array) -> jax.Array:
    """int8[..., S, S] cell codes in 0..3 -> uint8[..., ceil(S * S / 4)], four codes a byte."""
    *lead, s, _ = codes.shape
    flat = codes.reshape(*lead, s * s).astype(jnp.uint8)
    pad = -(s * s) % 4
    flat = jnp.pad(flat, [(0, 0)] * len(lead) + [(0, pad)])
    quads = flat.reshape(*lead, -1, 4)
    return (quads[..., 0] | quads[..., 1] << 2 | quads[..., 2] << 4 | quads[..., 3] << 6).astype(jnp.uint8)


def unpack_codes(packed: jax.Array) -> jax.Array:
    """The inverse of ``pack_codes``: uint8[..., n] -> int8[..., S, S] with S = isqrt(4 n)."""
    *lead, n = packed.shape
    s = math.isqrt(4 * n)
    shifts = jnp.array([0, 2, 4, 6], jnp.uint8)
    codes = (packed[..., None] >> shifts) & 3
    return codes.reshape(*lead, 4 * n)[..., : s * s].reshape(*lead, s, s).astype(jnp.int8)


def pack_actions(mask: jax.Array) -> jax.Array:
    """bool[..., A] (A <= 32) -> uint32[...]: action a is bit a."""
    a = mask.shape[-1]
    if a > 32:
        raise ValueError(f"pack_actions holds at most 32 actions, got {a}")
    bits = mask.astype(jnp.uint32) << jnp.arange(a, dtype=jnp.uint32)
    return jnp.sum(bits, axis=-1, dtype=jnp.uint32)


def unpack_actions(bits: jax.Array, num_actions: int) -> jax.Array:
    """The inverse of ``pack_actions``: uint32[...] -> bool[..., num_actions]."""
    return ((bits[..., None] >> jnp.arange(num_actions, dtype=jnp.uint32)) & 1).astype(bool)
