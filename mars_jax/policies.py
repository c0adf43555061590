"""Policies for ``rollout.rollout`` (``policy(obs [k, 45, 45, C], state) -> int32[k]``) and the
train-mode checks of a trained network.

- ``greedy`` (in ``rollout``): the greedy local planner, every agent.
- ``q_argmax(network, params)``: the trained local planner (argmax of the Q-values); with
  ``SwarmEnv`` the fallbacks of Algorithm 1 apply (rl-1, MARS-k).
- ``random_feasible(env)``: a uniform choice among each agent's feasible clusters (a baseline).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from mars_jax.env import GREEDY, ExplorationEnv, SwarmEnv
from mars_jax.rollout import greedy_policy
from mars_jax.types import EnvParams, EnvState

Policy = Callable[[jax.Array, EnvState], jax.Array]

__all__ = ["Policy", "greedy_policy", "q_argmax", "random_feasible", "train_mode_infeasible_rate"]


def q_argmax(network: nn.Module, params: Any) -> Policy:
    """Each agent takes the cluster of highest Q-value."""

    def policy(obs: jax.Array, state: EnvState) -> jax.Array:
        return jnp.argmax(network.apply(params, obs), axis=-1).astype(jnp.int32)

    return policy


def random_feasible(env: SwarmEnv) -> Policy:
    """Each agent picks uniformly among its feasible clusters (``GREEDY`` when none is).

    The key is ``fold_in(state.key, round)``: a fresh stream every round, reproducible per maze.
    """

    def policy(obs: jax.Array, state: EnvState) -> jax.Array:
        mask = env.action_mask(state)  # bool[k, A]
        key = jax.random.fold_in(jax.random.fold_in(state.key, 0x5EED), state.round)
        keys = jax.random.split(key, mask.shape[0])
        logits = jnp.where(mask, 0.0, -jnp.inf)
        choice = jax.vmap(jax.random.categorical)(keys, logits).astype(jnp.int32)
        return jnp.where(mask.any(axis=-1), choice, GREEDY)

    return policy


def train_mode_infeasible_rate(
    env: ExplorationEnv,
    params: EnvParams,
    network: nn.Module,
    net_params: Any,
    key: jax.Array,
    num_envs: int,
    num_steps: int,
) -> jax.Array:
    """float32: the fraction of the network's argmax actions that are infeasible when it acts
    alone in the training MDP (no fallbacks) for ``num_steps`` steps in ``num_envs`` fresh mazes."""
    k_reset, k_steps = jax.random.split(key)
    obs, states = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, num_envs), params)

    def body(carry, k):
        obs, states = carry
        action = jnp.argmax(network.apply(net_params, obs), axis=-1)
        obs, states, _, _, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k, num_envs), states, action, params
        )
        return (obs, states), 1.0 - info["feasible"].astype(jnp.float32).mean()

    _, rates = jax.lax.scan(body, (obs, states), jax.random.split(k_steps, num_steps))
    return rates.mean()
