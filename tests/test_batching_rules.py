"""The batch-level rules (``batching.where_needed``, ``walking.walk``, ``rendezvous.rendezvous``,
``planners.greedy_global`` under ``jax.vmap``) give every item exactly its own result."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mars_jax.envs import planners, rendezvous, rollout, walking
from mars_jax.envs.base import GREEDY
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.world import maps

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
    walk = lambda *a: walking.walk(*a, env.cfg, count_own)  # noqa: E731
    batched = jax.jit(jax.vmap(walk))(*args)
    single = jax.jit(walk)
    for i in range(B):
        one = single(*(x[i] for x in args))
        for name, got, want in zip(walking.Walk._fields, batched, one):
            np.testing.assert_array_equal(np.asarray(got[i]), np.asarray(want), err_msg=f"item {i}: {name}")


def test_a_large_batch_walks_in_shorter_prefixes_to_the_same_maps(mid_exploration):
    """A batch of ``LARGE_BATCH`` walks its longest walks in prefixes down to ``MIN_TIER_LARGE``
    items: the 40 items plus 24 of them again walk as the 40 do (each item has its own maps).
    With ``one_map`` (one agent, whose map is the swarm map, as here) the walk merges into the
    swarm map only and hands back a copy of it as the agent's map: the same result."""
    env, states, plans = mid_exploration
    args = walk_inputs(env, states, plans, np.random.default_rng(2))
    np.testing.assert_array_equal(np.asarray(args[1]), np.asarray(args[3]))  # G_1 is U
    extra = walking.LARGE_BATCH - B
    large = tuple(jnp.concatenate([x, x[:extra]]) for x in args)
    walk = jax.jit(jax.vmap(lambda *a: walking.walk(*a, env.cfg)))
    small, big = walk(*args), walk(*large)
    for name, got, want in zip(walking.Walk._fields, big, small):
        np.testing.assert_array_equal(np.asarray(got[:B]), np.asarray(want), err_msg=name)
        np.testing.assert_array_equal(np.asarray(got[B:]), np.asarray(want[:extra]), err_msg=name)
    one_map = jax.jit(jax.vmap(lambda *a: walking.walk(*a, env.cfg, one_map=True)))(*large)
    assert int(np.asarray(big.new).sum()) > 0
    for name, got, want in zip(walking.Walk._fields, one_map, big):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want), err_msg=f"one_map: {name}")
    stack = jnp.stack([args[1][0], args[1][0]])
    with pytest.raises(ValueError, match="one_map is for one agent, got 2 maps"):
        walking.walk(
            *(x[0] for x in args[:1]),
            stack,
            jnp.stack([args[2][0]] * 2),
            args[3][0],
            args[4][0],
            args[5][0],
            env.cfg,
            agent=0,
            one_map=True,
        )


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


@pytest.mark.parametrize(
    "needing",
    [(), (0, 7, 14), (0, 7, 14, 21, 28), (3,), (1, 2, 3, 4, 5), (9, 17, 26, 33, 39), (0, 7, 14, 21, 28, 35)]
    + [tuple(range(1, B)), tuple(range(B))],
)
def test_where_needed_with_unbatched_arguments(needing):
    """Items that need ``fn`` get it, the others the fallback, for each of the rule's three
    branches (none, gathered into 40 // 8 = 5, all); an unbatched argument (a table) stays
    unbatched and a batched one is gathered with the items. The needing sets include ones
    without item 0 (the gathered branch's unused slots point there: a rule that wrote them
    would hand item 0 ``fn``'s result) and ones that fill the 5 gathered slots exactly."""
    from mars_jax.world import batching

    table = jnp.arange(12.0).reshape(3, 4)
    x = jnp.arange(B, dtype=jnp.float32)
    need = jnp.zeros(B, bool).at[jnp.asarray(needing, jnp.int32)].set(True)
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


def test_where_needed_fine_branch_in_a_large_batch():
    """With ``fine`` a batch of ``FINE_BATCH`` (256) has gathered branches of 8 and 32 items:
    each needing count (none, a few, 8 exactly, one over, 32 exactly, one over) gets exactly
    the per-item results, with and without item 0 (the unused slots point there)."""
    from mars_jax.world import batching

    n = batching.FINE_BATCH
    fine, coarse = n // batching.FINE_FRACTION, n // batching.COMPACT_FRACTION
    x = jnp.arange(n, dtype=jnp.float32)
    fn = lambda v: jnp.stack([v * 2.0, v + 1.0])  # noqa: E731
    rule = jax.jit(jax.vmap(lambda nd, f, v: batching.where_needed(fn, nd, f, v, fine=True)))
    rng = np.random.default_rng(0)
    for count in (0, 3, fine, fine + 1, coarse, coarse + 1, n):
        for with_zero in (False, True):
            picked = rng.choice(np.arange(1, n), count, replace=False) if count < n else np.arange(n)
            if with_zero and count and count < n:
                picked[0] = 0
            need = np.zeros(n, bool)
            need[picked] = True
            out = np.asarray(rule(jnp.asarray(need), -jnp.ones((n, 2)), x))
            want = np.where(need[:, None], np.stack([np.arange(n) * 2.0, np.arange(n) + 1.0], 1), -1.0)
            np.testing.assert_array_equal(out, want, err_msg=f"{count} needing")


@pytest.mark.parametrize("stride", [1, 3, 4])
def test_walk_past_the_looked_up_head_equals_the_reference(stride):
    """Long walks (global paths) with a short ``path_bound``, so most stops lie past the head
    whose scanned cells the walk looks up; some path cells were scanned from before. Each maze's
    path is walked whole and cut at 0, head - 1, head, the first stride multiple past the head
    and one more (24 items: two tiers). The maps, counts and scanned cells equal a plain walk
    that scans every stop."""
    from mars_jax.testing import reference
    from mars_jax.world import maze, paths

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
    got = jax.jit(jax.vmap(lambda *a: walking.walk(*a, cfg, True)))(*args)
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


FAR = np.array([[0, 0], [0, 7], [7, 0], [7, 7], [14, 14]], np.int32)  # every pair >= 7 apart


def pairwise_union(agent_maps, pos, comm_range):
    """The rendez-vous by a plain double loop: [n, k, L, L] maps after, and the pairs that met."""
    out, met = np.empty_like(agent_maps), 0
    for e in range(agent_maps.shape[0]):
        for i in range(agent_maps.shape[1]):
            out[e, i] = maps.UNKNOWN
            for j in range(agent_maps.shape[1]):
                if np.sum((pos[e, i] - pos[e, j]) ** 2) <= comm_range[e] ** 2:
                    out[e, i] = np.maximum(out[e, i], agent_maps[e, j])
                    met += j != i
    return out, met


@pytest.mark.parametrize("n, meeting", [(16, 16), (40, 40), (3, 3), (40, 13), (16, 0)], ids=str)
def test_rendezvous_equals_the_pairwise_union(n, meeting):
    """Each agent's map after the exchange is the union (max) of the maps of the agents within
    range of it, taken before the exchange (a plain double loop), batched over envs (the
    batching rule's chunks of batch // 8 envs: several, one, a partial last one; none when no
    env meets) and unbatched. The first ``meeting`` envs have random positions, the others
    keep their agents apart."""
    rng = np.random.default_rng(n + meeting)
    k, size = 5, 15
    agent_maps = rng.integers(0, 3, (n, k, size, size)).astype(np.int8)
    pos = np.broadcast_to(FAR, (n, k, 2)).copy()
    pos[:meeting] = rng.integers(0, size, (meeting, k, 2))
    pos[: meeting // 4, 1] = pos[: meeting // 4, 0] + np.array([3, 4])  # exactly 5 apart: in range
    pos[meeting // 4 : meeting // 2, 1] = pos[meeting // 4 : meeting // 2, 0] + np.array([3, 5])  # not
    got = np.asarray(jax.jit(jax.vmap(rendezvous.rendezvous, in_axes=(0, 0, None)))(agent_maps, pos, 5.0))
    want, met = pairwise_union(agent_maps, pos, np.full(n, 5.0))
    for e in range(n):
        np.testing.assert_array_equal(got[e], want[e], err_msg=f"env {e}")
    assert (met == 0) == (meeting == 0)
    envs_met = int(
        sum((pairwise_union(agent_maps[e : e + 1], pos[e : e + 1], [5.0])[1] > 0) for e in range(n))
    )
    if (n, meeting) == (40, 13):  # 5 envs a chunk: the last chunk is partial
        assert envs_met % max(1, n // rendezvous.RENDEZVOUS_FRACTION) != 0
    if meeting // 4:  # the pairs 5 apart met
        m = meeting // 4
        assert (got[:m, 0] >= np.maximum(agent_maps[:m, 0], agent_maps[:m, 1])).all()
    one = jax.jit(rendezvous.rendezvous)(agent_maps[0], pos[0], 5.0)
    np.testing.assert_array_equal(np.asarray(one), got[0])


@pytest.mark.parametrize("in_axes", [(0, 0, 0), (None, 0, 0), (0, None, 0)], ids=str)
def test_rendezvous_batching_rule_takes_any_batched_arguments(in_axes):
    """The rule broadcasts what is not batched: per-env ranges, one map stack for every env,
    one set of positions for every env; and a vmap of a vmap (two batch axes) gives the same."""
    rng = np.random.default_rng(7)
    n, k, size = 12, 5, 15
    agent_maps = rng.integers(0, 3, (n, k, size, size)).astype(np.int8)
    pos = rng.integers(0, size, (n, k, 2)).astype(np.int32)
    ranges = rng.choice([0.5, 4.0, 20.0], n).astype(np.float32)
    args = [agent_maps, pos, ranges]
    args = [x if ax == 0 else x[0] for x, ax in zip(args, in_axes)]
    got = np.asarray(jax.jit(jax.vmap(rendezvous.rendezvous, in_axes=in_axes))(*args))
    full = [x if ax == 0 else np.broadcast_to(x, (n, *x.shape)) for x, ax in zip(args, in_axes)]
    want, met = pairwise_union(*full)
    np.testing.assert_array_equal(got, want)
    assert met > 0
    nested = jax.jit(jax.vmap(jax.vmap(rendezvous.rendezvous, in_axes=in_axes), in_axes=in_axes))
    twice = [x.reshape(3, 4, *x.shape[1:]) if ax == 0 else x for x, ax in zip(args, in_axes)]
    np.testing.assert_array_equal(np.asarray(nested(*twice)).reshape(want.shape), want)


@pytest.mark.parametrize("size", [8, 15, 21, 31])
def test_patch_windows_read_and_write_as_a_crop(size):
    """The walk's windows (``walking._read`` / ``_centred`` / ``_windowed`` / ``_write``) on grids
    smaller than, as large as and larger than the LiDAR patch, at cells on every border: the
    centred patch equals ``lidar.patch`` (WALL off the grid), and writing a patch back through
    its window changes exactly the patch's cells on the grid (off-grid cells dropped)."""
    from mars_jax.world import lidar

    rng = np.random.default_rng(size)
    n = 24
    grids = rng.integers(0, 3, (n, size, size)).astype(np.int8)
    cells = rng.integers(0, size, (n, 2)).astype(np.int32)
    cells[:4] = [[0, 0], [size - 1, size - 1], [0, size - 1], [size // 2, size // 2]]
    who = rng.permutation(n)[: n - 4].astype(np.int32)  # distinct items, not in order
    r = lidar.ray_table().radius
    at = walking._window_at(jnp.asarray(cells[: n - 4]), 2 * r + 1, (size, size))
    lead = jnp.asarray(who)[:, None]
    patches = np.asarray(walking._centred(walking._read(jnp.asarray(grids), lead, at), at, maps.WALL))
    patches_new = rng.integers(3, 6, patches.shape).astype(np.int8)  # codes no grid holds
    windows = walking._windowed(jnp.asarray(patches_new), at, -1)
    old = walking._read(jnp.asarray(grids), lead, at)
    written = np.asarray(walking._write(jnp.asarray(grids), lead, at, jnp.where(windows < 0, old, windows)))
    want = grids.copy()
    for m, (item, cell) in enumerate(zip(who, cells[: n - 4])):
        crop = np.asarray(lidar.patch(jnp.asarray(grids[item]), jnp.asarray(cell), r))
        np.testing.assert_array_equal(patches[m], crop, err_msg=f"patch {m}")
        for a in range(2 * r + 1):
            for b in range(2 * r + 1):
                y, x = cell[0] - r + a, cell[1] - r + b
                if 0 <= y < size and 0 <= x < size:
                    want[item, y, x] = patches_new[m, a, b]
    np.testing.assert_array_equal(written, want)


def test_walk_in_a_stack_equals_the_walk_of_its_agent(mid_exploration):
    """``walking.walk(..., agent=i)`` on the swarm's stacks walks agent i's maps exactly as the
    plain walk does on them and leaves the other agents' maps as they were."""
    env, states, plans = mid_exploration
    truth, own, scanned, swarm, path, steps = walk_inputs(env, states, plans, np.random.default_rng(2))
    k = 3
    stack = jnp.stack([jnp.roll(own, j, axis=0) for j in range(k)], 1)  # [B, k, L, L]
    scanned_stack = jnp.stack([jnp.roll(scanned, j, axis=0) for j in range(k)], 1)
    agent = jnp.arange(B, dtype=jnp.int32) % k
    cfg = env.cfg
    stacked = jax.jit(jax.vmap(lambda t, m, s, i, u, p, n: walking.walk(t, m, s, u, p, n, cfg, True, i)))
    got = stacked(truth, stack, scanned_stack, agent, swarm, path, steps)
    mine = lambda x: x[jnp.arange(B), agent]  # noqa: E731
    plain = jax.jit(jax.vmap(lambda *a: walking.walk(*a, cfg, True)))
    want = plain(truth, mine(stack), mine(scanned_stack), swarm, path, steps)
    np.testing.assert_array_equal(np.asarray(mine(got.agent_map)), np.asarray(want.agent_map))
    np.testing.assert_array_equal(np.asarray(mine(got.scanned)), np.asarray(want.scanned))
    for name in ("swarm_map", "new", "new_free", "new_own"):
        np.testing.assert_array_equal(np.asarray(getattr(got, name)), np.asarray(getattr(want, name)), name)
    others = np.arange(k)[None, :] != np.asarray(agent)[:, None]
    np.testing.assert_array_equal(np.asarray(got.agent_map)[others], np.asarray(stack)[others])
    np.testing.assert_array_equal(np.asarray(got.scanned)[others], np.asarray(scanned_stack)[others])
    assert int(jnp.sum(want.new_own)) > 0  # the walks found something
