"""gymnax's own wrappers drive the adapter, jitted and vmapped over 512 environments."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnax = pytest.importorskip("gymnax")
from gymnax.wrappers.purerl import FlattenObservationWrapper, LogWrapper  # noqa: E402

from mars_jax.adapters.gymnax import SIX_VALUE_STEP, GymnaxExploration  # noqa: E402
from mars_jax.envs import observations  # noqa: E402


@pytest.mark.slow
def test_gymnax_wrappers_run_the_adapter_over_many_envs():
    base = GymnaxExploration(size=15)
    env = LogWrapper(FlattenObservationWrapper(base))
    params = base.env.params_with_maze_bank(jax.random.key(0), 64)
    params = params.replace(coverage=0.15)  # random actions explore slowly: end mazes early
    n = 128
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    obs, state = reset(jax.random.split(jax.random.key(1), n), params)
    assert obs.shape == (n, 45 * 45 * 4)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    sample = jax.jit(jax.vmap(base.action_space(params).sample))
    key = jax.random.key(2)
    episodes, running = 0, np.zeros(n)
    for _ in range(20):
        key, k_act, k_step = jax.random.split(key, 3)
        actions = sample(jax.random.split(k_act, n))
        out = step(jax.random.split(k_step, n), state, actions, params)
        obs, state, reward, *flags, info = out
        assert len(out) == (6 if SIX_VALUE_STEP else 5)
        assert obs.shape == (n, 45 * 45 * 4) and reward.shape == (n,)
        assert np.isfinite(np.asarray(reward)).all()
        # LogWrapper's episodes are the local episodes, and its returns the summed rewards.
        done = np.asarray(flags[0] | flags[1]) if SIX_VALUE_STEP else np.asarray(flags[0])
        ended = np.asarray(info["returned_episode"])
        running += np.asarray(reward)
        np.testing.assert_array_equal(ended, done)
        returns = np.asarray(info["returned_episode_returns"])
        np.testing.assert_allclose(returns[ended], running[ended], rtol=1e-5, atol=1e-3)
        running[done] = 0.0
        episodes += int(ended.sum())
    assert (np.asarray(reward) >= -10).all()
    assert episodes > 0  # episodes ended (dead ends, explored mazes) and LogWrapper logged them
    assert isinstance(base.action_space(params), gymnax.environments.spaces.Discrete)
    assert base.action_space(params).n == 25
    assert base.observation_space(params).shape == (45, 45, 4)


def test_adapter_matches_the_environment():
    base = GymnaxExploration(size=15)
    params = base.default_params
    floats = lambda o: np.asarray(observations.network_input("map", o, base.env.cfg.path_bound))  # noqa: E731
    obs, state = jax.jit(base.reset)(jax.random.key(0), params)
    obs2, state2 = jax.jit(base.env.reset)(jax.random.key(0), params)
    assert obs.dtype == jnp.float32 and obs2.dtype == jnp.int8  # gymnax's float Box; the env's codes
    np.testing.assert_array_equal(np.asarray(obs), floats(obs2))
    a = jax.jit(base.step)(jax.random.key(1), state, jnp.int32(12), params)
    b = jax.jit(base.env.step)(jax.random.key(1), state2, jnp.int32(12), params)
    np.testing.assert_array_equal(np.asarray(a[0]), floats(b[0]))
    np.testing.assert_array_equal(np.asarray(a[-1]["final_observation"]), floats(b[-1]["final_observation"]))
    assert float(a[2]) == float(b[2])


@pytest.mark.parametrize("kind", observations.KINDS)
def test_adapter_observation_space_follows_the_kind(kind):
    base = GymnaxExploration(size=15, observation=kind)
    obs, _ = jax.jit(base.reset)(jax.random.key(0), base.default_params)
    space = base.observation_space(base.default_params)
    assert space.shape == obs.shape == observations.input_shape(kind)
    assert obs.dtype == space.dtype == jnp.float32
    assert bool(space.contains(obs))


@pytest.fixture(scope="module")
def small():
    """A 15x15 adapter, params with a maze bank, and jitted reset / step vmapped over envs."""
    base = GymnaxExploration(size=15)
    params = base.env.params_with_maze_bank(jax.random.key(0), 16)
    return base, params


def test_params_carry_max_steps_in_episode(small):
    base, params = small
    assert base.default_params.max_steps_in_episode == base.default_params.max_rounds == 2000
    changed = params.replace(max_rounds=37)
    assert changed.max_steps_in_episode == 37  # one field: the two never differ
    traced = jax.jit(lambda p: p.max_steps_in_episode + 1)(changed)
    assert int(traced) == 38


@pytest.mark.slow
def test_a_gymnax_only_consumer_runs_a_few_hundred_steps(small):
    """Written against gymnax's interface only, as a third-party library would use it."""
    env, _ = small
    env_params = env.default_params.replace(max_rounds=300, coverage=0.3)
    num_envs, horizon = 4, int(env_params.max_steps_in_episode)
    assert env.num_actions == env.action_space(env_params).n and isinstance(env.name, str)

    def run(key):
        k_reset, k_run = jax.random.split(key)
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, num_envs), env_params)

        def body(carry, key):
            obs, state = carry
            k_act, k_step = jax.random.split(key)
            action = jax.vmap(env.action_space(env_params).sample)(jax.random.split(k_act, num_envs))
            out = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k_step, num_envs), state, action, env_params
            )
            obs2, state, reward = out[:3]
            done = out[3] | out[4] if len(out) == 6 else out[3]
            inside = jax.vmap(env.observation_space(env_params).contains)(obs)
            return (obs2, state), (reward, done, inside, action)

        return jax.lax.scan(body, (obs, state), jax.random.split(k_run, horizon))[1]

    reward, done, inside, action = jax.jit(run)(jax.random.key(3))
    assert reward.shape == done.shape == (horizon, num_envs)
    assert bool(inside.all()) and np.isfinite(np.asarray(reward)).all()
    assert ((np.asarray(action) >= 0) & (np.asarray(action) < env.num_actions)).all()
    assert int(done.sum()) > 0  # local episodes end (dead ends, explored mazes)


def test_spaces_sample_and_contain(small):
    base, params = small
    obs, _ = jax.jit(base.reset)(jax.random.key(0), params)
    space = base.observation_space(params)
    assert bool(space.contains(obs)) and not bool(space.contains(obs + 2.0))
    actions = jax.vmap(base.action_space(params).sample)(jax.random.split(jax.random.key(1), 200))
    assert bool(jax.vmap(base.action_space(params).contains)(actions).all())
    assert set(np.unique(np.asarray(actions))) <= set(range(25)) and len(np.unique(np.asarray(actions))) > 10


def _plain(x):
    """A leaf as a NumPy array (typed PRNG keys as their key data)."""
    if jnp.issubdtype(x.dtype, jax.dtypes.prng_key):
        x = jax.random.key_data(x)
    return np.asarray(x)


def test_truncation_flags_and_step_env_agree_with_step(small):
    base, params = small
    params = params.replace(max_rounds=3)
    obs, state = base.reset(jax.random.key(0), params)
    both = jax.jit(
        lambda k, s: (base.step(k, s, jnp.int32(12), params), base.step_env(k, s, jnp.int32(12), params))
    )
    for i in range(3):
        a, b = both(jax.random.key(i), state)
        assert len(a) == len(b) == (6 if SIX_VALUE_STEP else 5)
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
            np.testing.assert_array_equal(_plain(x), _plain(y))
        state, info = a[1], a[-1]
    # The third decision reaches max_rounds: truncated (unless that very move ended the episode).
    assert bool(info["truncated"]) != bool(info["terminated"])
    assert bool(a[3]) == (bool(info["terminated"]) if SIX_VALUE_STEP else True)
    assert int(state.round) == 0  # a new maze followed


def test_is_terminal_agrees_with_done(small):
    base, params = small
    _, state = base.reset(jax.random.key(0), params)
    is_terminal = jax.jit(base.is_terminal)
    assert not bool(is_terminal(state, params))  # a fresh maze
    assert bool(is_terminal(state.replace(round=jnp.int32(params.max_rounds)), params))
    # The whole map known: no frontier anywhere, a dead end (coverage is counted separately).
    known = state.replace(agents=state.agents.replace(map=state.truth[None]))
    dead = base.env.with_plan(known)
    assert bool(dead.plan.dead_end[0])
    assert bool(is_terminal(dead, params))  # the paper's MDP: a dead end ends the local episode
    assert not bool(is_terminal(dead, params.replace(charge_relocation=True)))  # the global walk follows
    # Along a rollout, the states step hands back never are terminal (it resets after done),
    # and done is what is_terminal says of the state reached before that reset.
    step = jax.jit(base.env.step)
    for i in range(30):
        obs, state, reward, done, info = step(jax.random.key(10 + i), state, jnp.int32(12), params)
        assert not bool(is_terminal(state, params))
        ended = bool(info["dead_end"]) or bool(info["maze_done"])
        assert bool(done) == ended


@pytest.fixture(scope="module")
def corridor():
    """A 45x45 adapter, the jitted step and is_terminal, and two hand-made states in
    ``corridors.two_corridors``: at (22, 3) a dead end (the frontier is off the window), at
    (22, 12) not (the frontier, (22, 30), is in it). Cluster 0 is infeasible at both, so that
    action leaves the maps as they are: the state a step reaches is the state with one more
    round, and it is the state ``done`` speaks of before any relocation or new maze."""
    from corridors import corridor_state

    base = GymnaxExploration(size=45)
    params = base.default_params
    states = {
        "dead-end": corridor_state(base.env, params, jax.random.key(0), (22, 3)),
        "open": corridor_state(base.env, params, jax.random.key(0), (22, 12)),
    }
    for s in states.values():
        assert not bool(s.plan.feasible[0, 0])
    assert bool(states["dead-end"].plan.dead_end[0]) and not bool(states["open"].plan.dead_end[0])
    step = jax.jit(base.step)
    return base, params, states, step, jax.jit(base.is_terminal)


def _coverage(state) -> float:
    """A coverage threshold the state's known FREE cells reach by half a cell."""
    return (int(state.free_known) - 0.5) / int(state.free_total)


@pytest.mark.parametrize(
    ("start", "change", "charge", "done"),
    [
        ("open", {}, False, False),
        ("open", {"coverage": True}, False, True),
        ("open", {"max_rounds": True}, False, True),
        ("dead-end", {}, False, True),  # the paper's MDP: a dead end ends the local episode
        ("dead-end", {}, True, False),  # charged: the global planner walks on, the episode too
        ("dead-end", {"max_rounds": True}, True, True),
        ("dead-end", {"coverage": True}, True, True),
    ],
)
def test_is_terminal_is_done_of_the_state_reached(corridor, start, change, charge, done):
    """``is_terminal`` of the state a step reaches (before the reset) is that step's ``done``,
    on each branch: coverage reached, the round limit, a dead end with and without the charge.
    The bugs it catches: any of the three terms dropped from ``is_terminal``, or the dead end
    not excused by ``charge_relocation``."""
    base, params, states, step, is_terminal = corridor
    state = states[start]
    params = params.replace(charge_relocation=charge)
    if change.get("coverage"):  # (else 0.8: far off)
        params = params.replace(coverage=_coverage(state))
    if change.get("max_rounds"):
        params = params.replace(max_rounds=int(state.round) + 1)
    out = step(jax.random.key(1), state, jnp.int32(0), params)
    info = out[-1]
    assert bool(info["terminated"] | info["truncated"]) == done
    reached = state.replace(round=state.round + 1)
    if not (start == "dead-end" and charge and not done):  # s' is the state reached
        np.testing.assert_array_equal(
            np.asarray(info["final_observation"]), np.asarray(base.get_obs(reached))
        )
        assert bool(is_terminal(reached, params)) == done
    else:  # the walk on was charged to this step: s' is where it ended
        assert tuple(np.asarray(out[1].agents.pos[0])) == (22, 30)
        assert not bool(is_terminal(out[1], params)) and not bool(is_terminal(reached, params))


# gymnax 1.x's contract, stood in without installing it: the pieces the adapter imports
# (Environment, spaces) and the distribution's version, on a path of its own in a subprocess.
_STUB = {
    "gymnax/__init__.py": "from gymnax import environments\n",
    "gymnax/environments/__init__.py": "from gymnax.environments import environment, spaces\n",
    "gymnax/environments/environment.py": (
        "class Environment:\n"
        "    def step(self, key, state, action, params=None):  # 1.x: six values\n"
        "        out = self.step_env(key, state, action, params)\n"
        "        obs, state, reward, terminated, truncated, info = out\n"
        "        return obs, state, reward, terminated, truncated, info\n"
    ),
    "gymnax/environments/spaces.py": (
        "class Discrete:\n    def __init__(self, n):\n        self.n = n\n"
        "class Box:\n    def __init__(self, low, high, shape, dtype):\n"
        "        self.low, self.high, self.shape, self.dtype = low, high, shape, dtype\n"
    ),
    "gymnax-1.0.1.dist-info/METADATA": "Metadata-Version: 2.1\nName: gymnax\nVersion: 1.0.1\n",
}
_SIX_VALUE_CHECK = """
import jax, jax.numpy as jnp, numpy as np
from mars_jax.adapters import gymnax
assert gymnax.SIX_VALUE_STEP, gymnax.GYMNAX_VERSION
env = gymnax.GymnaxExploration(size=15)
params = env.default_params.replace(max_rounds=2)
obs, state = env.reset(jax.random.key(0), params)
a = jnp.int32(12)
both = jax.jit(lambda k, s: (env.step(k, s, a, params), env.step_env(k, s, a, params)))
for i in range(2):
    out, same = both(jax.random.key(i), state)
    assert len(out) == len(same) == 6
    obs, state, reward, terminated, truncated, info = out
    assert bool(terminated) == bool(info["terminated"]) and bool(truncated) == bool(info["truncated"])
assert bool(truncated) != bool(terminated)  # the second decision reaches max_rounds = 2
print("six-value step ok")
"""


@pytest.mark.slow
def test_six_value_step_under_a_gymnax_1x_stand_in(tmp_path):
    import os
    import subprocess
    import sys

    for rel, text in _STUB.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    env = dict(os.environ, PYTHONPATH=f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    result = subprocess.run(
        [sys.executable, "-c", _SIX_VALUE_CHECK], capture_output=True, text=True, env=env, timeout=300
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert "six-value step ok" in result.stdout
