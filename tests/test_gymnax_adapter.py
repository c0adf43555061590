"""gymnax's own wrappers drive the adapter, jitted and vmapped over 512 environments."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnax = pytest.importorskip("gymnax")
from gymnax.wrappers.purerl import FlattenObservationWrapper, LogWrapper  # noqa: E402

from mars_jax.gymnax_adapter import SIX_VALUE_STEP, GymnaxExploration  # noqa: E402


def test_gymnax_wrappers_run_the_adapter_over_512_envs():
    base = GymnaxExploration(size=15)
    env = LogWrapper(FlattenObservationWrapper(base))
    params = base.env.params_with_maze_bank(jax.random.key(0), 64)
    params = params.replace(coverage=0.15)  # random actions explore slowly: end mazes early
    n = 512
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.key(1), n), params)
    assert obs.shape == (n, 45 * 45 * 4)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    key = jax.random.key(2)
    episodes = 0
    for _ in range(40):
        key, k_act, k_step = jax.random.split(key, 3)
        actions = jax.vmap(base.action_space(params).sample)(jax.random.split(k_act, n))
        out = step(jax.random.split(k_step, n), state, actions, params)
        obs, state, reward, *flags, info = out
        assert len(out) == (6 if SIX_VALUE_STEP else 5)
        assert obs.shape == (n, 45 * 45 * 4) and reward.shape == (n,)
        assert np.isfinite(np.asarray(reward)).all()
        episodes += int(np.asarray(info["returned_episode"]).sum())
    assert (np.asarray(reward) >= -10).all()
    assert episodes > 0  # episodes ended (dead ends, explored mazes) and LogWrapper logged them
    assert isinstance(base.action_space(params), gymnax.environments.spaces.Discrete)
    assert base.action_space(params).n == 25
    assert base.observation_space(params).shape == (45, 45, 4)


def test_adapter_matches_the_environment():
    base = GymnaxExploration(size=15)
    params = base.default_params
    obs, state = jax.jit(base.reset)(jax.random.key(0), params)
    obs2, state2 = jax.jit(base.env.reset)(jax.random.key(0), params)
    np.testing.assert_array_equal(np.asarray(obs), np.asarray(obs2))
    a = jax.jit(base.step)(jax.random.key(1), state, jnp.int32(12), params)
    b = jax.jit(base.env.step)(jax.random.key(1), state2, jnp.int32(12), params)
    np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(b[0]))
    assert float(a[2]) == float(b[2])


@pytest.mark.parametrize("kind", ["distance", "features"])
def test_adapter_observation_space_follows_the_kind(kind):
    base = GymnaxExploration(size=15, observation=kind)
    obs, _ = jax.jit(base.reset)(jax.random.key(0), base.default_params)
    space = base.observation_space(base.default_params)
    assert space.shape == obs.shape == base.env.observation_shape
    assert bool(space.contains(obs))
