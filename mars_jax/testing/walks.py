"""Walks through the training MDP that visit states from the first scan to a well-explored map
(``frontier_walks``), for tests and probes that need many realistic states."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from mars_jax.envs.exploration import ExplorationEnv
from mars_jax.envs.types import EnvParams, EnvState


def frontier_walks(
    env: ExplorationEnv,
    params: EnvParams,
    key: jax.Array,
    num_envs: int,
    steps: int,
    record: Callable[[EnvState], Any],
    random_share: float = 1.0,
) -> Any:
    """``steps`` decisions in each of ``num_envs`` freshly reset envs of the training MDP: with
    probability ``random_share`` a uniformly random frontier cluster (any cluster at a dead
    end), else the greedy local planner's cluster.

    Returns ``record(states)`` of every decision's batch of states (leading axis ``num_envs``)
    before its step, stacked on a leading axis ``steps``. Pure; ``jax.jit`` it.
    """
    k_reset, k_run = jax.random.split(key)
    _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, num_envs), params)

    def body(state: EnvState, k: jax.Array):
        k_pick, k_share, k_step = jax.random.split(k, 3)
        plan = jax.tree_util.tree_map(lambda x: x[:, 0], state.plan)
        logits = jnp.where(plan.frontier | ~plan.frontier.any(-1, keepdims=True), 0.0, -jnp.inf)
        pick = jax.random.categorical(k_pick, logits)
        action = jnp.where(jax.random.uniform(k_share, (num_envs,)) < random_share, pick, plan.greedy_action)
        out = record(state)
        _, state, *_ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k_step, num_envs), state, action.astype(jnp.int32), params
        )
        return state, out

    return jax.lax.scan(body, state, jax.random.split(k_run, steps))[1]
