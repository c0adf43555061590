"""JaxMARLSwarm under JaxMARL's own machinery, against the SwarmEnv it wraps."""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("jaxmarl")
from jaxmarl.environments.multi_agent_env import MultiAgentEnv  # noqa: E402
from jaxmarl.wrappers.baselines import LogWrapper  # noqa: E402

from mars_jax.adapters.jaxmarl import JaxMARLSwarm  # noqa: E402
from mars_jax.envs import observations, swarm_mdp  # noqa: E402

K = 3


@pytest.fixture(scope="module")
def env():
    return JaxMARLSwarm(size=15, num_agents=K, observation="features", sharing="intents")


@pytest.fixture(scope="module")
def compiled(env):
    """Jitted reset, step_env, JaxMARL's step and the available actions (compiled once)."""
    return {
        "reset": jax.jit(env.reset),
        "step_env": jax.jit(env.step_env),
        "step": jax.jit(env.step),
        "avail": jax.jit(env.get_avail_actions),
    }


def _actions(env, key, avail):
    """A random available action per agent."""
    keys = jax.random.split(key, env.num_agents)
    return {
        a: jax.random.categorical(keys[i], jnp.where(avail[a], 0.0, -jnp.inf)).astype(jnp.int32)
        for i, a in enumerate(env.agents)
    }


@pytest.mark.slow
def test_agents_spaces_and_observations(env, compiled):
    assert isinstance(env, MultiAgentEnv)
    assert env.agents == ["agent_0", "agent_1", "agent_2"] and env.num_agents == K
    obs, state = compiled["reset"](jax.random.key(0))
    assert sorted(obs) == env.agents
    for a in env.agents:
        space = env.observation_space(a)
        assert obs[a].shape == space.shape == (25, 12) and obs[a].dtype == jnp.float32 == space.dtype
        assert bool(space.contains(obs[a]))
        assert env.action_space(a).n == 25
    # The map kind's network input: float32 [45, 45, 4] in [0, 1].
    maps = JaxMARLSwarm(size=15, num_agents=2)
    o, _ = maps.reset(jax.random.key(1))
    assert o["agent_1"].shape == maps.observation_space("agent_1").shape == (45, 45, 4)
    assert o["agent_1"].dtype == jnp.float32 and bool(
        maps.observation_space("agent_1").contains(o["agent_1"])
    )


@pytest.mark.slow
def test_same_observations_rewards_and_dones_as_the_swarm_env(env, compiled):
    """Round by round, the adapter is SwarmEnv: reset from the same key, play_round with the same
    actions, the network input of its observations."""
    swarm, params = env.env, env.params
    cfg = swarm.cfg
    key = jax.random.key(3)
    obs, state = compiled["reset"](key)
    ref = swarm.with_plans(swarm.new_maze(key, params))
    play = jax.jit(lambda s, a: swarm.play_round(s, a, params))
    for t in range(6):
        want = observations.network_input(cfg.observation, swarm.observe(ref), cfg.path_bound)
        for i, a in enumerate(env.agents):  # jitted or not: the same numbers to float rounding
            np.testing.assert_allclose(obs[a], want[i], rtol=1e-6, atol=1e-7)
        avail = compiled["avail"](state)
        np.testing.assert_array_equal(
            np.stack([avail[a] for a in env.agents]), swarm_mdp.decision_mask(ref.plan, cfg.own_cluster)
        )
        actions = _actions(env, jax.random.fold_in(key, t), avail)
        obs, state, rewards, dones, infos = compiled["step_env"](jax.random.key(99), state, actions)
        ref, r, term, trunc = play(ref, jnp.stack([actions[a] for a in env.agents]))
        ref = swarm.with_plans(ref)
        np.testing.assert_array_equal(np.stack([rewards[a] for a in env.agents]), r)
        assert set(dones) == {*env.agents, "__all__"}
        assert all(bool(dones[a]) == bool(term | trunc) for a in [*env.agents, "__all__"])
        np.testing.assert_array_equal(infos["steps"], ref.metrics.steps)
        assert all(v.shape == (K,) for v in infos.values())
        if bool(term | trunc):
            break


@pytest.mark.slow
def test_available_actions_are_the_frontier_and_never_empty(env, compiled):
    obs, state = compiled["reset"](jax.random.key(5))
    for t in range(12):
        avail = compiled["avail"](state)
        mask = np.stack([avail[a] for a in env.agents])
        assert mask.any(-1).all()
        np.testing.assert_array_equal(mask, np.asarray(state.plan.frontier))  # 15x15: no dead end
        obs, state, *_ = compiled["step"](
            jax.random.key(100 + t), state, _actions(env, jax.random.key(t), avail)
        )
    # A dead end (agent 1 here: no frontier cluster) offers its own cluster only.
    plan = state.plan
    dead = plan._replace(frontier=plan.frontier.at[1].set(False), dead_end=plan.dead_end.at[1].set(True))
    mask = compiled["avail"](state.replace(plan=dead))
    np.testing.assert_array_equal(mask["agent_1"], np.arange(25) == env.env.cfg.own_cluster)
    np.testing.assert_array_equal(mask["agent_0"], plan.frontier[0])


@pytest.mark.slow
def test_jaxmarl_step_auto_resets_at_the_end_of_a_maze():
    """With a coverage of 0.05 the first round explores the maze: JaxMARL's step returns the
    maze its own reset draws from the step key's second half, while step_env keeps the old one."""
    env = JaxMARLSwarm(size=15, num_agents=2, observation="features", coverage=0.05)
    obs, state = env.reset(jax.random.key(0))
    actions = {a: jnp.int32(-1) for a in env.agents}
    key = jax.random.key(7)
    obs2, state2, rewards, dones, infos = jax.jit(env.step)(key, state, actions)
    assert bool(dones["__all__"]) and bool(infos["terminated"][0])
    fresh_obs, fresh = env.reset(jax.random.split(key)[1])
    np.testing.assert_array_equal(state2.truth, fresh.truth)
    assert int(state2.round) == 0
    for a in env.agents:
        np.testing.assert_array_equal(obs2[a], fresh_obs[a])
    _, kept, *_ = env.step_env(key, state, actions)
    np.testing.assert_array_equal(kept.truth, state.truth)
    assert int(kept.round) == 1


@pytest.mark.slow
def test_log_wrapper_returns_are_each_agents_summed_rewards():
    env = LogWrapper(JaxMARLSwarm(size=15, num_agents=2, observation="features", coverage=0.3))
    obs, state = env.reset(jax.random.key(2))
    step = jax.jit(env.step)
    total = np.zeros(2)
    for t in range(100):
        avail = env.get_avail_actions(state.env_state)
        obs, state, rewards, dones, info = step(
            jax.random.key(t), state, _actions(env, jax.random.key(50 + t), avail)
        )
        total += np.array([rewards[a] for a in env.agents])
        if bool(dones["__all__"]):
            break
    assert bool(dones["__all__"]) and t > 0
    np.testing.assert_allclose(info["returned_episode_returns"], total, rtol=1e-6)
    assert np.asarray(info["returned_episode"]).all() and int(info["returned_episode_lengths"][0]) == t + 1
    np.testing.assert_array_equal(state.episode_returns, 0.0)  # the next maze starts from 0


def test_keyword_arguments_pass_through_or_are_refused():
    radio = JaxMARLSwarm(size=15, num_agents=2, sharing="radio", comm_range=4.0, max_rounds=9)
    assert radio.env.cfg.sharing == "radio" and radio.params.comm_range == 4.0
    assert radio.params.max_rounds == 9
    with pytest.raises(TypeError, match="did you mean 'sharing'"):
        JaxMARLSwarm(size=15, num_agents=2, shareing="radio")


class _Shared(nn.Module):
    """One policy for every agent: flattened obs -> logits [25]."""

    @nn.compact
    def __call__(self, x):
        return nn.Dense(25)(nn.relu(nn.Dense(32)(x)))


@pytest.mark.slow
def test_a_jaxmarl_consumer_runs_unchanged():
    """What a JaxMARL user runs: the loop of JaxMARL's IPPO baseline (LogWrapper, reset and step vmapped
    over 16 envs, agent-major batchify of observations and available actions, info reshaped to
    NUM_ACTORS, a shared policy) as a jitted 120-step scan on JaxMARLSwarm(size=15, num_agents=3)."""
    env = LogWrapper(JaxMARLSwarm(size=15, num_agents=3))
    num_envs = 16
    num_actors = env.num_agents * num_envs

    def batchify(x: dict, agent_list, n):
        x = jnp.stack([x[a] for a in agent_list])
        return x.reshape((n, -1))

    def unbatchify(x, agent_list, n_envs, n_agents):
        x = x.reshape((n_agents, n_envs, -1))
        return {a: x[i] for i, a in enumerate(agent_list)}

    net = _Shared()
    rng = jax.random.key(0)
    rng, k_reset, k_net = jax.random.split(rng, 3)
    obsv, env_state = jax.vmap(env.reset)(jax.random.split(k_reset, num_envs))
    params = net.init(k_net, batchify(obsv, env.agents, num_actors))

    def _env_step(runner_state, unused):
        env_state, last_obs, rng = runner_state
        rng, k_act, k_step = jax.random.split(rng, 3)
        avail = jax.vmap(env.get_avail_actions)(env_state.env_state)
        avail = jax.lax.stop_gradient(batchify(avail, env.agents, num_actors))
        logits = net.apply(params, batchify(last_obs, env.agents, num_actors))
        action = jax.random.categorical(k_act, jnp.where(avail, logits, -1e10))
        env_act = unbatchify(action, env.agents, num_envs, env.num_agents)
        env_act = {k: v.squeeze() for k, v in env_act.items()}
        obsv, env_state, reward, done, info = jax.vmap(env.step)(
            jax.random.split(k_step, num_envs), env_state, env_act
        )
        info = jax.tree.map(lambda x: x.reshape(num_actors), info)
        picked = jnp.take_along_axis(avail, action[:, None], axis=1)[:, 0]
        out = (
            batchify(reward, env.agents, num_actors).squeeze(),
            batchify(done, env.agents, num_actors).squeeze(),
            info,
        )
        return (env_state, obsv, rng), (*out, picked)

    scan = jax.jit(lambda s: jax.lax.scan(_env_step, s, None, 120))
    (_, _, _), (reward, done, info, picked) = scan((env_state, obsv, rng))
    assert reward.shape == done.shape == picked.shape == (120, num_actors)
    assert bool(picked.all()) and np.isfinite(np.asarray(reward)).all()
    assert int(done.sum()) > 0  # mazes ended and were reset
    ended = np.asarray(info["returned_episode"])
    assert ended.any() and set(info) >= {"returned_episode_returns", "makespan", "steps"}
    # LogWrapper's returns are the per-agent sums of the rewards of each finished maze.
    returns = np.asarray(info["returned_episode_returns"])
    assert np.isfinite(returns).all() and (returns[ended] != 0).any()
