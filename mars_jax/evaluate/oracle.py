"""The privileged teacher: the clairvoyant one-step improvement of greedy-1.

At a decision the teacher tries every cluster action of the agent, plays greedy-1 after it on
the ground truth (the env itself: the maze is known to the simulator, not to the agent) for
``horizon`` more rounds or until the maze ends, and scores each action by the Eq. 1 reward
summed over that look-ahead. With the whole remaining episode as the horizon this is the exact
rollout improvement of greedy in this deterministic env: taking greedy's own cluster scores
exactly what greedy goes on to earn, so the teacher's pick (greedy's cluster on ties) never
earns less than greedy from the same state, and played at every decision its episode reward is
at least greedy-1's (``tests/test_teacher.py`` checks both).

Everything works on a batch of envs at once (``states`` stacked over n envs): every
(env, action) pair is one item of a single ``vmap`` of n * A, not a ``vmap`` nested in the
envs' (the searches' batching rules would be batched again as plain code). Cost: one decision
is A = 25 look-aheads of up to ``horizon`` greedy rounds, run together, so the batch waits for
its longest look-ahead.

- ``action_values(env, states, params, horizon)``: float32[n, A], each action's look-ahead reward.
- ``nearest_values(env, states, params, horizon, m)``: the same for the ``m`` nearest frontier
  clusters only (``nearest_frontier``), ``-inf`` elsewhere: about A / m times cheaper, and the
  clusters the teacher picks lie among them in nearly every state (``experiments/teacher_probe.py``).
- ``choose(plans, values)``: the teacher's action (greedy's cluster on ties, ``GREEDY`` at a dead end).
- ``oracle(env, params, horizon)``: a batched policy for ``rollout.rollout`` (``oracle-1`` in eval.py).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mars_jax.envs import rollout
from mars_jax.envs.base import GREEDY
from mars_jax.envs.policies import masked_argmax
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvParams, EnvState, LocalPlan

FULL = 1 << 30  # a horizon past any round limit: look ahead to the end of the maze


def _repeat(tree, times: int):
    return jax.tree_util.tree_map(lambda x: jnp.repeat(x, times, axis=0), tree)


def greedy_return(env: SwarmEnv, states: EnvState, params: EnvParams, horizon: int, done: jax.Array):
    """float32[n]: the Eq. 1 reward greedy-k earns from ``states`` (stacked over n envs) in at
    most ``horizon`` rounds, none where ``done`` (bool[n]) or once a maze ends."""
    return greedy_finish(env, states, params, horizon, done)[1]


def greedy_finish(env: SwarmEnv, states: EnvState, params: EnvParams, horizon: int, done: jax.Array):
    """(states, reward float32[n]): ``states`` (stacked over n envs) after greedy-k's next
    ``horizon`` rounds or the end of each maze (untouched where ``done``, bool[n]), and the
    swarm's Eq. 1 reward over them."""
    k = env.cfg.num_agents
    greedy = jnp.full((k,), GREEDY, jnp.int32)

    def one_round(s):
        s, r, term, trunc = env.play_round(s.replace(plan=None), greedy, params)
        return s, r.sum(), term | trunc

    def cond(carry):
        _, _, finished, t = carry
        return ~jnp.all(finished) & (t < horizon)

    def body(carry):
        s, total, finished, t = carry
        new, r, ended = jax.vmap(one_round)(s)
        s = rollout.unless_done(finished, new, s)
        return s, total + jnp.where(finished, 0.0, r), finished | ended, t + 1

    init = (states.replace(plan=None), jnp.zeros(done.shape, jnp.float32), done, jnp.int32(0))
    final, total, _, _ = jax.lax.while_loop(cond, body, init)
    return final, total


def action_values(env: SwarmEnv, states: EnvState, params: EnvParams, horizon: int = FULL) -> jax.Array:
    """float32[n, A]: for each env of ``states`` (one agent, stacked over n envs) and each
    cluster action, the reward of the round that takes it plus greedy-1's over the next
    ``horizon`` rounds (to the end of the maze with ``FULL``). An infeasible or looping action
    plays Algorithm 1's fallback (the greedy goal), as it would in the env."""
    if env.cfg.num_agents != 1:
        raise ValueError(f"the teacher scores one agent's actions; the env has {env.cfg.num_agents}")
    n, a = states.round.shape[0], env.cfg.num_actions
    planned = states if states.plan is not None else jax.vmap(env.with_plans)(states)
    pairs = _repeat(planned, a)
    actions = jnp.tile(jnp.arange(a, dtype=jnp.int32), n)

    def first(s, action):
        s, r, term, trunc = env.play_round(s, action[None], params)
        return s, r.sum(), term | trunc

    after, reward, ended = jax.vmap(first)(pairs, actions)
    later = greedy_return(env, after, params, horizon, ended) if horizon > 0 else 0.0
    return (reward + later).reshape(n, a)


def nearest_frontier(plans: LocalPlan, m: int) -> jax.Array:
    """int32[n, m]: each env's ``m`` frontier clusters of the shortest paths to their goals
    (plans with leaves [n, ...]), nearest first, ties by index; past the env's frontier clusters
    the row repeats greedy's (so every slot is a valid action)."""
    dist = jnp.where(plans.frontier, plans.goal_dist, jnp.iinfo(jnp.int32).max)
    order = jnp.argsort(dist, axis=1, stable=True)[:, :m].astype(jnp.int32)
    valid = jnp.take_along_axis(plans.frontier, order, axis=1)
    return jnp.where(valid, order, plans.greedy_action[:, None])


def nearest_values(
    env: SwarmEnv, states: EnvState, params: EnvParams, horizon: int = FULL, m: int = 6
) -> jax.Array:
    """float32[n, A]: ``action_values`` for each env's ``m`` nearest frontier clusters
    (``nearest_frontier``), ``-inf`` for every other action: n * m look-aheads instead of n * A.
    A dead end's row is all ``-inf`` (``choose`` gives ``GREEDY`` there)."""
    if env.cfg.num_agents != 1:
        raise ValueError(f"the teacher scores one agent's actions; the env has {env.cfg.num_agents}")
    n, a = states.round.shape[0], env.cfg.num_actions
    planned = states if states.plan is not None else jax.vmap(env.with_plans)(states)
    plans = jax.tree_util.tree_map(lambda x: x[:, 0], planned.plan)
    order = nearest_frontier(plans, m)

    def first(s, action):
        s, r, term, trunc = env.play_round(s, action[None], params)
        return s, r.sum(), term | trunc

    after, reward, ended = jax.vmap(first)(_repeat(planned, m), order.reshape(-1))
    later = greedy_return(env, after, params, horizon, ended) if horizon > 0 else 0.0
    values = (reward + later).reshape(n, m)
    values = jnp.where(jnp.take_along_axis(plans.frontier, order, axis=1), values, -jnp.inf)
    # Repeated slots (greedy's cluster standing in) write the same value twice: no conflict.
    return jnp.full((n, a), -jnp.inf).at[jnp.arange(n)[:, None], order].max(values)


def choose(plans: LocalPlan, values: jax.Array) -> jax.Array:
    """int32[n]: the teacher's action from each env's plan (one agent: leaves [n, ...]) and
    ``values`` [n, A]: the best frontier cluster, greedy's cluster where it ties the best, and
    ``GREEDY`` at a dead end (no frontier: the global planner moves the agent)."""
    best = masked_argmax(values, plans.frontier, GREEDY)
    mine = plans.greedy_action
    ties = jnp.take_along_axis(values, mine[:, None], axis=1)[:, 0] >= jnp.max(
        jnp.where(plans.frontier, values, -jnp.inf), axis=1
    )
    return jnp.where(plans.dead_end, GREEDY, jnp.where(ties, mine, best)).astype(jnp.int32)


def oracle(env: SwarmEnv, params: EnvParams, horizon: int = FULL, m: int | None = None):
    """The teacher as a batched policy for ``rollout.rollout``: ``policy(obs [n, 1, ...],
    states [n]) -> int32[n, 1]``, the states carrying their round's plans. With ``m``, it scores
    only the ``m`` nearest frontier clusters (``nearest_values``: about A / m times cheaper)."""

    def policy(obs: jax.Array, states: EnvState) -> jax.Array:
        if m is None:
            values = action_values(env, states, params, horizon)
        else:
            values = nearest_values(env, states, params, horizon, m)
        plans = jax.tree_util.tree_map(lambda x: x[:, 0], states.plan)
        return choose(plans, values)[:, None]

    policy.batched = True  # called on the whole batch (``rollout``), not per env
    return policy


# The swarm teacher (the swarm probes' label): the clairvoyant one-agent-at-a-time improvement of greedy-k.

OBJECTIVES = ("steps", "makespan", "both")


def swarm_cost(steps: jax.Array, objective: str) -> jax.Array:
    """float32[n]: the cost of finished swarms of per-agent steps ``steps`` int32[n, k]: the
    total steps, the makespan (the most steps an agent walked), or ``both`` (the mean steps per
    agent plus the makespan: either one halved halves the other's weight in the sum)."""
    total = steps.sum(-1).astype(jnp.float32)
    makespan = steps.max(-1).astype(jnp.float32)
    if objective == "steps":
        return total
    if objective == "makespan":
        return makespan
    if objective == "both":
        return total / steps.shape[-1] + makespan
    raise ValueError(f"objective must be one of {', '.join(OBJECTIVES)}, got {objective!r}")


def swarm_candidates(plans: LocalPlan, m: int) -> jax.Array:
    """int32[n, 1 + m]: an agent's options (plans with leaves [n, ...]): ``GREEDY`` first (the
    base policy's own choice, so that ties keep it), then its ``m`` nearest frontier clusters."""
    greedy = jnp.full(plans.goal_dist.shape[:1] + (1,), GREEDY, jnp.int32)
    return jnp.concatenate([greedy, nearest_frontier(plans, m)], axis=1)


def swarm_choice(
    env: SwarmEnv,
    states: EnvState,
    params: EnvParams,
    m: int = 4,
    objective: str = "both",
    horizon: int = FULL,
) -> jax.Array:
    """int32[n, k]: the swarm teacher's joint action for ``states`` (k agents, stacked over n
    envs, carrying their round's plans).

    One agent at a time (agent 0 first): each of its options (``swarm_candidates``) is played
    in this round with the agents before it on their chosen actions and those after it on
    ``GREEDY``, then greedy-k finishes the maze on the ground truth (``horizon`` rounds, to the
    end with ``FULL``); the option of the least ``swarm_cost`` is kept (greedy's on ties). So
    every agent's pick never costs more than greedy's in the finished maze given the picks
    before it, and the joint action never more than greedy-k's (the multi-agent rollout of
    Bertsekas, 2020). Cost: k * (1 + m) look-aheads per env and round."""
    swarm_cost(jnp.zeros((1, 1), jnp.int32), objective)  # the objective's check, at trace time
    n, k = states.round.shape[0], env.cfg.num_agents
    c = 1 + m

    def first(s, joint):
        s, _, term, trunc = env.play_round(s, joint, params)
        return s, term | trunc

    def pick(j, actions):
        plans = jax.tree_util.tree_map(lambda x: x[:, j], states.plan)
        options = swarm_candidates(plans, m)  # [n, c]
        joint = jnp.repeat(actions, c, axis=0).at[:, j].set(options.reshape(-1))
        after, ended = jax.vmap(first)(_repeat(states, c), joint)
        final, _ = greedy_finish(env, after, params, horizon, ended)
        cost = swarm_cost(final.metrics.steps, objective).reshape(n, c)
        best = jnp.argmin(cost, axis=1)  # the first of the least: GREEDY on ties
        return actions.at[:, j].set(jnp.take_along_axis(options, best[:, None], axis=1)[:, 0])

    return jax.lax.fori_loop(0, k, pick, jnp.full((n, k), GREEDY, jnp.int32))


def swarm_oracle(env: SwarmEnv, params: EnvParams, m: int = 4, objective: str = "both", horizon: int = FULL):
    """``swarm_choice`` as a batched policy for ``rollout.rollout`` (``policy(obs [n, k, ...],
    states [n]) -> int32[n, k]``)."""

    def policy(obs: jax.Array, states: EnvState) -> jax.Array:
        return swarm_choice(env, states, params, m, objective, horizon)

    policy.batched = True
    return policy
