"""The Q-networks: the paper's CNN, a cheaper cluster-aligned network and a wavefront (value
iteration) network for the map alone.

All take the environment's observations as they are (``observation``: the kind, and the
``path_bound`` that scales the ``"distance"`` kind) and encode them first
(``observations.network_input``: a map's int8 cell codes become float32[B, 45, 45, 4]).

- ``QNetwork`` (the paper's): two 3x3 convolutions, stride 1 then 2, ReLU, a dense head;
  [B, 45, 45, C] -> float32[B, 25]. Widths, strides and the convolution's implementation are
  fields; the parameters are the same pytree for either implementation.
- ``ClusterQNetwork``: one cell of its 5x5 grid per cluster action. A map [B, 45, 45, C] is cut
  into its 9x9 clusters (a 9x9, stride-9 layer), a feature observation [B, 25, F] is already
  one row per cluster; then 3x3 layers on the 5x5 grid (LayerNorm, residual) and a head shared
  by all clusters, so cluster a's Q-value is computed where cluster a is. Optionally dueling:
  Q = V + A - mean(A). The grid layers run as XLA's convolution by default (``GridConv``;
  the parameters are those of a Dense over 3x3 patches, the layout of earlier models).
- ``WavefrontQNetwork`` (maps only): a value grown from the agent's cell over learnt passable
  cells for a fixed number of iterations with shared weights (``wavefront``, with a backward
  loop of its own), read out per cluster at its best cell by a learnt frontier score: the path
  lengths that greedy's choice needs, computed by the network from the map.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from mars_jax.envs import observations
from mars_jax.world import maps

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
    observation: str = "map"  # the kind it reads (``"map"`` or ``"distance"``)
    path_bound: int = 96  # the ``"distance"`` kind's scale (``EnvConfig.path_bound``)

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        """Observations [B, *observations.shape(observation)] -> Q-values float32[B, num_actions]."""
        x = observations.network_input(self.observation, obs, self.path_bound).astype(self.dtype)
        for f, s in zip(self.features, self.strides, strict=True):
            x = nn.relu(Conv(f, 3, s, self.implementation, self.dtype)(x))
        x = x.reshape(x.shape[0], -1)
        if self.hidden:
            x = nn.relu(nn.Dense(self.hidden, dtype=self.dtype)(x))
        return nn.Dense(self.num_actions, dtype=self.dtype)(x).astype(jnp.float32)


_GRID_LAYOUT = ("NHWC", "HWIO", "NHWC")


def _same_conv(x: jax.Array, kernel: jax.Array) -> jax.Array:
    return jax.lax.conv_general_dilated(x, kernel, (1, 1), "SAME", dimension_numbers=_GRID_LAYOUT)


@jax.custom_vjp
def grid_conv(x: jax.Array, kernel: jax.Array) -> jax.Array:
    """float32[B, S, S, C], float32[3, 3, C, F] -> float32[B, S, S, F]: XLA's SAME 3x3 convolution,
    with a gradient of our own. XLA:CPU runs the two convolutions of its own gradient 10-20x
    slower inside a loop body (``lax.scan``, where every training step runs) than outside one;
    its forward convolution keeps its speed there. So the kernel's gradient is the padded
    patches' matrix product with the output's, and the input's is a forward convolution with
    the flipped, transposed kernel: the same numbers to float rounding (about 1e-6)."""
    return _same_conv(x, kernel)


def _grid_conv_forward(x: jax.Array, kernel: jax.Array):
    return _same_conv(x, kernel), (x, kernel)


def _grid_conv_backward(saved, dy: jax.Array):
    x, kernel = saved
    cols = patches(jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0))), 3, 1)  # [B, S, S, 9 C]
    d_kernel = cols.reshape(-1, cols.shape[-1]).T @ dy.reshape(-1, dy.shape[-1])
    d_x = _same_conv(dy, jnp.flip(kernel, (0, 1)).transpose(0, 1, 3, 2))
    return d_x, d_kernel.reshape(kernel.shape)


grid_conv.defvjp(_grid_conv_forward, _grid_conv_backward)


class GridConv(nn.Module):
    """A SAME 3x3 convolution on the clusters' grid [B, S, S, C] -> [B, S, S, features], with
    the parameters of a ``Dense`` over the flattened 3x3 patches (kernel [9 C, features] in
    (row, col, channel) order). ``"xla"`` runs XLA's convolution on the kernel reshaped to
    HWIO (on CPU a tenth of the patches' copies: the whole forward pass 2.1x faster at 512
    envs, 1.6x at 16; docs/benchmarks.md); ``"im2col"`` the padded patches times the kernel.
    The two agree to float rounding (about 1e-6)."""

    features: int
    implementation: str = "xla"

    @nn.compact
    def __call__(self, h: jax.Array) -> jax.Array:
        c = h.shape[-1]
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (9 * c, self.features), jnp.float32)
        bias = self.param("bias", nn.initializers.zeros, (self.features,), jnp.float32)
        if self.implementation == "xla":
            y = grid_conv(h, kernel.reshape(3, 3, c, self.features))
        elif self.implementation == "im2col":
            y = patches(jnp.pad(h, ((0, 0), (1, 1), (1, 1), (0, 0))), 3, 1) @ kernel
        else:
            raise ValueError(f"implementation must be one of {IMPLEMENTATIONS}, got {self.implementation!r}")
        return y + bias


class CellConv(nn.Module):
    """``nn.Conv(features, (3, 3), padding="SAME")`` on [B, S, S, C], the same parameters
    (kernel float32[3, 3, C, features], bias) and the same forward numbers, with
    ``grid_conv``'s gradient: inside the trainer's scan XLA:CPU's own convolution gradients
    made the wavefront network's training iteration several times its forward cost."""

    features: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        c = x.shape[-1]
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (3, 3, c, self.features), jnp.float32)
        bias = self.param("bias", nn.initializers.zeros, (self.features,), jnp.float32)
        return grid_conv(x, kernel) + bias


class ClusterQNetwork(nn.Module):
    """Per-cluster Q-values from observations of kind ``observation`` ([B, S, S] map codes,
    [B, S, S, 2] distance bytes, [B, A, F] features).

    Input layer -> ReLU -> ``layers`` x (3x3 conv on the per_side x per_side grid, LayerNorm,
    ReLU, residual) -> per-cluster Dense(1) (the advantage, with ``dueling``; the value comes
    from the grid's mean). Returns float32[B, per_side**2].
    """

    num_actions: int = 25
    width: int = 64
    layers: int = 2
    dueling: bool = True
    layer_norm: bool = True
    observation: str = "features"  # the kind it reads
    path_bound: int = 96  # the ``"distance"`` kind's scale (``EnvConfig.path_bound``)
    implementation: str = "xla"  # the grid layers' (``GridConv``)

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        per_side = int(round(self.num_actions**0.5))
        obs = observations.network_input(self.observation, obs, self.path_bound)
        b = obs.shape[0]
        if obs.ndim == 4:  # a map: [B, S, S, C] -> its clusters [B, per_side, per_side, c*c*C]
            s, ch = obs.shape[1], obs.shape[3]
            c = s // per_side
            x = obs.reshape(b, per_side, c, per_side, c, ch).transpose(0, 1, 3, 2, 4, 5)
            x = x.reshape(b, per_side, per_side, c * c * ch)
        else:  # features: [B, A, F]
            x = obs.reshape(b, per_side, per_side, obs.shape[-1])
        h = nn.relu(nn.Dense(self.width, name="embed")(x.astype(jnp.float32)))
        for i in range(self.layers):
            y = GridConv(self.width, self.implementation, name=f"grid_{i}")(h)
            if self.layer_norm:
                y = nn.LayerNorm(name=f"norm_{i}")(y)
            h = h + nn.relu(y)
        adv = nn.Dense(1, name="advantage")(h).reshape(b, self.num_actions)
        if not self.dueling:
            return adv
        pooled = nn.relu(nn.Dense(self.width, name="value_hidden")(h.mean(axis=(1, 2))))
        value = nn.Dense(1, name="value")(pooled)
        return value + adv - adv.mean(axis=-1, keepdims=True)


def wavefront(gate: jax.Array, step: jax.Array, iterations: int) -> jax.Array:
    """The value grown from the centre cell of [B, S, S] grids (S odd): float32[B, S, S].

    v starts at 1 on the centre and 0 elsewhere; each of ``iterations`` steps sets
    v(c) <- max(v(c), gate(c) * max_n step[n] * v(c + n)) over the neighbours above, below,
    left and right (``step`` float32[4] in that order; off the grid reads 0). With a 0/1 gate
    and every step w <= 1, v(c) = w^d(c) for the cells within ``iterations`` steps of the
    centre through gated cells (d the BFS path length) and 0 beyond.

    Its gradient (in ``gate`` and ``step``) is computed by a loop of our own over the steps
    backwards, from the kept values of v: the gradient of each max goes to its first largest
    argument (JAX's own splits ties, which here only happen between zeros and carry nothing).
    """
    return _wavefront(int(iterations), gate, step)


def _neighbours(v: jax.Array) -> tuple[jax.Array, ...]:
    """The values of each cell's neighbour above, below, left and right (0 off the grid)."""
    pad = jnp.pad(v, ((0, 0), (1, 1), (1, 1)))
    return pad[:, :-2, 1:-1], pad[:, 2:, 1:-1], pad[:, 1:-1, :-2], pad[:, 1:-1, 2:]


def _to_neighbours(d: tuple[jax.Array, ...]) -> jax.Array:
    """The transpose of ``_neighbours``: gradients of the four neighbour views back onto v."""
    up, down, left, right = (jnp.pad(x, ((0, 0), (1, 1), (1, 1))) for x in d)
    return up[:, 2:, 1:-1] + down[:, :-2, 1:-1] + left[:, 1:-1, 2:] + right[:, 1:-1, :-2]


def _grow(v: jax.Array, gate: jax.Array, step: jax.Array):
    """One step: (the new v, the four weighted neighbour values, their max)."""
    cands = tuple(w * n for w, n in zip(step, _neighbours(v)))
    best = jnp.maximum(jnp.maximum(cands[0], cands[1]), jnp.maximum(cands[2], cands[3]))
    return jnp.maximum(v, gate * best), cands, best


def _wavefront_forward(iterations: int, gate: jax.Array, step: jax.Array):
    b, s, _ = gate.shape
    centre = jnp.zeros((s, s), jnp.float32).at[s // 2, s // 2].set(1.0)

    def body(v, _):
        return _grow(v, gate, step)[0], v

    v, kept = jax.lax.scan(body, jnp.broadcast_to(centre, (b, s, s)), None, length=iterations)
    return v, (kept, gate, step)


def _wavefront_backward(iterations: int, saved, dv: jax.Array):
    kept, gate, step = saved

    def body(carry, v):
        dv, dgate, dstep = carry
        _, cands, best = _grow(v, gate, step)
        keep = v >= gate * best
        dcand = jnp.where(keep, 0.0, dv)
        dbest = dcand * gate
        taken = jnp.zeros(v.shape, bool)
        parts, dsteps = [], []
        for c, n in zip(cands, _neighbours(v)):
            first = (c == best) & ~taken
            taken = taken | first
            d = jnp.where(first, dbest, 0.0)
            dsteps.append(jnp.sum(d * n))
            parts.append(d)
        dv = jnp.where(keep, dv, 0.0) + _to_neighbours(tuple(w * d for w, d in zip(step, parts)))
        return (dv, dgate + dcand * best, dstep + jnp.stack(dsteps)), None

    init = (dv, jnp.zeros_like(gate), jnp.zeros_like(step))
    (_, dgate, dstep), _ = jax.lax.scan(body, init, kept, reverse=True)
    return dgate, dstep


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def _wavefront(iterations: int, gate: jax.Array, step: jax.Array) -> jax.Array:
    return _wavefront_forward(iterations, gate, step)[0]


_wavefront.defvjp(_wavefront_forward, _wavefront_backward)


class WavefrontQNetwork(nn.Module):
    """A value-iteration network on the map: Q-values from a value grown from the agent's cell.

    Observations of a map kind [B, S, S] -> float32[B, per_side**2]. Two encoders read every
    cell's 3x3 neighbourhood of the one-hot map (``hidden`` ReLU units): a gate g in (0, 1)
    (how passable the cell is) and a frontier score f. A value v starts at 1 on the agent's
    cell and 0 elsewhere, and ``iterations`` times, with the same weights every iteration,

        v(c) <- max(v(c), g(c) * max_n w_n v(c + n))      (n: the four neighbours)

    so that with a gate near 1 on FREE cells and near 0 elsewhere v is w^d, d the path length
    from the agent (the weights w_n start at 0.9). A cell's score is log v + f + b (b a learnt
    bias per window cell: the order of ties), and cluster a's Q-value is its best cell's score
    (with ``pool_temperature`` t > 0 a soft max, t logsumexp(score / t), so that every cell
    gets some gradient) times a learnt scale. With ``code_skip`` the gate's and the frontier
    score's logits also read the cell's own one-hot code linearly, the gate's weights starting
    at +``gate_prior`` on FREE and -``gate_prior`` on UNKNOWN and WALL (0 on the agent's cell),
    the frontier score's at 0: a direct path that dead ReLU units cannot close. With ``value``
    a state value V(s) (the window's mean encoding through a small MLP) is added to every
    action's, carrying the state-dependent level of the TD targets.
    Nothing but the map is read, no planner number and no distance channel: the path lengths
    are the network's to compute, ``iterations`` steps deep.
    """

    num_actions: int = 25
    iterations: int = 32  # the config's wavefront_iterations
    hidden: int = 8  # the config's wavefront_hidden
    shared_step: bool = False  # the config's wavefront_shared_step: one w for all four directions
    value: bool = False  # the config's wavefront_value: a state-value head added to every Q-value
    code_skip: bool = False  # the config's wavefront_code_skip: the heads read the cell's code too
    gate_prior: float = 0.0  # the config's wavefront_gate_prior: the code path's start on the gate
    pool_temperature: float = 0.0  # the config's wavefront_pool_temperature: 0, a cluster's best cell
    observation: str = "map"
    path_bound: int = 96

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        per_side = int(round(self.num_actions**0.5))
        x = observations.network_input(self.observation, obs, self.path_bound).astype(jnp.float32)
        b, s, _, _ = x.shape
        cell = s // per_side
        enc = lambda name: nn.relu(CellConv(self.hidden, name=name)(x))  # noqa: E731

        def head(name: str, start: jax.Array) -> jax.Array:  # a cell's number from its neighbourhood
            out = nn.Dense(1, name=name)(enc(f"{name}_cells"))
            if self.code_skip:  # and from its own code, linearly, from weights ``start`` [C]
                init = lambda *_: start[:, None]  # noqa: E731
                out = out + nn.Dense(1, use_bias=False, kernel_init=init, name=f"{name}_code")(x)
            return out[..., 0]

        prior = self.gate_prior * (2.0 * (jnp.arange(x.shape[-1]) == maps.FREE) - 1.0)
        gate = nn.sigmoid(head("gate", prior.at[maps.NUM_CHANNELS - 1].set(0.0)))
        front = head("frontier", jnp.zeros(x.shape[-1]))

        weight = self.param("step", nn.initializers.constant(0.9), () if self.shared_step else (4,))
        weight = jnp.broadcast_to(weight, (4,))
        bias = self.param("cell_bias", nn.initializers.zeros, (s, s))
        scale = self.param("scale", nn.initializers.ones, ())
        v = wavefront(gate, weight, self.iterations)
        score = jnp.log(v + 1e-12) + front + bias
        cells = score.reshape(b, per_side, cell, per_side, cell)
        t = self.pool_temperature  # > 0: a soft max, so every cell of a cluster gets some gradient
        pooled = t * jax.nn.logsumexp(cells / t, axis=(2, 4)) if t > 0 else cells.max(axis=(2, 4))
        q = scale * pooled.reshape(b, -1)
        if self.value:  # V(s): the window's mean encoding -> a small MLP, the same for every action
            window = enc("value_cells").mean(axis=(1, 2))
            q = q + nn.Dense(1, name="value")(nn.relu(nn.Dense(4 * self.hidden, name="value_hidden")(window)))
        return q.astype(jnp.float32)


def from_config(config: Any) -> nn.Module:
    """The Q-network of a run (a ``config.DQNConfig``; ``q_network``): ``"cnn"`` the paper's
    (``features``, ``strides``, ``hidden``, ``conv``), ``"cluster"`` the cluster-aligned one
    (``cluster_width``, ``cluster_layers``, ``dueling``, ``layer_norm``), ``"wavefront"`` the
    value iteration (``wavefront_iterations``, ``wavefront_hidden``, ``wavefront_shared_step``,
    ``wavefront_value``, ``wavefront_code_skip``, ``wavefront_gate_prior``,
    ``wavefront_pool_temperature``)."""
    env = config.env_config()
    reads = dict(num_actions=env.num_actions, observation=config.observation, path_bound=env.path_bound)
    if config.q_network == "wavefront":
        return WavefrontQNetwork(
            iterations=config.wavefront_iterations,
            hidden=config.wavefront_hidden,
            shared_step=config.wavefront_shared_step,
            value=config.wavefront_value,
            code_skip=config.wavefront_code_skip,
            gate_prior=config.wavefront_gate_prior,
            pool_temperature=config.wavefront_pool_temperature,
            **reads,
        )
    if config.q_network == "cluster":
        return ClusterQNetwork(
            width=config.cluster_width,
            layers=config.cluster_layers,
            dueling=config.dueling,
            layer_norm=config.layer_norm,
            **reads,
        )
    return QNetwork(
        features=config.features,
        strides=config.strides,
        hidden=config.hidden,
        implementation=config.conv,
        **reads,
    )


def init_params(config: Any, key: jax.Array) -> Any:
    """The run's network parameters at initialisation from ``key``, built on one observation of
    the environment it trains in (``ExplorationEnv.observation_space``)."""
    from mars_jax.envs.exploration import ExplorationEnv

    space = ExplorationEnv(config.env_config()).observation_space()
    return from_config(config).init(key, jnp.zeros((1, *space.shape), space.dtype))


def trained_policy(config: Any, params: Any, env: Any) -> Any:
    """The trained local planner of a run as a rollout policy (``policies.Policy``): its network,
    masked as it was trained. ``env`` must observe what the network was trained on
    (``config.observation``)."""
    from mars_jax.envs import policies

    if env.cfg.observation != config.observation:
        raise ValueError(f"the env observes {env.cfg.observation!r}, the model {config.observation!r}")
    return policies.q_argmax(from_config(config), params, env, config.action_mask)
