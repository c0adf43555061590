"""Observation kinds and the action mask against plain references: the frontier mask against the
planner, the distance observation against ``paths.bfs_distances``, the network input of a
hand-made window, the cluster features against a
cell-by-cell NumPy version, and the replay forms round trip."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mars_jax.envs import observations
from mars_jax.envs.exploration import ExplorationEnv
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.testing import reference
from mars_jax.testing.walks import frontier_walks
from mars_jax.world import maps, paths

SIZE = 41


@pytest.fixture(scope="module")
def visited_states():
    """States of the training MDP along random-frontier walks on 41x41 mazes (6 envs x 12
    steps, so maps from the first scan to well explored), with their features and distance
    observations and every decision's plan."""
    env = ExplorationEnv(size=SIZE, observation="features")
    dist_env = ExplorationEnv(size=SIZE, observation="distance")
    params = env.default_params.replace(max_rounds=1000)
    n, steps = 6, 12

    def record(state):  # the observations of the state before the step
        return jax.vmap(env.observe)(state)[:, 0], jax.vmap(dist_env.observe)(state)[:, 0], state

    walk = jax.jit(lambda key: frontier_walks(env, params, key, n, steps, record))
    feats, dist, states = walk(jax.random.key(0))
    flat = lambda x: x.reshape(n * steps, *x.shape[2:])  # noqa: E731
    return env, np.asarray(flat(feats)), np.asarray(flat(dist)), jax.tree_util.tree_map(flat, states)


def _state(states, i):
    return jax.tree_util.tree_map(lambda x: x[i], states)


def test_the_state_carries_the_plan_of_its_cell(visited_states):
    env, _, _, states = visited_states
    for i in range(0, states.round.shape[0], 7):
        s = _state(states, i)
        fresh = env.with_plan(s.replace(plan=None))
        for a, b in zip(
            jax.tree_util.tree_leaves(s.plan), jax.tree_util.tree_leaves(fresh.plan), strict=True
        ):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_frontier_mask_goals_are_frontier_cells_and_empty_exactly_at_dead_ends(visited_states):
    env, _, _, states = visited_states
    for i in range(states.round.shape[0]):
        s = _state(states, i)
        grid, pos = np.asarray(s.agents.map[0]), tuple(np.asarray(s.agents.pos[0]))
        plan = reference.ReferencePlan(grid, pos)
        mask = np.asarray(env.frontier_mask(s))[0]
        np.testing.assert_array_equal(mask, np.array(plan.frontier))
        front = reference.frontier(grid)
        goals = np.asarray(s.plan.goal[0])
        for a in np.flatnonzero(mask):
            assert front[tuple(goals[a])], (i, a)  # the goal is a frontier cell ...
            assert tuple(goals[a]) != pos  # ... so the move is not a stall
        assert (not mask.any()) == plan.dead_end == bool(s.plan.dead_end[0])
    # A dead end by hand: the two-corridor map of test_env (its only frontier is off the window).
    truth = np.full((45, 45), maps.WALL, np.int8)
    truth[22, 1:44] = maps.FREE
    known = np.full((45, 45), maps.UNKNOWN, np.int8)
    known[21, 0:32] = known[23, 0:32] = maps.WALL
    known[22, 0] = maps.WALL
    known[22, 1:31] = maps.FREE
    hand = ExplorationEnv(size=45)
    s = hand.new_maze(jax.random.key(0), hand.default_params, jnp.asarray(truth), jnp.array([[22, 3]]))
    s = hand.with_plan(s.replace(agents=s.agents.replace(map=jnp.asarray(known)[None])))
    assert not np.asarray(hand.frontier_mask(s)).any() and bool(s.plan.dead_end[0])
    s = hand.with_plan(s.replace(agents=s.agents.replace(pos=jnp.array([[22, 12]]))))
    assert np.asarray(hand.frontier_mask(s))[0].tolist() == [a == 14 for a in range(25)]  # (22, 30)


def test_distance_observation_equals_bfs_in_the_search_box(visited_states):
    env, _, dist, states = visited_states
    cfg = env.cfg
    assert dist.dtype == np.uint8 and dist.shape[1:] == (45, 45, 2)
    for i in range(0, states.round.shape[0], 5):
        s = _state(states, i)
        grid, pos = s.agents.map[0], s.agents.pos[0]
        box = maps.crop(grid == maps.FREE, pos, cfg.search_box, False)
        d = np.asarray(paths.bfs_distances(box, jnp.array([cfg.search_box // 2] * 2), cfg.path_bound))
        off = (cfg.search_box - cfg.window) // 2
        d = d[off : off + cfg.window, off : off + cfg.window]
        np.testing.assert_array_equal(dist[i][..., 1], np.where(d >= 0, d, observations.UNREACHABLE_BYTE))
        window = maps.local_window(grid, pos, cfg.window)
        np.testing.assert_array_equal(dist[i][..., 0], np.asarray(window))
        # The network's input: the codes one-hot, then 1 - d / (path_bound + 1) where reachable.
        x = np.asarray(observations.network_input("distance", jnp.asarray(dist[i]), cfg.path_bound))
        assert x.dtype == np.float32 and x.shape == (45, 45, 4)
        np.testing.assert_array_equal(x[..., :3].argmax(-1), np.asarray(window))
        expected = np.where(d >= 0, 1.0 - d / (cfg.path_bound + 1), 0.0)
        np.testing.assert_allclose(x[..., 3], expected, atol=1e-6)
        assert x[cfg.window // 2, cfg.window // 2, 3] == 1.0  # the agent's own cell


def test_network_input_of_a_hand_made_window():
    codes = np.full((45, 45), maps.WALL, np.int8)
    codes[20:25, 22] = maps.FREE
    codes[0, 0] = maps.UNKNOWN
    x = np.asarray(observations.network_input("map", jnp.asarray(codes), 96))
    assert x.shape == (45, 45, 4) and x.dtype == np.float32
    np.testing.assert_array_equal(x[..., :3].sum(-1), 1.0)
    assert x[0, 0].tolist() == [1, 0, 0, 0] and x[21, 22].tolist() == [0, 1, 0, 0]
    assert x[22, 22].tolist() == [0, 1, 0, 1] and x[1, 1].tolist() == [0, 0, 1, 0]
    assert x[..., 3].sum() == 1.0  # the agent's cell only
    with pytest.raises(ValueError, match="'map' observation is int8, got float32"):
        observations.network_input("map", jnp.asarray(x), 96)


def test_cluster_features_equal_the_cell_by_cell_reference(visited_states):
    env, feats, _, states = visited_states
    assert feats.shape[1:] == (25, observations.NUM_FEATURES)
    for i in range(0, states.round.shape[0], 3):
        s = _state(states, i)
        grid, pos = np.asarray(s.agents.map[0]), tuple(int(v) for v in np.asarray(s.agents.pos[0]))
        expected = reference.cluster_features(grid, pos, reference.ReferencePlan(grid, pos))
        np.testing.assert_allclose(feats[i], expected, rtol=1e-6, atol=1e-6, err_msg=f"state {i}")
    # Exactly one nearest frontier goal has excess 0 unless goals tie; masked clusters only.
    mask = feats[..., 1] > 0
    assert ((feats[..., 3] == 0) <= mask).all()
    assert ((feats[..., 3][mask] >= 0) & (feats[..., 3][mask] <= 1)).all()


def test_cluster_features_at_a_width_read_four_codes_to_a_word():
    """At 48x48 (a multiple of 4: ``maps.known_cells`` reads words) the features equal the
    reference too, from the first scan of fresh mazes to a few moves in, near the edges."""
    env = SwarmEnv(size=48, observation="features")
    params = env.default_params
    step = jax.jit(lambda s: env.play_round(env.with_plans(s), jnp.full(1, -1), params)[0])
    observe = jax.jit(lambda s: env.observe(env.with_plans(s)))
    for seed in range(3):
        state = env.new_maze(jax.random.key(seed), params)
        for _ in range(4):
            grid, pos = np.asarray(state.agents.map[0]), tuple(np.asarray(state.agents.pos[0]).tolist())
            expected = reference.cluster_features(grid, pos, reference.ReferencePlan(grid, pos))
            np.testing.assert_allclose(np.asarray(observe(state))[0], expected, rtol=1e-6, atol=1e-6)
            state = step(state)


@pytest.mark.parametrize("kind", observations.KINDS)
def test_replay_forms_round_trip(kind, visited_states):
    env, feats, dist, states = visited_states
    if kind == "features":
        obs = jnp.asarray(feats[:8])
    elif kind == "distance":
        obs = jnp.asarray(dist[:8])
    elif kind == "team":  # two agents that hear each other
        team_env = SwarmEnv(size=SIZE, num_agents=2, observation="team", sharing="radio")
        obs = team_env.observe(team_env.new_maze(jax.random.key(3), team_env.default_params))
        assert float(obs[..., -1].min()) == 1.0  # each knows its teammate
    else:
        obs = jax.jit(jax.vmap(ExplorationEnv(size=SIZE).observe))(_state(states, slice(0, 8)))[:, 0]
    stored = observations.compact(kind, obs)
    back = observations.expand(kind, stored)
    if kind in ("features", "team"):  # float16: a relative error below 1e-3
        assert stored["features"].dtype == jnp.float16
        np.testing.assert_allclose(back, obs, rtol=1e-3, atol=1e-3)
    else:  # exact
        assert back.dtype == obs.dtype
        np.testing.assert_array_equal(np.asarray(back), np.asarray(obs))
    nbytes = sum(x[0].nbytes for x in jax.tree_util.tree_leaves(stored))
    assert (
        nbytes
        == {
            "map": 507,
            "distance": 507 + 45 * 45,
            "features": 25 * observations.NUM_FEATURES * 2,
            "team": 25 * (observations.NUM_FEATURES + 4) * 2,
        }[kind]
    )


@pytest.mark.parametrize("kind", observations.KINDS)
def test_observation_space_follows_the_kind(kind):
    env = SwarmEnv(size=15, num_agents=2, observation=kind)
    space = env.observation_space()
    obs = env.observe(env.new_maze(jax.random.key(0), env.default_params))
    assert space.shape == observations.shape(kind) and obs.shape == (2, *space.shape)
    assert obs.dtype == space.dtype == observations.dtype(kind)
    assert bool(space.contains(obs[0])) and bool(space.contains(obs[1]))
    sample = space.sample(jax.random.key(1))
    assert sample.dtype == space.dtype and bool(space.contains(sample))
    with pytest.raises(ValueError, match="observation must be one of"):
        ExplorationEnv(size=15, observation="pixels")
    with pytest.raises(ValueError, match="path_bound must be below 255, got 255"):
        ExplorationEnv(size=15, observation="distance", path_bound=255)


@pytest.mark.parametrize("name", observations.KINDS)
def test_each_kind_record_holds_together(name, visited_states):
    """The record of a kind (``observations.KIND``) agrees with itself on real states: its
    ``observe`` gives its ``shape`` and ``dtype`` inside its ``bounds``, its ``network_input``
    gives ``input_shape`` in float32 inside ``input_bounds``; a kind that does not need the
    plan observes without one; a CNN is refused on a kind that is not ``spatial``."""
    from mars_jax.envs import observation_kinds
    from mars_jax.learn import dqn

    assert tuple(observations.KIND) == observation_kinds.KINDS
    env, _, _, states = visited_states
    kind = observations.kind(name)
    assert kind.name == name
    c = env.cfg
    for i in range(0, 72, 9):
        s = _state(states, i)
        grid, pos = s.agents.map[0], s.agents.pos[0]
        plan = None if not kind.needs_plan else _state(s.plan, 0)
        obs = kind.observe(grid, pos, plan, c.window, c.clusters_per_side, c.path_bound, c.lidar_range)
        assert obs.shape == kind.shape(c.window, c.clusters_per_side) and obs.dtype == kind.dtype
        assert kind.bounds[0] <= float(obs.min()) and float(obs.max()) <= kind.bounds[1]
        x = observations.network_input(name, obs, c.path_bound)
        assert x.shape == kind.input_shape(c.window, c.clusters_per_side) and x.dtype == jnp.float32
        assert kind.input_bounds[0] <= float(x.min()) and float(x.max()) <= kind.input_bounds[1]
    if not kind.spatial:
        with pytest.raises(ValueError, match="q_network cnn needs a map observation"):
            dqn.DQNConfig(observation=name, q_network="cnn")
    with pytest.raises(ValueError, match="observation must be one of"):
        observations.kind("pixels")
