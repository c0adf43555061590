"""Whole episodes in one ``jit``: greedy-1 / greedy-k (or any policy) on a batch of mazes."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from mars_jax.envs import swarm_metrics
from mars_jax.envs.policies import greedy_policy
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvParams, EnvState


def episode_metrics(state: EnvState, terminated: jax.Array) -> dict[str, jax.Array]:
    """Per-episode numbers of a finished maze (swarm totals; makespan = most steps walked;
    ``overlap`` and ``coverage_makespan`` int32[swarm_metrics.STEPS]: ``mars_jax.envs.swarm_metrics``)."""
    m = state.metrics
    known = jnp.sum(state.swarm_map != 0)
    return {
        "reward": m.reward.sum(),
        "steps": m.steps.sum(),
        "makespan": m.steps.max(),
        "decisions": m.decisions.sum(),
        "global_calls": m.global_calls.sum(),
        "fallbacks": m.fallbacks.sum(),
        "infeasible": m.infeasible.sum(),
        "new_squares": m.new_squares.sum(),  # cells new to the swarm map, summed over moves
        "new_own": m.new_own.sum(),  # cells new to the mover's own map, summed over moves
        "rounds": state.round,
        "known_cells": known,
        "overlap": swarm_metrics.overlap(m.first_scan, m.new_own, known),
        "coverage_makespan": m.coverage_makespan,
        "coverage": state.free_known / jnp.maximum(state.free_total, 1),  # tracked by the env
        "terminated": terminated,
    }


def unless_done(done: jax.Array, new: Any, old: Any) -> Any:
    """``new`` (a pytree stacked over n envs) except where ``done`` (bool[n]): there ``old``."""
    keep = lambda a, b: jnp.where(done.reshape(-1, *(1,) * (a.ndim - 1)), b, a)  # noqa: E731
    return jax.tree_util.tree_map(keep, new, old)


def rollout(
    env: SwarmEnv,
    states: EnvState,
    params: EnvParams,
    policy: Callable[[jax.Array, EnvState], jax.Array] = greedy_policy,
) -> dict[str, jax.Array]:
    """Play a batch of mazes (``states`` stacked over envs) to the coverage threshold or the
    round limit with ``lax.while_loop``; returns per-episode metrics (arrays over envs).

    ``policy(obs [k, *observation_shape], state) -> actions int32[k]`` runs per env; the default is
    the greedy local planner (greedy-1 or greedy-k, by ``env.cfg.num_agents``). A policy with
    ``policy.batched = True`` is called once on the whole batch (obs [n, k, ...], states [n])
    and returns int32[n, k] (``teacher.oracle``).
    """

    # One plan per agent: the observation, the masks and the turn. A policy that reads neither
    # (``uses_plans`` False: greedy-k) lets each of k > 1 agents plan in its turn instead (the
    # round-start plans would be planned again wherever a rendez-vous came first).
    share = env.cfg.num_agents == 1 or getattr(policy, "uses_plans", True)
    batched = getattr(policy, "batched", False)  # called on the whole batch (``teacher.oracle``)

    def plan(state):
        return env.with_plans(state) if share else state

    def act(planned):
        return policy(env.observe(planned), planned)

    def play(planned, actions):
        state, _, terminated, truncated = env.play_round(planned, actions, params)
        return state, terminated, truncated

    def cond(carry):
        _, done, _ = carry
        return ~jnp.all(done)

    def body(carry):
        states, done, terminated = carry
        planned = jax.vmap(plan)(states)
        actions = policy(jax.vmap(env.observe)(planned), planned) if batched else jax.vmap(act)(planned)
        new, term, trunc = jax.vmap(play)(planned, actions)
        states = unless_done(done, new, states)
        return states, done | term | trunc, terminated | (term & ~done)

    n = states.round.shape[0]
    init = (states, jnp.zeros(n, bool), jnp.zeros(n, bool))
    states, _, terminated = jax.lax.while_loop(cond, body, init)
    return jax.vmap(episode_metrics)(states, terminated)


def new_mazes(
    env: SwarmEnv, key: jax.Array, num_envs: int, params: EnvParams, share: slice = slice(None)
) -> EnvState:
    """A batch of fresh mazes and starts (no auto-reset), for ``rollout``: maze i from the i-th
    of ``num_envs`` keys split from ``key``. ``share`` keeps some of them (a process's share of
    a multi-process evaluation: the same mazes the whole batch has there)."""
    return _new_maze_batch(env)(jax.random.split(key, num_envs)[share], params)


@functools.lru_cache(maxsize=64)
def _new_maze_batch(env: SwarmEnv):
    """``env.new_maze`` over a batch of keys, compiled once per env: run op by op, a batch of
    new mazes costs about 5x the compile of the whole (11 s against 2.3 s at 4 x 21x21)."""
    return jax.jit(jax.vmap(env.new_maze, in_axes=(0, None)))
