"""The swarm's training MDP: k agents in ``SwarmEnv`` (Algorithm 1), and every agent's
decision one transition of the shared local planner.

One ``step`` is one round: the k actions are chosen from the observations at the round's start
(as ``eval.py`` plays MARS-k), the agents move in turn, and each agent's transition is

    (its observation at the round's start, its action, its reward, its observation at the next
    round's start)

with the reward its move's Eq. 1 in the env's readings. In the default reading that is the new
squares to the swarm map U minus its own steps, so walking where a teammate has already looked
pays less, and the k rewards of a round sum to the swarm's reward for it
(``Metrics.reward``). s' is taken before any new maze (the maze ended: ``terminated``; the round
limit: ``truncated``); the state then carries the next round's plans (``SwarmEnv.with_plans``),
so the observation, the masks and the round share them.

An agent at a dead end has no choice: the greedy global planner moves it. Its transition is a
state of one action, the agent's own cluster (``decision_mask``; the trainer acts it), so that
the value of the move that led there flows on through the planner's walk.
"""

from __future__ import annotations

from collections.abc import Callable

import chex
import jax
import jax.numpy as jnp
from flax import struct

from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvParams, EnvState, LocalPlan, Metrics
from mars_jax.world import batching

# The demonstrator of a transition: (observations [k, ...], state carrying its plans) -> int32[k]
# the cluster it picks for each agent (-1 where it has none: a dead end).
Expert = Callable[[jax.Array, EnvState], jax.Array]


@struct.dataclass
class Round:
    """What a round says of each agent's transition (leading axis k; one env)."""

    reward: chex.Array  # float32[k] each agent's Eq. 1 for its move (0 once the maze is explored)
    terminated: chex.Array  # bool: the maze reached the coverage
    truncated: chex.Array  # bool: the round limit
    final_observation: chex.Array  # [k, ...] s': each agent's observation at the next round's start
    final_mask: chex.Array  # bool[k, A] its ``decision_mask`` there
    final_expert: chex.Array  # int32[k] the demonstrator's cluster there (-1 none)
    coverage: chex.Array  # float32 of the maze played
    metrics: Metrics  # the maze's counters after the round (before any new maze)


def decision_mask(plan: LocalPlan, own: int) -> jax.Array:
    """bool[..., A]: the clusters an agent may pick: its frontier clusters, or at a dead end (none)
    its own cluster ``own`` only (``EnvConfig.own_cluster``)."""
    a = plan.frontier.shape[-1]
    return plan.frontier | (plan.dead_end[..., None] & (jnp.arange(a) == own))


def reset(env: SwarmEnv, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
    """(observations [k, ...], a new maze carrying the first round's plans)."""
    state = env.with_plans(env.new_maze(key, params))
    return env.observe(state), state


def step(
    env: SwarmEnv, state: EnvState, actions: jax.Array, params: EnvParams, expert: Expert
) -> tuple[jax.Array, EnvState, Round]:
    """One round from ``state`` (carrying its plans: ``reset`` or a previous ``step``) with
    ``actions`` int32[k]: (the next observations, the next state carrying its plans, the
    ``Round``). Where the maze ended a new one follows (with its plans and observations: only
    those envs of a batch draw and plan one, ``batching.where_needed``)."""
    own = env.cfg.own_cluster
    after, reward, terminated, truncated = env.play_round(state, actions, params)
    done = terminated | truncated
    nxt = env.with_plans(after)
    final_obs = env.observe(nxt)
    record = Round(
        reward=reward,
        terminated=terminated,
        truncated=truncated,
        final_observation=final_obs,
        final_mask=decision_mask(nxt.plan, own),
        final_expert=expert(final_obs, nxt),
        coverage=env.coverage(after),
        metrics=after.metrics,
    )
    fresh = lambda key, p: env.with_plans(SwarmEnv.new_maze(env, key, p))  # noqa: E731
    state = batching.where_needed(fresh, done, nxt, nxt.key, params)
    obs = batching.where_needed(env.observe, done, final_obs, state)
    return obs, state, record
