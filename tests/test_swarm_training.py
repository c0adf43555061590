"""MARS-k trained in the swarm: the swarm's training MDP (mars_jax.envs.swarm_mdp), the
trainer's swarm path (dqn with num_agents >= 2), the "team" observation's teammate numbers by
hand, and the swarm configs' bad input."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mars_jax.envs import observations, planners, policies, rollout, swarm_mdp, teammates
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvParams
from mars_jax.learn import config as config_lib
from mars_jax.learn import dqn
from mars_jax.world import packing

SIZE, K = 15, 3


@pytest.fixture(scope="module")
def swarm_env():
    return SwarmEnv(size=SIZE, num_agents=K, sharing="intents", observation="team", train=False)


@pytest.mark.slow
def test_rounds_give_k_transitions_whose_rewards_sum_to_the_swarm_reward(swarm_env):
    """Four mazes played to their end by coord-greedy-3 through ``swarm_mdp.step``: every round
    gives k rewards, and over a maze they sum to the swarm's reward, which equals the rollout's
    on the same mazes and starts; s' is the next round's observation until the maze ends."""
    env, params = swarm_env, EnvParams(max_rounds=200)
    policy = policies.coordinated(env)
    key = jax.random.key(3)
    states = rollout.new_mazes(env, key, 4, params)
    expected = jax.jit(lambda s: rollout.rollout(env, s, params, policy))(states)

    @jax.jit
    def play(states):
        states = jax.vmap(env.with_plans)(states)
        obs = jax.vmap(env.observe)(states)

        def body(carry, _):
            obs, states, done, total, rounds = carry
            actions = jax.vmap(policy)(obs, states)
            step = lambda s, a: swarm_mdp.step(env, s, a, params, lambda o, s: planners.expert(s.plan))  # noqa: E731
            new_obs, new_states, rec = jax.vmap(step)(states, actions)
            total = total + jnp.where(done[:, None], 0.0, rec.reward)
            ended = rec.terminated | rec.truncated
            same = jnp.all(new_obs == rec.final_observation, axis=(1, 2, 3))
            return (new_obs, new_states, done | ended, total, rounds + ~done), (rec, ended, same, done)

        init = (obs, states, jnp.zeros(4, bool), jnp.zeros((4, K)), jnp.zeros(4, jnp.int32))
        return jax.lax.scan(body, init, None, 60)

    (_, _, done, total, rounds), (rec, ended, same, was_done) = play(states)
    assert bool(done.all())
    np.testing.assert_array_equal(np.asarray(rounds), np.asarray(expected["rounds"]))
    np.testing.assert_allclose(np.asarray(total.sum(-1)), np.asarray(expected["reward"]), rtol=0, atol=1e-3)
    assert rec.reward.shape == (60, 4, K)
    # At the round a maze ended, its counters hold the swarm's reward: the transitions' sum.
    first = np.argmax(np.asarray(ended), axis=0)
    at_end = np.asarray(rec.metrics.reward)[first, np.arange(4)].sum(-1)
    np.testing.assert_allclose(at_end, np.asarray(total.sum(-1)), atol=1e-3)
    live = ~np.asarray(ended) & ~np.asarray(was_done)
    assert np.asarray(same)[live].all()  # the maze goes on: s' is the next decision's observation


def test_decision_mask_is_the_frontier_or_the_own_cluster_at_a_dead_end():
    a, own = 25, 12
    frontier = jnp.zeros((2, a), bool).at[0, 3].set(True)
    plan = planners.LocalPlan(
        feasible=frontier,
        frontier=frontier,
        goal=jnp.zeros((2, a, 2), jnp.int32),
        goal_dist=jnp.zeros((2, a), jnp.int32),
        dead_end=jnp.array([False, True]),
        greedy_goal=jnp.zeros((2, 2), jnp.int32),
        greedy_action=jnp.zeros(2, jnp.int32),
        field=jnp.zeros((2, 1, 1), jnp.int16),
        origin=jnp.zeros((2, 2), jnp.int32),
    )
    mask = np.asarray(swarm_mdp.decision_mask(plan, own))
    assert np.flatnonzero(mask[0]).tolist() == [3] and np.flatnonzero(mask[1]).tolist() == [own]


def test_team_columns_by_hand():
    """Agent 0 knows teammate 1 at (10, 13), told 3 rounds ago, and not teammate 2. A goal at
    (10, 10): the nearest known teammate 3 cells away reads 1 - 3/45; the repulsion 10 - 3 = 7
    reads 7/17; its age 3/20; one of two teammates known. A goal 50 cells away: 0, 0."""
    team = teammates.Team(
        mates=jnp.array([[10, 10], [10, 13], [30, 30]], jnp.int32),
        known=jnp.array([False, True, False]),
        age=jnp.array([0.0, 3.0, 1.0]),
    )
    goal = jnp.array([[10, 10], [10, 63]], jnp.int32)
    cols = np.asarray(teammates.columns(goal, team))
    np.testing.assert_allclose(cols[0], [1 - 3 / 45, 7 / 17, 3 / 20, 0.5], rtol=1e-6)
    np.testing.assert_allclose(cols[1], [0.0, 0.0, 3 / 20, 0.5], rtol=1e-6)
    alone = np.asarray(teammates.columns(goal, None))
    np.testing.assert_array_equal(alone, [[0, 0, 1, 0], [0, 0, 1, 0]])


def test_team_observation_reads_each_agents_table(swarm_env):
    """The env's "team" observation: the planner features, then each agent's table read at
    the round's start (``teammates.teams``: ages in rounds)."""
    env = swarm_env
    state = env.with_plans(env.new_maze(jax.random.key(5), env.default_params))
    obs = np.asarray(env.observe(state))
    assert obs.shape == (K, 25, observations.NUM_FEATURES + len(teammates.COLUMNS))
    assert obs.shape[1:] == observations.shape("team")
    team = teammates.teams(state.agents.mates, state.agents.mates_turn, state.round)
    for i in range(K):
        one = jax.tree_util.tree_map(lambda x, i=i: x[i], team)
        plan = jax.tree_util.tree_map(lambda x, i=i: x[i], state.plan)
        np.testing.assert_allclose(obs[i, :, -4:], np.asarray(teammates.columns(plan.goal, one)), rtol=1e-6)
    ages = np.asarray(teammates.teams(state.agents.mates, state.agents.mates_turn, jnp.int32(2)).age)
    known = np.asarray(state.agents.mates_turn) >= 0
    np.testing.assert_allclose(ages[known], 2.0)  # stamped at the start (turn 0), two rounds on


def _tiny(**overrides):
    values = {
        **config_lib.load_yaml("configs/swarm.yaml"),
        "size": SIZE,
        "num_agents": K,
        "num_envs": 2,
        "maze_bank": 8,
        "max_rounds": 40,
        "buffer_size": 1024,
        "batch_size": 16,
        "learning_starts": 36,
        "n_step": 1,
        "eval_every": 0,
    }
    return config_lib.build({**values, **overrides})


@pytest.fixture(scope="module")
def trained_iterations():
    """Eight iterations of the trainer on 2 swarms of 3 agents (learning from the sixth)."""
    cfg = _tiny()
    rs = jax.jit(dqn.make_init(cfg))(jax.random.key(0))
    out, stats = jax.jit(dqn.make_run(cfg, 8))(rs)
    return cfg, rs, out, stats


@pytest.mark.slow
def test_the_trainer_stores_one_transition_per_agent_and_round(trained_iterations):
    cfg, rs, out, stats = trained_iterations
    assert cfg.num_actors == 6 and cfg.steps_per_iter == 6
    assert int(out.buffer.size) == 8 * 6 and int(out.env_steps) == 48
    assert int(out.grad_steps) == 3 * cfg.grad_steps_per_iter  # iterations 6, 7 and 8 learned
    n = int(out.buffer.size)
    rewards = np.asarray(out.buffer.data.reward[:n])
    # The stored rewards are the rounds' per-agent rewards (the logged mean is over actors).
    np.testing.assert_allclose(rewards.reshape(8, 6).mean(1), np.asarray(stats["reward"]), atol=1e-4)
    masks = np.asarray(packing.unpack_actions(out.buffer.data.mask[:n], 25))
    actions = np.asarray(out.buffer.data.action[:n])
    assert masks.any(-1).all() and masks[np.arange(n), actions].all()  # a decision always has a choice
    assert np.isfinite(np.asarray(stats["loss"])[5:]).all()


def test_the_coordinated_demonstrator_is_coord_greedy(swarm_env):
    cfg = _tiny()
    env = dqn.make_env(cfg)
    assert isinstance(env, SwarmEnv) and env.cfg.sharing == "intents" and not env.cfg.train
    state = env.with_plans(
        jax.tree_util.tree_map(
            lambda x: x[0], rollout.new_mazes(env, jax.random.key(9), 1, env.default_params)
        )
    )
    obs = env.observe(state)
    expert = np.asarray(dqn.make_expert(cfg, env)(obs, state))
    choice = np.asarray(policies.coordinated(env)(obs, state))
    np.testing.assert_array_equal(expert, np.maximum(choice, -1))
    greedy = dqn.make_expert(_tiny(demo_policy="greedy"), env)(obs, state)
    np.testing.assert_array_equal(np.asarray(greedy), np.asarray(planners.expert(state.plan)))


@pytest.mark.parametrize(
    "overrides,message",
    [
        ({"num_agents": 1}, "sharing 'intents' is a swarm's: num_agents must be at least 2"),
        ({"num_agents": 1, "sharing": "maps"}, "observation 'team' reads teammates"),
        ({"num_agents": 1, "sharing": "maps", "observation": "features"}, "demo_policy 'coordinated'"),
        ({"action_mask": False}, "a swarm (num_agents >= 2) trains with action_mask: true"),
        ({"demo_policy": "teacher"}, "demo_policy must be one of"),
        ({"num_agents": 0}, "num_agents must be a positive integer"),
        ({"sharing": "radios"}, "did you mean 'radio'?"),
    ],
)
def test_bad_swarm_configs_name_the_problem(overrides, message):
    with pytest.raises(config_lib.ConfigError) as e:
        _tiny(**overrides)
    assert message in str(e.value) and "\n" not in str(e.value)


def test_steps_and_makespan_scores_by_hand():
    from mars_jax.evaluate import evaluation

    greedy = {"steps": np.array([100.0, 300.0]), "makespan": np.array([40.0, 60.0])}
    mine = {
        "steps": np.array([150.0, 150.0]),
        "makespan": np.array([25.0, 75.0]),
        "reward": np.array([1.0, 3.0]),
        "fallbacks": np.array([1.0, 1.0]),
        "decisions": np.array([10.0, 30.0]),
    }
    s = evaluation.swarm_scores(mine, greedy)
    assert s["steps_vs_greedy"] == 0.75 and s["makespan_vs_greedy"] == 1.0
    assert math.isclose(s["score"], 0.5 * (1 / 0.75 + 1.0)) and s["fallback_rate"] == 0.05
