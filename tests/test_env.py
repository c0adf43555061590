"""The environments: exact rewards on hand-made grids, Algorithm 1's branches, invariants."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mars_jax.envs.base import GREEDY
from mars_jax.envs.exploration import ExplorationEnv
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.testing import reference
from mars_jax.world import maps

F, W, U = maps.FREE, maps.WALL, maps.UNKNOWN
L = 45


def corridor_truth():
    """A 45x45 grid of WALL with one corridor: row 22, columns 1..43."""
    truth = np.full((L, L), W, np.int8)
    truth[22, 1:44] = F
    return truth


def scans(truth, cells):
    out = np.zeros_like(truth)
    for c in cells:
        out = np.maximum(out, reference.lidar_scan(truth, c))
    return out


@pytest.fixture(scope="module")
def train_env():
    env = ExplorationEnv(size=L)
    return env, jax.jit(env.step)


@pytest.fixture(scope="module")
def swarm_env():
    env = SwarmEnv(size=L, num_agents=1)
    return env, jax.jit(env.step)


def start(env, truth, pos):
    params = env.default_params
    return env.new_maze(jax.random.key(0), params, jnp.asarray(truth), jnp.asarray([pos], jnp.int32)), params


def test_infeasible_action_costs_ten_and_does_not_move(train_env):
    env, step = train_env
    state, params = start(env, corridor_truth(), (22, 5))
    for action in (0, 10, 11, 14, 24):  # walls, outside the grid, unknown cells
        _, after, reward, done, info = step(jax.random.key(1), state, action, params)
        assert float(reward) == -10.0 and not bool(info["feasible"])
        assert tuple(np.asarray(after.agents.pos[0])) == (22, 5)
        np.testing.assert_array_equal(np.asarray(after.agents.map), np.asarray(state.agents.map))


def test_corridor_move_reward_equals_new_squares_minus_steps(train_env):
    env, step = train_env
    truth = corridor_truth()
    state, params = start(env, truth, (22, 5))
    known0 = scans(truth, [(22, 5)])
    np.testing.assert_array_equal(np.asarray(state.agents.map[0]), known0)
    # Cluster 13 (row 2, column 3) spans columns 10..18: its goal is the nearest frontier cell
    # there (a FREE cell next to an UNKNOWN one; side walls not yet seen count).
    front = reference.frontier(known0)
    goal = min(c for c in range(10, 19) if front[22, c])
    _, after, reward, done, info = step(jax.random.key(1), state, 13, params)
    assert int(info["steps"]) == goal - 5
    assert tuple(np.asarray(after.agents.pos[0])) == (22, goal)
    known1 = scans(truth, [(22, c) for c in range(5, goal + 1)])
    new = int((known1 != U).sum() - (known0 != U).sum())
    assert int(info["new_squares"]) == new
    assert float(reward) == new - (goal - 5)
    np.testing.assert_array_equal(np.asarray(after.agents.map[0]), known1)
    assert not bool(done)


def two_corridors():
    """Row 22 and row 40 (columns 1..43) joined by column 43, and a map that knows row 22 up
    to column 30 with its side walls: its only frontier cell is (22, 30)."""
    truth = corridor_truth()
    truth[40, 1:44] = F
    truth[22:41, 43] = F
    known = np.full((L, L), U, np.int8)
    known[21, 0:32] = W
    known[23, 0:32] = W
    known[22, 0] = W
    known[22, 1:31] = F
    assert [tuple(c) for c in np.argwhere(reference.frontier(known))] == [(22, 30)]
    return truth, known


def with_map(state, known, pos, env=None):
    """``state`` with the agent's map and cell replaced (and, for the training MDP, replanned)."""
    agents = state.agents.replace(map=jnp.asarray(known)[None], pos=jnp.asarray([pos], jnp.int32))
    state = state.replace(agents=agents, swarm_map=jnp.asarray(known))
    return env.with_plan(state) if isinstance(env, ExplorationEnv) else state


def test_dead_end_ends_the_local_episode_and_global_planner_relocates(train_env):
    env, step = train_env
    truth, known = two_corridors()
    state, params = start(env, truth, (22, 12))
    state = with_map(state, known, (22, 12), env)
    # Cluster 11 covers columns -1..7: no frontier there, so its goal is the nearest FREE cell.
    _, after, reward, done, info = step(jax.random.key(1), state, 11, params)
    assert int(info["steps"]) == 5 and int(info["new_squares"]) == 0 and float(reward) == -5.0
    # At (22, 7) the only frontier cell (22, 30) is outside the window: a dead end.
    assert bool(info["dead_end"]) and bool(info["terminated"]) and bool(done)
    assert not bool(info["truncated"]) and not bool(info["maze_done"])
    assert tuple(np.asarray(after.agents.pos[0])) == (22, 30)  # moved on by the global planner
    assert int(after.metrics.global_calls[0]) == 1 and int(after.metrics.steps[0]) == 5 + 23
    expected = np.maximum(known, scans(truth, [(22, c) for c in range(8, 31)]))
    np.testing.assert_array_equal(np.asarray(after.agents.map[0]), expected)


def test_charged_relocation_earns_the_walk_and_goes_on(train_env):
    """charge_relocation: the dead-end move of the test above also earns the global planner's
    walk, its new squares minus its 23 steps, and the episode goes on from (22, 30)."""
    env, step = train_env
    truth, known = two_corridors()
    state, params = start(env, truth, (22, 12))
    state = with_map(state, known, (22, 12), env)
    _, after, reward, done, info = step(jax.random.key(1), state, 11, params.replace(charge_relocation=True))
    walked = np.maximum(known, scans(truth, [(22, c) for c in range(7, 31)]))
    new = int((walked != U).sum() - (known != U).sum())
    assert new > 0 and float(info["relocation_reward"]) == new - 23
    assert float(reward) == -5.0 + new - 23 and float(after.metrics.reward[0]) == float(reward)
    assert bool(info["dead_end"]) and not bool(info["terminated"]) and not bool(done)
    assert tuple(np.asarray(after.agents.pos[0])) == (22, 30)
    # s' is the next decision (at (22, 30)): the step's observation, with its plan's mask.
    obs_next = env.observe(after)[0]
    np.testing.assert_array_equal(np.asarray(info["final_observation"]), np.asarray(obs_next))
    np.testing.assert_array_equal(np.asarray(info["final_mask"]), np.asarray(after.plan.frontier[0]))
    assert np.asarray(info["final_mask"]).any()
    # Uncharged (the paper's): the same move ends the local episode at (22, 7) with -5.
    _, _, reward, done, info = step(jax.random.key(1), state, 11, params)
    assert float(reward) == -5.0 and bool(info["terminated"]) and not np.asarray(info["final_mask"]).any()


def test_idle_move_costs_idle_reward_and_the_agent_stays(train_env):
    env, step = train_env
    truth, known = two_corridors()
    state, params = start(env, truth, (22, 12))
    state = with_map(state, known, (22, 12), env)
    # Cluster 12 covers columns 8..16: no frontier there, so its goal is the agent's own cell.
    for idle_reward in (-10.0, 0.0):
        p = params.replace(idle_reward=idle_reward)
        _, after, reward, done, info = step(jax.random.key(1), state, 12, p)
        assert bool(info["feasible"]) and bool(info["idle"]) and int(info["steps"]) == 0
        assert float(reward) == idle_reward and not bool(done)
        assert tuple(np.asarray(after.agents.pos[0])) == (22, 12)
    # The action mask keeps the idle cluster (it is feasible); the move mask drops it.
    assert bool(env.action_mask(state)[0, 12]) and not bool(env.move_mask(state)[0, 12])
    np.testing.assert_array_equal(
        np.asarray(env.move_mask(state))[0, :12], np.asarray(env.action_mask(state))[0, :12]
    )
    # A real move is not idle.
    _, _, reward, _, info = step(jax.random.key(1), state, 11, params)
    assert not bool(info["idle"]) and float(reward) == -5.0


def test_swarm_dead_end_calls_the_global_planner(swarm_env):
    env, step = swarm_env
    truth, known = two_corridors()
    state, params = start(env, truth, (22, 1))
    state = with_map(state, known, (22, 1))
    _, after, rewards, done, info = step(jax.random.key(1), state, jnp.array([GREEDY]), params)
    assert tuple(np.asarray(after.agents.pos[0])) == (22, 30)
    assert int(after.metrics.steps[0]) == 29 and int(after.metrics.global_calls[0]) == 1
    new = int(
        (np.maximum(known, scans(truth, [(22, c) for c in range(2, 31)])) != U).sum() - (known != U).sum()
    )
    assert float(rewards[0]) == new - 29


def test_loop_check_replaces_the_action_with_greedy_local(swarm_env):
    env, step = swarm_env
    truth = corridor_truth()
    state, params = start(env, truth, (22, 5))
    known = scans(truth, [(22, 5)])
    front = reference.frontier(known)
    _, greedy_goal, _ = reference.nearest_target(known == F, front, (22, 5))
    action_goal = (22, min(c for c in range(10, 19) if front[22, c]))  # cluster 13: columns 10..18
    assert greedy_goal != action_goal
    agents = state.agents.replace(last_new=jnp.array([0]))  # the last move found nothing
    # Not been here since: the action stands and the position is remembered.
    _, moved, _, _, _ = step(jax.random.key(1), state.replace(agents=agents), jnp.array([13]), params)
    assert tuple(np.asarray(moved.agents.pos[0])) == action_goal
    assert int(moved.metrics.fallbacks[0]) == 0 and int(moved.agents.num_visited[0]) == 1
    # Been here since the last move that found squares: a loop, greedy local takes over.
    been = agents.replace(visited=agents.visited.at[0, 0].set(jnp.array([22, 5])), num_visited=jnp.array([1]))
    _, fell_back, _, _, _ = step(jax.random.key(1), state.replace(agents=been), jnp.array([13]), params)
    assert tuple(np.asarray(fell_back.agents.pos[0])) == greedy_goal
    assert int(fell_back.metrics.fallbacks[0]) == 1
    # An infeasible choice falls back too; a move that finds squares clears the memory.
    _, infeasible, _, _, _ = step(jax.random.key(1), state.replace(agents=been), jnp.array([0]), params)
    assert tuple(np.asarray(infeasible.agents.pos[0])) == greedy_goal
    assert int(infeasible.metrics.fallbacks[0]) == 1 and int(infeasible.metrics.infeasible[0]) == 1
    found = been.replace(last_new=jnp.array([7]))
    _, cleared, _, _, _ = step(jax.random.key(1), state.replace(agents=found), jnp.array([13]), params)
    assert int(cleared.agents.num_visited[0]) == 0 and tuple(np.asarray(cleared.agents.pos[0])) == action_goal


@pytest.fixture(scope="module")
def greedy_rollouts():
    """Greedy swarms of 1 and 5 agents on 31x31 mazes, stepped to the end of one maze."""
    out = {}
    for k in (1, 5):
        env = SwarmEnv(size=31, num_agents=k)
        params = env.default_params.replace(max_rounds=400)
        step = jax.jit(jax.vmap(env.step, in_axes=(None, 0, None, None)))
        obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.key(k), 4), params)
        history = [(state, np.zeros(4, bool))]
        done_at = np.full(4, -1)
        for t in range(400):
            obs, state, r, done, info = step(jax.random.key(t), state, jnp.full(k, GREEDY), params)
            done = np.asarray(done)
            for e in np.flatnonzero(done & (done_at < 0)):
                done_at[e] = t
                assert bool(info["terminated"][e]) and float(info["coverage"][e]) >= 0.8
            history.append((state, done | (done_at >= 0)))  # a finished maze was replaced
            if (done_at >= 0).all():
                break
        out[k] = (env, history, done_at)
    return out


@pytest.mark.parametrize("k", [1, 5])
def test_greedy_swarms_reach_the_coverage_threshold(greedy_rollouts, k):
    env, history, done_at = greedy_rollouts[k]
    assert (done_at >= 0).all(), done_at


@pytest.mark.parametrize("k", [1, 5])
def test_invariants_along_greedy_rollouts(greedy_rollouts, k):
    env, history, done_at = greedy_rollouts[k]
    for (before, _), (after, reset) in zip(history[:-1], history[1:]):
        truth = np.asarray(after.truth)
        a_maps, swarm = np.asarray(after.agents.map), np.asarray(after.swarm_map)
        same = ~reset
        assert ((np.asarray(before.swarm_map)[same] != U) <= (swarm[same] != U)).all()  # known stays known
        assert ((np.asarray(before.agents.map)[same] != U) <= (a_maps[same] != U)).all()
        pos = np.asarray(after.agents.pos)
        for e in range(truth.shape[0]):
            assert (truth[e][pos[e, :, 0], pos[e, :, 1]] == F).all()  # agents stand on FREE cells
        known = swarm != U
        assert (swarm[known] == truth[known]).all()
        assert ((a_maps != U) <= known[:, None]).all()  # the swarm map contains every map
        assert (a_maps[a_maps != U] == np.broadcast_to(truth[:, None], a_maps.shape)[a_maps != U]).all()
        # The swarm metrics (mars_jax.envs.swarm_metrics): levels are reached in order and never move once
        # set, at most at the makespan now; the agents reveal at least the known cells, one agent
        # exactly them.
        at, was = np.asarray(after.metrics.coverage_makespan), np.asarray(before.metrics.coverage_makespan)
        makespan = np.asarray(after.metrics.steps).max(axis=1)
        for e in range(truth.shape[0]):
            got = at[e][at[e] >= 0]
            assert (at[e] >= 0).tolist() == sorted((at[e] >= 0).tolist(), reverse=True)
            assert (np.diff(got) >= 0).all() and (got <= makespan[e]).all()
            if same[e]:
                kept = was[e] >= 0
                assert (at[e][kept] == was[e][kept]).all()
        own = np.asarray(after.metrics.first_scan).sum(1) + np.asarray(after.metrics.new_own).sum(1)
        cells = known.sum(axis=(1, 2))
        assert (own == cells).all() if k == 1 else (own >= cells).all()


def test_batched_step_equals_single_steps():
    env = SwarmEnv(size=31, num_agents=2)
    params = env.default_params
    keys = jax.random.split(jax.random.key(5), 3)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(keys, params)
    actions = jnp.array([[GREEDY, 3], [12, GREEDY], [7, 7]])
    batched = jax.vmap(env.step, in_axes=(None, 0, 0, None))(jax.random.key(0), state, actions, params)
    single_step = jax.jit(env.step)
    for e in range(3):
        single = single_step(
            jax.random.key(0), jax.tree_util.tree_map(lambda x, e=e: x[e], state), actions[e], params
        )
        for b, s in zip(jax.tree_util.tree_leaves(batched), jax.tree_util.tree_leaves(single)):
            if jax.dtypes.issubdtype(b.dtype, jax.dtypes.prng_key):
                b, s = jax.random.key_data(b), jax.random.key_data(s)
            np.testing.assert_array_equal(np.asarray(b)[e], np.asarray(s))


def test_step_does_not_retrace():
    env = ExplorationEnv(size=31)
    params = env.default_params

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(key, state, action):
        return env.step(key, state, action, params)

    _, state = env.reset(jax.random.key(0), params)
    for t in range(5):
        _, state, *_ = step(jax.random.key(t), state, jnp.int32(t % 25))


def test_spaces():
    env = ExplorationEnv(size=31)
    assert env.action_space().n == 25
    obs_space = env.observation_space()
    assert obs_space.shape == (45, 45) and obs_space.dtype == jnp.int8  # the window's cell codes
    obs, _ = env.reset(jax.random.key(0))
    assert bool(obs_space.contains(obs))
    assert bool(env.action_space().contains(env.action_space().sample(jax.random.key(1))))
    with pytest.raises(ValueError, match="num_agents"):
        ExplorationEnv(size=31, num_agents=2)


def test_make_registered_names_and_typos():
    import mars_jax

    env = mars_jax.make("Swarm-50-k5-v0")
    assert isinstance(env, SwarmEnv) and env.cfg.num_agents == 5 and env.cfg.size == 50
    assert mars_jax.make("Exploration-100-v0", scan_stride=2).cfg.scan_stride == 2
    with pytest.raises(ValueError, match="did you mean 'Swarm-50-k5-v0'"):
        mars_jax.make("Swarm-50-k5-v1")
    with pytest.raises(ValueError, match="did you mean 'scan_stride'"):
        mars_jax.make("Swarm-50-k5-v0", scan_strid=2)
    with pytest.raises(ValueError, match="size"):
        mars_jax.make("Swarm-50-k5-v0", size=3)
    # Local distance fields are int16: a bound past them is refused at configuration time,
    # unless the box keeps every path below it anyway.
    with pytest.raises(ValueError, match="path_bound must be at most that, got 20000"):
        mars_jax.make("Swarm-50-k5-v0", search_box=131, path_bound=20000)
    assert mars_jax.make("Swarm-50-k5-v0", path_bound=20000).cfg.path_bound == 20000


def test_rollout_greedy_metrics_are_consistent():
    from mars_jax.envs import rollout

    env = SwarmEnv(size=31, num_agents=2)
    params = env.default_params.replace(max_rounds=300)
    states = rollout.new_mazes(env, jax.random.key(0), 3, params)
    out = {k: np.asarray(v) for k, v in jax.jit(lambda s: rollout.rollout(env, s, params))(states).items()}
    assert out["terminated"].all() and (out["coverage"] >= 0.8).all()
    assert (out["makespan"] <= out["steps"]).all() and (out["steps"] <= 2 * out["makespan"]).all()
    assert (out["decisions"] <= 2 * out["rounds"]).all() and (out["fallbacks"] == 0).all()
    # Eq. 1 summed over the episode: cells the swarm learnt after the first scans, less steps.
    start_known = np.asarray((states.swarm_map != 0).sum(axis=(1, 2)))
    np.testing.assert_array_equal(out["reward"], out["known_cells"] - start_known - out["steps"])


def test_deploy_mode_exploration_env_uses_the_fallbacks_and_masks_actions():
    env = ExplorationEnv(size=L, train=False)
    truth = corridor_truth()
    state, params = start(env, truth, (22, 5))
    known = scans(truth, [(22, 5)])
    plan = reference.ReferencePlan(known, (22, 5))
    np.testing.assert_array_equal(np.asarray(env.action_mask(state))[0], np.array(plan.feasible))
    _, after, reward, done, info = jax.jit(env.step)(jax.random.key(1), state, 0, params)  # infeasible
    assert tuple(np.asarray(after.agents.pos[0])) == plan.greedy_goal  # greedy local took over
    assert float(reward) != -10.0 and int(after.metrics.fallbacks[0]) == 1


def test_local_path_longer_than_four_sizes_is_walked_whole():
    """A 15x15 serpentine: a local goal 90+ steps away (past 4 * size) is reached in one move."""
    size = 15
    truth = np.full((size, size), W, np.int8)
    truth[1:14:2, 1:14] = F
    for i, r in enumerate(range(2, 13, 2)):
        truth[r, 13 if i % 2 == 0 else 1] = F
    known = truth.copy()
    known[13, 13] = U  # the only unknown cell: its FREE neighbour is the only frontier
    env = SwarmEnv(size=size, num_agents=1)
    params = env.default_params.replace(coverage=1.0)  # 96 of 97 FREE cells known: not explored
    state = env.new_maze(jax.random.key(0), params, jnp.asarray(truth), jnp.array([[1, 1]]))
    state = with_map(state, known, (1, 1))
    plan = reference.ReferencePlan(known, (1, 1))
    action = int(np.argmax([np.asarray(plan.field)[g[0] - 1 + 31, g[1] - 1 + 31] for g in plan.goal]))
    ref = reference.ReferenceSwarm(truth, [(1, 1)], coverage=1.0)
    ref.maps, ref.swarm = [known.copy()], known.copy()
    ref.turn(0, action)
    assert ref.metrics["steps"][0] > 4 * size
    _, after, rewards, _, _ = jax.jit(env.step)(jax.random.key(1), state, jnp.array([action]), params)
    assert tuple(np.asarray(after.agents.pos[0])) == ref.pos[0]
    assert int(after.metrics.steps[0]) == ref.metrics["steps"][0]
    np.testing.assert_array_equal(np.asarray(after.agents.map[0]), ref.maps[0])


def test_agent_starts_do_not_depend_on_k():
    """Agent i starts on the same cell of the same maze for every swarm size (fair comparisons)."""
    from mars_jax.envs import rollout

    runs = {}
    for k in (1, 2, 5):
        env = SwarmEnv(size=31, num_agents=k)
        runs[k] = rollout.new_mazes(env, jax.random.key(9), 6, env.default_params)
    for k in (2, 5):
        np.testing.assert_array_equal(runs[k].truth, runs[1].truth)
        np.testing.assert_array_equal(runs[k].agents.pos[:, :1], runs[1].agents.pos)
    np.testing.assert_array_equal(runs[5].agents.pos[:, :2], runs[2].agents.pos)
    assert len({tuple(p) for p in np.asarray(runs[5].agents.pos[0])}) > 1  # not all on one cell


@pytest.fixture(scope="module")
def partial_reset():
    """16 envs of 15x15 mazes mid-way (5 greedy decisions in), with the batched step and the
    single step compiled once."""
    env = ExplorationEnv(size=15)
    params = env.params_with_maze_bank(jax.random.key(0), 64, env.default_params.replace(max_rounds=50))
    b = 16
    _, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.key(1), b), params)
    batched = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    for t in range(5):
        greedy = state.plan.greedy_action[:, 0]
        _, state, *_ = batched(jax.random.split(jax.random.key(t), b), state, greedy, params)
    return env, params, state, batched, jax.jit(env.step)


def _leaves(tree):
    """A pytree's leaves as NumPy arrays (typed PRNG keys as their key data)."""
    plain = lambda x: jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x  # noqa: E731
    return [np.asarray(plain(x)) for x in jax.tree_util.tree_leaves(tree)]


@pytest.mark.parametrize(
    "ending",
    [(), (5,), (3, 11), (1, 2, 4, 6, 9, 15)],
    ids=["none", "one-not-item-0", "exactly-the-gathered-capacity", "more-than-it"],
)
def test_batched_step_with_a_partial_auto_reset(partial_reset, ending):
    """Under ``vmap`` the envs whose maze ends (here: truncated at ``max_rounds``) draw a new
    maze and the others go on: every leaf of the batched step's output equals that env's own
    step, bit for bit, for each branch of the reset's batching rule (16 envs gather 2). The
    bug it catches: the rule writing its unused gathered slots (a new maze in env 0)."""
    env, params, state, batched, single = partial_reset
    b = state.round.shape[0]
    ends = np.isin(np.arange(b), ending)
    state = state.replace(round=jnp.where(jnp.asarray(ends), params.max_rounds - 1, state.round))
    keys = jax.random.split(jax.random.key(9), b)
    action = state.plan.greedy_action[:, 0]
    out = batched(keys, state, action, params)
    info, after = out[4], out[1]
    np.testing.assert_array_equal(np.asarray(info["maze_done"]), ends)  # the premise
    for e in range(b):
        one = single(keys[e], jax.tree_util.tree_map(lambda x, e=e: x[e], state), action[e], params)
        for got, want in zip(_leaves(out), _leaves(one), strict=True):
            np.testing.assert_array_equal(got[e], want, err_msg=f"env {e}")
    rounds, before = np.asarray(after.round), np.asarray(state.round)
    np.testing.assert_array_equal(rounds, np.where(ends, 0, before + 1))
    same_maze = (np.asarray(after.truth) == np.asarray(state.truth)).all(axis=(1, 2))
    assert same_maze[~ends].all()  # the others keep their maze, their decisions counted on
    np.testing.assert_array_equal(np.asarray(after.metrics.decisions[:, 0])[ends], 0)
    assert (np.asarray(after.metrics.decisions[:, 0])[~ends] == 6).all()


def test_step_info_is_a_typed_record_read_like_a_dict(train_env, swarm_env):
    """``info`` is ``types.StepInfo`` (``SwarmInfo`` for a round): every field is read by name
    or as an attribute alike, an unknown name is a KeyError, ``as_dict`` holds every field."""
    from mars_jax.envs.types import StepInfo, SwarmInfo

    for (env, step), record in ((train_env, StepInfo), (swarm_env, SwarmInfo)):
        state, params = start(env, corridor_truth(), (22, 5))
        if isinstance(env, ExplorationEnv):
            state = env.with_plan(state)
        info = step(jax.random.key(1), state, jnp.asarray(13 if record is StepInfo else [13]), params)[-1]
        assert isinstance(info, record)
        fields = list(record.__dataclass_fields__)
        assert list(info.as_dict()) == fields
        for name in fields:
            chex.assert_trees_all_equal(info[name], getattr(info, name))
        with pytest.raises(KeyError):
            info["no_such_field"]


@pytest.mark.parametrize("k,comm_range", [(1, 10.0), (3, 10.0), (3, 3.0)], ids=["k1", "k3", "k3-near"])
def test_a_round_played_from_its_plans_equals_one_planned_in_turn(k, comm_range):
    """``SwarmEnv.with_plans``: the plans are each agent's ``local_plan`` (the ``vmap`` over
    agents it replaces, leaf for leaf), and a round played from them, with a policy that reads
    them (random feasible clusters), ends in the same state bit for bit as one planned in each
    turn, over 12 rounds of 6 envs; the state comes back without plans. With three agents a
    round-start plan is played unless a rendez-vous came first (range 10 on 31x31: often; range
    3: seldom, so most turns play their round-start plans)."""
    from mars_jax.envs import planners, policies

    env = SwarmEnv(size=31, num_agents=k, observation="features")
    params = env.default_params.replace(comm_range=comm_range)
    states = jax.vmap(lambda key: env.new_maze(key, params))(jax.random.split(jax.random.key(k), 6))
    policy = policies.random_feasible(env)

    def one(state, planned: bool):
        start = env.with_plans(state) if planned else state
        actions = policy(env.observe(start), start)
        return env.play_round(start, actions, params)[0]

    rounds = jax.jit(jax.vmap(lambda s, p=True: one(s, p)))
    plain = jax.jit(jax.vmap(lambda s: one(s, False)))
    plans = jax.jit(jax.vmap(env.with_plans))(states).plan
    by_vmap = jax.jit(jax.vmap(jax.vmap(lambda g, p: planners.local_plan(g, p, env.cfg))))(
        states.agents.map, states.agents.pos
    )
    chex.assert_trees_all_equal(plans, by_vmap)
    a = b = states
    for _ in range(12):
        a, b = rounds(a), plain(b)
        assert a.plan is None
        for x, y in zip(_leaves(a), _leaves(b), strict=True):
            np.testing.assert_array_equal(x, y)
    assert int(a.metrics.decisions.sum()) == 6 * 12 * k


def test_equal_envs_share_their_compiled_functions():
    """An env is its class and config: equal envs compare and hash alike and share compiled
    new_maze / reset / step, so a second env of a config compiles nothing."""
    a, b = SwarmEnv(size=15, num_agents=2), SwarmEnv(size=15, num_agents=2)
    assert a == b and hash(a) == hash(b) and a.step is b.step and a.reset is b.reset
    assert a != SwarmEnv(size=15, num_agents=3) and a.step is not SwarmEnv(size=15, num_agents=3).step
    one = ExplorationEnv(size=15)
    assert one != SwarmEnv(size=15) and one.step is not SwarmEnv(size=15).step  # the class counts
    # The shared step is the first env's and gives what the second's own would.
    params = b.default_params
    obs, state = b.reset(jax.random.key(0), params)
    out = b.step(jax.random.key(1), state, jnp.full(2, GREEDY, jnp.int32), params)
    own = jax.jit(SwarmEnv.step, static_argnums=0)(
        b, jax.random.key(1), state, jnp.full(2, GREEDY, jnp.int32), params
    )
    chex.assert_trees_all_equal(out, own)
