"""The JAX environments and the plain NumPy reference agree step by step."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mars_jax.envs.exploration import ExplorationEnv
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.testing import reference
from mars_jax.world import bank, maps

# The swarm rules' other readings (EnvConfig.new_squares / step_cost / stop, EnvParams.comm_range).
OTHER_READINGS = dict(new_squares="own", step_cost="makespan", stop="own")


@pytest.mark.parametrize(
    "size,k,loops,readings",
    [
        (101, 1, 0.0, {}),
        (31, 5, 0.2, {"sharing": "intents"}),  # the default rules; sharing changes no move, only the tables
        (31, 3, 0.2, {**OTHER_READINGS, "comm_range": 4.0, "sharing": "radio"}),
        (31, 3, 0.0, {"world": "rooms"}),  # floor plans and caves: the general BFS, not the lattice's
        (31, 3, 0.0, {"world": "caves"}),
        # a map of the user's (world.bank): random specks, resampled
        pytest.param(31, 2, 0.0, {"world": "bank"}, marks=pytest.mark.slow),
    ],
    ids=["101-k1", "31-k5-intents", "31-k3-other-readings-radio", "31-k3-rooms", "31-k3-caves", "31-k2-bank"],
)
def test_swarm_matches_reference_round_by_round(size, k, loops, readings):
    readings = dict(readings)
    comm_range = readings.pop("comm_range", 10.0)
    world = readings.pop("world", "maze")
    env = SwarmEnv(size=size, num_agents=k, world=world, **readings)
    params = env.default_params.replace(loop_fraction=loops, comm_range=comm_range)
    if world == "bank":
        specks = np.random.default_rng(7).random((62, 62)) < 0.06
        params = params.replace(
            maze_bank=jnp.asarray(bank.to_world(np.where(specks, maps.WALL, maps.FREE), 31))[None]
        )
    # Rounds played from their start's plans (``with_plans``, as ``rollout`` plays them): a plan
    # is played at its agent's turn unless a rendez-vous may have changed the agent's map.
    step = jax.jit(lambda s, a, p: env.play_round(env.with_plans(s), a, p))
    rng = np.random.default_rng(size + k)
    global_calls = 0
    for episode in range(2):
        state = env.new_maze(jax.random.key(100 * k + episode), params)
        ref = reference.ReferenceSwarm(
            np.asarray(state.truth), np.asarray(state.agents.pos), comm_range=comm_range, **readings
        )
        np.testing.assert_array_equal(np.stack(ref.maps), np.asarray(state.agents.map))
        for t in range(400 if size > 45 else 60):
            # Mostly the greedy planner (so the maze gets explored), sometimes a random cluster.
            actions = np.where(rng.random(k) < 0.6, -1, rng.integers(0, 25, k)).astype(np.int32)
            state, rewards, terminated, truncated = step(state, jnp.asarray(actions), params)
            ref_rewards, ref_term, ref_trunc = ref.play_round(actions)
            np.testing.assert_array_equal(np.asarray(state.agents.pos), np.array(ref.pos), err_msg=f"t={t}")
            np.testing.assert_array_equal(np.asarray(state.agents.map), np.stack(ref.maps))
            np.testing.assert_array_equal(np.asarray(state.swarm_map), ref.swarm)
            np.testing.assert_array_equal(np.asarray(rewards), np.array(ref_rewards, np.float32))
            assert (bool(terminated), bool(truncated)) == (ref_term, ref_trunc)
            if k > 1:  # the teammate tables (mars_jax.envs.teammates) under the case's sharing option
                np.testing.assert_array_equal(np.asarray(state.agents.mates), ref.mates, err_msg=f"t={t}")
                np.testing.assert_array_equal(np.asarray(state.agents.mates_turn), ref.mates_turn)
            for name, values in ref.metrics.items():
                np.testing.assert_array_equal(
                    np.asarray(getattr(state.metrics, name)), np.array(values), err_msg=name
                )
            if ref_term:
                break
        global_calls += sum(ref.metrics["global_calls"])
    if size > 45:
        assert global_calls > 0  # dead ends and the global planner were exercised


@pytest.mark.parametrize("charge", [False, True], ids=["paper-episodes", "charged"])
def test_exploration_env_matches_reference_step_by_step(charge):
    env = ExplorationEnv(size=101)
    params = env.default_params.replace(charge_relocation=charge)
    step = jax.jit(env.step)
    rng = np.random.default_rng(0)
    state = env.new_maze(jax.random.key(3), params)
    ref = reference.ReferenceExploration(
        np.asarray(state.truth), tuple(np.asarray(state.agents.pos[0])), charge_relocation=charge
    )
    seen_dead_end = False
    for t in range(600):
        plan = reference.ReferencePlan(ref.maps[0], ref.pos[0])
        # Mostly the greedy planner's cluster (it explores, reaching dead ends), sometimes a
        # random feasible cluster, sometimes any cluster (infeasible ones cost -10).
        u = rng.random()
        feasible = np.flatnonzero(plan.feasible)
        action = (
            plan.greedy_action if u < 0.7 else int(rng.choice(feasible)) if u < 0.9 else int(rng.integers(25))
        )
        _, state, reward, done, info = step(jax.random.key(t), state, jnp.int32(action), params)
        out = ref.step(action)
        assert float(reward) == out["reward"], t
        names = (
            "feasible",
            "idle",
            "new_squares",
            "steps",
            "dead_end",
            "relocation_reward",
            "terminated",
            "truncated",
            "maze_done",
        )
        for name in names:
            assert np.asarray(info[name]).item() == out[name], (t, name)
        seen_dead_end |= out["dead_end"]
        if out["maze_done"] or (seen_dead_end and t > 200):
            break
        np.testing.assert_array_equal(np.asarray(state.agents.pos[0]), np.array(ref.pos[0]))
        np.testing.assert_array_equal(np.asarray(state.agents.map[0]), ref.maps[0])
    assert seen_dead_end  # the global planner was exercised
