"""The batch-level rules (``batching.where_needed``, ``moves.walk``, ``moves.rendezvous``,
``planners.greedy_global`` under ``jax.vmap``) give every item exactly its own result."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mars_jax import maps, moves, planners, rollout
from mars_jax.env import GREEDY, SwarmEnv

B = 40  # items: the walk's tiers run 40, 20, 10 (MIN_TIER 8); the planner's compact branch holds 5


@pytest.fixture(scope="module")
def mid_exploration():
    """40 mazes of 31x31, a few greedy rounds in: agents' maps, cells and local plans."""
    env = SwarmEnv(size=31, num_agents=1)
    params = env.default_params
    states = rollout.new_mazes(env, jax.random.key(0), B, params)
    play = jax.jit(jax.vmap(env.play_round, in_axes=(0, None, None)))
    for _ in range(6):
        states = play(states, jnp.array([GREEDY]), params)[0]
    cfg = env.cfg
    grid, pos = states.agents.map[:, 0], states.agents.pos[:, 0]
    plans = jax.vmap(lambda g, p: planners.local_plan(g, p, cfg))(grid, pos)
    return env, states, plans


def walk_inputs(env, states, plans, rng):
    """Paths to random feasible cluster goals (lengths spread over 0..bound), so the tiers differ."""
    cfg = env.cfg
    choice = np.array([rng.choice(np.flatnonzero(f)) for f in np.asarray(plans.feasible)])
    goals = np.asarray(plans.goal)[np.arange(B), choice]
    path, steps = jax.vmap(lambda pl, g: planners.local_path(pl, g, cfg))(plans, jnp.asarray(goals))
    a = states.agents
    return states.truth, a.map[:, 0], a.scanned[:, 0], states.swarm_map, path, steps


@pytest.mark.parametrize("count_own", [False, True])
@pytest.mark.parametrize("seed", [0, 1])
def test_batched_walk_equals_each_items_walk(mid_exploration, seed, count_own):
    env, states, plans = mid_exploration
    args = walk_inputs(env, states, plans, np.random.default_rng(seed))
    assert len(set(np.asarray(args[-1]).tolist())) > 3  # walks of several lengths
    # Another agent's map as the "own" map, so that own-map and swarm counts differ.
    args = (args[0], jnp.roll(args[1], 1, axis=0), *args[2:])
    walk = lambda *a: moves.walk(*a, env.cfg, count_own)  # noqa: E731
    batched = jax.jit(jax.vmap(walk))(*args)
    single = jax.jit(walk)
    for i in range(B):
        one = single(*(x[i] for x in args))
        for name, got, want in zip(moves.Walk._fields, batched, one):
            np.testing.assert_array_equal(np.asarray(got[i]), np.asarray(want), err_msg=f"item {i}: {name}")


@pytest.mark.parametrize("searching", [0, 3, 5, 6, B], ids=lambda n: f"{n}-searching")
def test_global_planner_unchanged_when_only_some_agents_search(mid_exploration, searching):
    """No item, a few (gathered into an eighth of the batch), just over that, or all search."""
    env, states, _ = mid_exploration
    grid, pos = states.agents.map[:, 0], states.agents.pos[:, 0]
    picked = np.zeros(B, bool)
    picked[np.random.default_rng(searching).choice(B, searching, replace=False)] = True
    source = jnp.where(jnp.asarray(picked)[:, None], pos, -1)
    search = lambda g, p: planners.greedy_global(g, p, env.cfg)  # noqa: E731
    batched = jax.jit(jax.vmap(search))(grid, source)
    single = jax.jit(search)
    for i in range(B):
        one = single(grid[i], source[i])
        for got, want in zip(batched, one):
            np.testing.assert_array_equal(np.asarray(got[i]), np.asarray(want), err_msg=f"item {i}")
    found = np.asarray(batched[2])
    assert (found <= picked).all() and found[picked].any() == (searching > 0)


@pytest.mark.parametrize("needing", [0, 3, 5, 6, 40])
def test_where_needed_with_unbatched_arguments(needing):
    """Items that need ``fn`` get it, the others the fallback, for each of the rule's three
    branches (none, gathered into 40 // 8 = 5, all); an unbatched argument (a table) stays
    unbatched and a batched one is gathered with the items."""
    from mars_jax import batching

    table = jnp.arange(12.0).reshape(3, 4)
    x = jnp.arange(B, dtype=jnp.float32)
    need = jnp.zeros(B, bool).at[jnp.arange(needing) * 7 % B].set(True)
    fallback = -jnp.ones((B, 4))
    fn = lambda t, v: t[1] * v + t[2]  # noqa: E731
    out = jax.jit(jax.vmap(lambda n, f, v: batching.where_needed(fn, n, f, table, v), in_axes=(0, 0, 0)))(
        need, fallback, x
    )
    want = np.where(
        np.asarray(need)[:, None],
        np.asarray(table[1])[None] * np.asarray(x)[:, None] + np.asarray(table[2]),
        -1.0,
    )
    np.testing.assert_array_equal(np.asarray(out), want)


@pytest.mark.parametrize("stride", [1, 3, 4])
def test_walk_past_the_looked_up_head_equals_the_reference(stride):
    """Long walks (global paths) with a short ``path_bound``, so most stops lie past the head
    whose scanned cells the walk looks up; some path cells were scanned from before. Each maze's
    path is walked whole and cut at 0, head - 1, head, the first stride multiple past the head
    and one more (24 items: two tiers). The maps, counts and scanned cells equal a plain walk
    that scans every stop."""
    from mars_jax import maze, paths
    from mars_jax.testing import reference

    size, mazes = 31, 4
    cfg = dataclasses.replace(SwarmEnv(size=size).cfg, path_bound=7, scan_stride=stride)
    head = cfg.path_bound + 1
    tail0 = -(-head // stride) * stride
    rng = np.random.default_rng(stride)
    keys = jax.random.split(jax.random.key(stride), mazes)
    truths = np.asarray(maze.generate_batch(keys, size, loop_fraction=0.1))
    items = []
    for t in truths:
        free = np.argwhere(t == maps.FREE)
        a = free[rng.integers(len(free))]
        far = reference.bfs_distances(t == maps.FREE, tuple(a))
        z = np.unravel_index(np.argmax(far), far.shape)  # the farthest cell: a long global path
        path, length, found = paths.shortest_path(jnp.asarray(t == maps.FREE), a, z, size * size)
        assert bool(found) and int(length) > 3 * cfg.path_bound
        path = np.asarray(path)
        # Cells scanned from earlier (never the start: a walk of 0 steps must leave it unmarked).
        before = rng.choice(np.arange(1, int(length) + 1), size=int(length) // 3, replace=False)
        own = np.zeros_like(t)
        scanned = np.zeros(t.shape, np.uint8)
        for c in path[before]:
            reference.lidar_reveal(own, t, tuple(c))
            scanned[tuple(c)] = 1
        other = reference.lidar_reveal(np.zeros_like(t), t, tuple(free[0]))  # a teammate's scan
        for steps in (int(length), 0, head - 1, head, tail0, tail0 + 1):
            items.append((t, own, scanned, np.maximum(own, other), path, steps))
    args = [jnp.asarray(np.stack(x)) for x in zip(*items)]
    got = jax.jit(jax.vmap(lambda *a: moves.walk(*a, cfg, True)))(*args)
    for i, (t, own_before, scanned, swarm, path, steps) in enumerate(items):
        own, scanned = own_before.copy(), scanned.copy()
        for s in range(1, steps + 1):
            if s % stride == 0 or s == steps:
                reference.lidar_reveal(own, t, tuple(path[s]))
                scanned[tuple(path[s])] = 1
        merged = np.maximum(swarm, own)
        fresh = (merged != maps.UNKNOWN) & (swarm == maps.UNKNOWN)
        np.testing.assert_array_equal(np.asarray(got.agent_map[i]), own, err_msg=f"item {i}")
        np.testing.assert_array_equal(np.asarray(got.swarm_map[i]), merged, err_msg=f"item {i}")
        np.testing.assert_array_equal(np.asarray(got.scanned[i]), scanned, err_msg=f"item {i}")
        assert int(got.new[i]) == int(fresh.sum())
        assert int(got.new_free[i]) == int((fresh & (merged == maps.FREE)).sum())
        assert int(got.new_own[i]) == int(((own != maps.UNKNOWN) & (own_before == maps.UNKNOWN)).sum())


def test_rendezvous_equals_the_pairwise_union():
    """Each agent's map after the exchange is the union (max) of the maps of the agents within
    range of it, taken before the exchange (a plain double loop), batched over envs."""
    rng = np.random.default_rng(0)
    n, k, size = 16, 5, 15
    agent_maps = rng.integers(0, 3, (n, k, size, size)).astype(np.int8)
    pos = rng.integers(0, size, (n, k, 2)).astype(np.int32)
    pos[:4, 1] = pos[:4, 0] + np.array([3, 4])  # exactly 5 cells apart: in range
    pos[4:8, 1] = pos[4:8, 0] + np.array([3, 5])  # sqrt(34) > 5: not
    got = np.asarray(jax.jit(jax.vmap(moves.rendezvous, in_axes=(0, 0, None)))(agent_maps, pos, 5.0))
    for e in range(n):
        for i in range(k):
            want = np.full((size, size), maps.UNKNOWN, np.int8)
            for j in range(k):
                if np.sum((pos[e, i] - pos[e, j]) ** 2) <= 25:
                    want = np.maximum(want, agent_maps[e, j])
            np.testing.assert_array_equal(got[e, i], want, err_msg=f"env {e}, agent {i}")
    assert (got[:4, 0] >= np.maximum(agent_maps[:4, 0], agent_maps[:4, 1])).all()  # the pair 5 apart met
