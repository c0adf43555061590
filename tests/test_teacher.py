"""The privileged teacher: greedy's own cluster scores exactly what greedy goes on to earn, the
clairvoyant one-step improvement never earns less than greedy-1, and the choice's ties and
dead ends by hand."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mars_jax.envs import rollout
from mars_jax.envs.base import GREEDY
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import LocalPlan
from mars_jax.evaluate import oracle

# The clairvoyant teacher plays whole mazes per candidate: every test here is slow tier.
pytestmark = pytest.mark.slow

SIZE, MAZES = 15, 6


@pytest.fixture(scope="module")
def world():
    env = SwarmEnv(size=SIZE, num_agents=1)
    params = env.default_params.replace(max_rounds=200)
    states = rollout.new_mazes(env, jax.random.key(29), MAZES, params)
    greedy = jax.jit(lambda s: rollout.rollout(env, s, params))  # one compilation for both tests
    return env, params, states, greedy


def _greedy_rounds(env, states, params, rounds):
    step = jax.jit(jax.vmap(lambda s: env.play_round(s, jnp.full(1, GREEDY, jnp.int32), params)[0]))
    for _ in range(rounds):
        states = step(states)
    return states


@pytest.fixture(scope="module")
def decision(world):
    """A few rounds in (maps partly known): the states, planned, and the full teacher's values."""
    env, params, states, _ = world
    states = _greedy_rounds(env, states, params, 3)
    planned = jax.vmap(env.with_plans)(states)
    values = np.asarray(jax.jit(lambda s: oracle.action_values(env, s, params))(planned))
    return states, planned, values


def test_greedy_cluster_scores_what_greedy_earns(world, decision):
    """Taking greedy's cluster as the action and playing greedy after it is greedy: its value is
    the reward greedy-1 earns from the state to the end of the maze, exactly (integer rewards)."""
    env, params, _, greedy_rollout = world
    states, planned, values = decision
    assert values.shape == (MAZES, env.cfg.num_actions)
    before = np.asarray(states.metrics.reward.sum(axis=1))
    after = np.asarray(greedy_rollout(states)["reward"])
    mine = np.asarray(planned.plan.greedy_action[:, 0])
    np.testing.assert_array_equal(values[np.arange(MAZES), mine], after - before)
    frontier = np.asarray(planned.plan.frontier[:, 0])
    assert frontier.any(axis=1).all()  # no maze at a dead end yet: every row is a choice
    spread = np.where(frontier, values, np.nan)
    assert (np.nanmax(spread, axis=1) > np.nanmin(spread, axis=1)).any()  # the choice matters


def test_oracle_never_earns_less_than_greedy(world):
    """The rollout improvement of a deterministic env: played at every decision, the one-step
    improvement of greedy-1 with exact look-aheads earns at least greedy-1's reward, maze by maze."""
    env, params, states, greedy_rollout = world
    greedy = greedy_rollout(states)
    taught = jax.jit(lambda s: rollout.rollout(env, s, params, oracle.oracle(env, params)))(states)
    assert np.all(np.asarray(greedy["terminated"])) and np.all(np.asarray(taught["terminated"]))
    g, o = np.asarray(greedy["reward"]), np.asarray(taught["reward"])
    assert np.all(o >= g), (o, g)
    assert o.sum() > g.sum()  # and it finds better choices on these mazes


def test_nearest_values_are_the_full_values_of_the_nearest_clusters(world, decision):
    """The cheaper teacher scores exactly what the full one scores on its m nearest frontier
    clusters (the same look-aheads) and nothing elsewhere; greedy's cluster is among them."""
    env, params, _, _ = world
    _, planned, full = decision
    m = 3
    near = np.asarray(jax.jit(lambda s: oracle.nearest_values(env, s, params, m=m))(planned))
    plans = jax.tree_util.tree_map(lambda x: x[:, 0], planned.plan)
    order = np.asarray(oracle.nearest_frontier(plans, m))
    frontier, dist = np.asarray(plans.frontier), np.asarray(plans.goal_dist)
    for i in range(MAZES):
        chosen = set(order[i].tolist())
        assert chosen <= set(np.flatnonzero(frontier[i]).tolist())
        assert int(plans.greedy_action[i]) in chosen
        assert len(chosen) == min(m, frontier[i].sum())
        # no frontier cluster left out is nearer than one taken
        left = [a for a in np.flatnonzero(frontier[i]) if a not in chosen]
        assert all(dist[i, a] >= max(dist[i, b] for b in chosen) for a in left)
        for a in range(env.cfg.num_actions):
            assert near[i, a] == (full[i, a] if a in chosen else -np.inf)


def test_nearest_frontier_by_hand():
    """Nearest first, ties by index, and greedy's cluster fills the slots past the frontier."""
    frontier = np.zeros((2, 25), bool)
    frontier[0, [3, 7, 12, 20]] = True
    frontier[1, [5]] = True
    dist = np.full((2, 25), -1, np.int32)
    dist[0, [3, 7, 12, 20]] = [9, 4, 4, 2]
    dist[1, 5] = 6
    plans = _plans(frontier, [20, 5], [False, False])._replace(goal_dist=jnp.asarray(dist))
    np.testing.assert_array_equal(oracle.nearest_frontier(plans, 3), [[20, 7, 12], [5, 5, 5]])


def _plans(frontier, greedy_action, dead_end) -> LocalPlan:
    n, a = np.shape(frontier)
    zeros = jnp.zeros((n, a), jnp.int32)
    return LocalPlan(
        feasible=jnp.asarray(frontier),
        frontier=jnp.asarray(frontier),
        goal=jnp.zeros((n, a, 2), jnp.int32),
        goal_dist=zeros,
        dead_end=jnp.asarray(dead_end),
        greedy_goal=jnp.zeros((n, 2), jnp.int32),
        greedy_action=jnp.asarray(greedy_action, jnp.int32),
        field=jnp.zeros((n, 1, 1), jnp.int16),
        origin=jnp.zeros((n, 2), jnp.int32),
    )


def test_choose_takes_the_best_frontier_cluster_and_greedy_on_ties():
    frontier = np.zeros((4, 5), bool)
    frontier[:, [1, 3, 4]] = True
    values = jnp.asarray(
        [
            [9.0, 5.0, 0.0, 7.0, 6.0],  # best frontier 3 (9 is not a frontier cluster)
            [0.0, 7.0, 0.0, 7.0, 2.0],  # 1 and 3 tie; greedy's is 3
            [0.0, 4.0, 0.0, 4.0, 1.0],  # 1 and 3 tie; greedy's is 4: the first best
            [0.0, 4.0, 0.0, 8.0, 1.0],  # a dead end
        ]
    )
    plans = _plans(frontier, [1, 3, 4, 1], [False, False, False, True])
    np.testing.assert_array_equal(np.asarray(oracle.choose(plans, values)), [3, 3, 1, GREEDY])


def test_swarm_cost_by_hand():
    steps = jnp.array([[3, 9, 6], [4, 4, 4]], jnp.int32)
    np.testing.assert_array_equal(oracle.swarm_cost(steps, "steps"), [18.0, 12.0])
    np.testing.assert_array_equal(oracle.swarm_cost(steps, "makespan"), [9.0, 4.0])
    np.testing.assert_array_equal(oracle.swarm_cost(steps, "both"), [15.0, 8.0])  # 18 / 3 + 9, 12 / 3 + 4
    with pytest.raises(ValueError, match="objective must be one of"):
        oracle.swarm_cost(steps, "reward")


def test_swarm_candidates_put_greedy_first():
    plans = LocalPlan(*[None] * len(LocalPlan._fields))._replace(
        frontier=jnp.array([[True, False, True, True]]),
        goal_dist=jnp.array([[5, 1, 2, 9]], jnp.int32),
        greedy_action=jnp.array([2], jnp.int32),
    )
    np.testing.assert_array_equal(oracle.swarm_candidates(plans, 2), [[GREEDY, 2, 0]])


def test_swarm_oracle_never_walks_more_than_greedy_k():
    """The one-agent-at-a-time rollout of greedy-k on the truth (objective: total steps) ends
    every maze in at most greedy-k's total steps (Bertsekas's cost improvement, deterministic
    env), and in fewer on some."""
    env = SwarmEnv(size=SIZE, num_agents=2)
    params = env.default_params.replace(max_rounds=200)
    states = rollout.new_mazes(env, jax.random.key(31), 3, params)
    greedy = jax.jit(lambda s: rollout.rollout(env, s, params))(states)
    teach = oracle.swarm_oracle(env, params, m=2, objective="steps")
    taught = jax.jit(lambda s: rollout.rollout(env, s, params, teach))(states)
    assert np.asarray(taught["terminated"]).all()
    steps, base = np.asarray(taught["steps"]), np.asarray(greedy["steps"])
    assert (steps <= base).all() and (steps < base).any(), (steps, base)
