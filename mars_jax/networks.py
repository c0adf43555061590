"""The Q-network: the paper's CNN (two 3x3 convolutions, stride 1 then 2, ReLU, a dense head).

``QNetwork()(obs)`` maps float32[B, 45, 45, C] observations to float32[B, 25] Q-values. Widths,
strides and the convolution's implementation are fields; the parameters are the same pytree for
either implementation, so a checkpoint runs with both.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from mars_jax import maps

IMPLEMENTATIONS = ("im2col", "xla")


def patches(x: jax.Array, size: int, stride: int) -> jax.Array:
    """float[B, H, W, C] -> float[B, H', W', size*size*C]: the VALID receptive fields, flattened
    in (row, col, channel) order, the order of a flattened HWIO kernel."""
    _, h, w, _ = x.shape
    oh, ow = (h - size) // stride + 1, (w - size) // stride + 1
    cols = [
        x[:, i : i + stride * (oh - 1) + 1 : stride, j : j + stride * (ow - 1) + 1 : stride, :]
        for i in range(size)
        for j in range(size)
    ]
    return jnp.concatenate(cols, axis=-1)


class Conv(nn.Module):
    """A VALID 2D convolution with an HWIO kernel, run as im2col + matmul or as XLA's conv."""

    features: int
    kernel_size: int = 3
    stride: int = 1
    implementation: str = "im2col"
    dtype: Any = jnp.float32  # computation dtype (parameters stay float32)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        k = self.kernel_size
        kernel = self.param(
            "kernel", nn.initializers.lecun_normal(), (k, k, x.shape[-1], self.features), jnp.float32
        )
        bias = self.param("bias", nn.initializers.zeros, (self.features,), jnp.float32)
        x, kernel = x.astype(self.dtype), kernel.astype(self.dtype)
        if self.implementation == "im2col":
            y = patches(x, k, self.stride) @ kernel.reshape(-1, self.features)
        elif self.implementation == "xla":
            y = jax.lax.conv_general_dilated(
                x, kernel, (self.stride, self.stride), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC")
            )
        else:
            raise ValueError(f"implementation must be one of {IMPLEMENTATIONS}, got {self.implementation!r}")
        return y + bias.astype(self.dtype)


class QNetwork(nn.Module):
    """Conv(features[0], 3x3, strides[0]) - ReLU - Conv(features[1], 3x3, strides[1]) - ReLU -
    [Dense(hidden) - ReLU] - Dense(num_actions). The paper: features (64, 64), strides (1, 2),
    no hidden layer."""

    num_actions: int = 25
    features: Sequence[int] = (64, 64)
    strides: Sequence[int] = (1, 2)
    hidden: int = 0
    implementation: str = "im2col"
    dtype: Any = jnp.float32  # computation dtype; Q-values are returned as float32

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        x = obs.astype(self.dtype)
        for f, s in zip(self.features, self.strides, strict=True):
            x = nn.relu(Conv(f, 3, s, self.implementation, self.dtype)(x))
        x = x.reshape(x.shape[0], -1)
        if self.hidden:
            x = nn.relu(nn.Dense(self.hidden, dtype=self.dtype)(x))
        return nn.Dense(self.num_actions, dtype=self.dtype)(x).astype(jnp.float32)


def encode(codes: jax.Array) -> jax.Array:
    """int8[..., S, S] local windows -> float32[..., S, S, 4] observations (``maps.encode_observation``)."""
    return maps.encode_observation(codes)


def decode(obs: jax.Array) -> jax.Array:
    """float32[..., S, S, 4] observations -> int8[..., S, S] cell codes (the compact replay form)."""
    return jnp.argmax(obs[..., :3], axis=-1).astype(jnp.int8)
