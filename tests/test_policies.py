"""Policies for rollouts: the random-feasible baseline and the Q-network's argmax."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mars_jax.envs import policies, rollout
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.learn import networks


def test_random_feasible_picks_only_feasible_clusters():
    env = SwarmEnv(size=31, num_agents=2)
    params = env.default_params
    states = rollout.new_mazes(env, jax.random.key(4), 8, params)
    policy = jax.jit(jax.vmap(policies.random_feasible(env)))
    play = jax.jit(jax.vmap(env.play_round, in_axes=(0, 0, None)))
    mask_fn = jax.jit(jax.vmap(env.action_mask))
    seen = set()
    for _ in range(6):
        obs = jax.vmap(env.observe)(states)
        actions = np.asarray(policy(obs, states))
        mask = np.asarray(mask_fn(states))
        for e in range(8):
            for i in range(2):
                a = actions[e, i]
                assert (a >= 0 and mask[e, i, a]) or (a < 0 and not mask[e, i].any())
                seen.add(int(a))
        states = play(states, jnp.asarray(actions), params)[0]
    assert len(seen) > 2  # it does choose, not always the same cluster
    # No infeasible choices were made, so none was counted.
    assert int(states.metrics.infeasible.sum()) == 0


def test_q_argmax_takes_the_best_cluster():
    net = networks.QNetwork(features=(2, 2))
    params = net.init(jax.random.key(0), jnp.zeros((1, 45, 45), jnp.int8))
    obs = jax.random.randint(jax.random.key(1), (3, 45, 45), 0, 3).astype(jnp.int8)
    actions = policies.q_argmax(net, params)(obs, None)
    np.testing.assert_array_equal(actions, np.argmax(net.apply(params, obs), axis=-1))
    assert actions.dtype == jnp.int32
