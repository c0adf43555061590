"""Policies for ``rollout.rollout`` (``policy(obs [k, *observation_shape], state) -> int32[k]``) and the
train-mode checks of a trained network.

- ``greedy_policy``: the greedy local planner, every agent (``rollout``'s default).
- ``q_argmax(network, params, env, masked)``: the trained local planner (argmax of the
  Q-values, among the frontier clusters when ``masked``); with ``SwarmEnv`` the fallbacks of
  Algorithm 1 apply (rl-1, MARS-k). ``trained(config, params, env)`` builds it from a run's
  ``DQNConfig``.
- ``coordinated(env, weight, radius)``: coord-greedy-k, the nearest frontier cluster with a
  utility discount near the teammates the agent knows of (Burgard et al. 2005's idea).
- Baselines: ``own_cluster(env)`` (always the agent's own cluster, 12 of the 5x5 grid),
  ``random_feasible(env)`` (a uniform choice among each agent's feasible clusters).

``masked_argmax`` is the one argmax among allowed actions that acting, the Double DQN target
and these policies share. A policy that reads neither its observations nor the state's plans
says so with ``policy.uses_plans = False`` (greedy, own cluster): ``rollout`` then lets each
of k > 1 agents plan in its own turn.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from mars_jax.envs import teammates
from mars_jax.envs.base import GREEDY
from mars_jax.envs.exploration import ExplorationEnv
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvParams, EnvState

Policy = Callable[[jax.Array, EnvState], jax.Array]

__all__ = [
    "Policy",
    "greedy_policy",
    "coordinated",
    "masked_argmax",
    "own_cluster",
    "q_argmax",
    "random_feasible",
    "train_mode_infeasible_rate",
]


def masked_argmax(q: jax.Array, mask: jax.Array | None, empty: int | None = None) -> jax.Array:
    """int32[...]: the argmax of ``q`` [..., A] over the actions where ``mask`` (bool[..., A])
    holds, the first of ties. Where the mask is empty: ``empty`` (an action, or ``GREEDY``), or
    with ``empty=None`` the argmax over every action; with ``mask=None`` every action counts."""
    if mask is None:
        return jnp.argmax(q, axis=-1).astype(jnp.int32)
    best = jnp.argmax(jnp.where(mask, q, -jnp.inf), axis=-1)
    fallback = jnp.argmax(q, axis=-1) if empty is None else empty
    return jnp.where(mask.any(-1), best, fallback).astype(jnp.int32)


def greedy_policy(obs: jax.Array, state: EnvState) -> jax.Array:
    """The greedy local planner for every agent."""
    return jnp.full(state.agents.pos.shape[0], GREEDY, jnp.int32)


greedy_policy.uses_plans = False  # reads no observation or mask (``rollout`` plans in each turn)


def q_argmax(network: nn.Module, params: Any, env: SwarmEnv | None = None, masked: bool = False) -> Policy:
    """Each agent takes the cluster of highest Q-value; with ``masked``, among the clusters
    whose goal is a frontier cell (``env.frontier_mask``; ``GREEDY`` where there is none: a
    dead end, which the global planner handles)."""

    def policy(obs: jax.Array, state: EnvState) -> jax.Array:
        q = network.apply(params, obs)
        return masked_argmax(q, env.frontier_mask(state) if masked else None, GREEDY)

    return policy


# coord-greedy-k's repulsion, tuned on training mazes (experiments/coordination.py, docs/evaluation.md)
COORD_WEIGHT = 1.0  # steps per cell
COORD_RADIUS = 10.0  # cells


def coordinated(env: SwarmEnv, weight: float = COORD_WEIGHT, radius: float = COORD_RADIUS) -> Policy:
    """coord-greedy-k: each agent takes the frontier cluster of least ``goal_dist + weight *
    repulsion``, the repulsion from the teammates in its table (``AgentState.mates``, what
    ``EnvConfig.sharing`` told it; ``teammates.repulsion``); ``GREEDY`` at a dead end. With no teammate
    known (the default sharing, or one agent) it is the nearest frontier cluster."""

    def policy(obs: jax.Array, state: EnvState) -> jax.Array:
        plan = state.plan if state.plan is not None else env.local_plans(state)
        agents = state.agents
        k = agents.pos.shape[0]
        known = (agents.mates_turn >= 0) & ~jnp.eye(k, dtype=bool)  # [k, k]: teammates told of
        push = jax.vmap(teammates.repulsion, in_axes=(0, 0, 0, None))(plan.goal, agents.mates, known, radius)
        score = jnp.where(plan.frontier, plan.goal_dist.astype(jnp.float32) + weight * push, jnp.inf)
        return masked_argmax(-score, plan.frontier, GREEDY)

    return policy


def own_cluster(env: SwarmEnv) -> Policy:
    """Always the agent's own cluster (``EnvConfig.own_cluster``: a constant baseline)."""
    own = env.cfg.own_cluster

    def policy(obs: jax.Array, state: EnvState) -> jax.Array:
        return jnp.full(state.agents.pos.shape[0], own, jnp.int32)

    policy.uses_plans = False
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
    masked: bool = False,
) -> jax.Array:
    """float32: the fraction of the network's argmax actions (among the frontier clusters when
    ``masked``) that are infeasible when it acts alone in the training MDP (no fallbacks) for
    ``num_steps`` steps in ``num_envs`` fresh mazes."""
    k_reset, k_steps = jax.random.split(key)
    obs, states = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, num_envs), params)

    def body(carry, k):
        obs, states = carry
        q = network.apply(net_params, obs)
        action = masked_argmax(q, states.plan.frontier[:, 0] if masked else None)
        obs, states, _, _, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k, num_envs), states, action, params
        )
        return (obs, states), 1.0 - info.feasible.astype(jnp.float32).mean()

    _, rates = jax.lax.scan(body, (obs, states), jax.random.split(k_steps, num_steps))
    return rates.mean()
