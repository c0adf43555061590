import jax
import jax.numpy as jnp
import numpy as np
import pytest
from grids import cells
from hypothesis import given, settings
from hypothesis import strategies as st

from mars_jax.testing import reference
from mars_jax.world import lattice, maps, maze, packing, paths

SHAPE = (23, 70)  # not a multiple of 32 wide: exercises the last packed word
BOUND = 200

bfs = jax.jit(jax.vmap(paths.bfs_distances, in_axes=(0, 0, None)), static_argnums=2)
nearest = jax.jit(jax.vmap(paths.nearest_target, in_axes=(0, 0, 0, None)), static_argnums=3)
path_of = jax.jit(jax.vmap(paths.shortest_path, in_axes=(0, 0, 0, None)), static_argnums=3)


def random_grids(seed, count=8, density=0.65):
    rng = np.random.default_rng(seed)
    free = rng.random((count, *SHAPE)) < density
    src = np.stack([rng.integers(0, SHAPE[0], count), rng.integers(0, SHAPE[1], count)], 1)
    free[np.arange(count), src[:, 0], src[:, 1]] = True
    return free, src.astype(np.int32), rng


@pytest.mark.parametrize("width", [1, 31, 32, 33, 70])
def test_pack_unpack_round_trip(width):
    mask = np.random.default_rng(width).random((3, width)) < 0.5
    words = packing.pack_rows(jnp.asarray(mask))
    assert words.shape == (3, packing.words_per_row(width)) and words.dtype == jnp.uint32
    np.testing.assert_array_equal(np.asarray(packing.unpack_rows(words, width)), mask)


def test_distances_on_a_hand_made_grid():
    free = (
        cells("""
        ...#.
        ##.#.
        .....
        .####
    """)
        == maps.FREE
    )
    d = np.asarray(paths.bfs_distances(jnp.asarray(free), jnp.array([0, 0]), 20))
    expected = np.array(
        [
            [0, 1, 2, -1, 8],
            [-1, -1, 3, -1, 7],
            [6, 5, 4, 5, 6],
            [7, -1, -1, -1, -1],
        ]
    )
    np.testing.assert_array_equal(d, expected)
    bounded = np.asarray(paths.bfs_distances(jnp.asarray(free), jnp.array([0, 0]), 5))
    np.testing.assert_array_equal(bounded, np.where(expected <= 5, expected, -1))


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_distances_equal_a_deque_bfs(seed):
    free, src, _ = random_grids(seed)
    for bound in (BOUND, 9):
        out = np.asarray(bfs(jnp.asarray(free), jnp.asarray(src), bound))
        for f, s, o in zip(free, src, out):
            np.testing.assert_array_equal(o, reference.bfs_distances(f, s, bound))


def test_distances_in_mazes_equal_a_deque_bfs(mazes):
    grids = mazes(51, count=8, loop_fraction=0.2)
    free = grids == maps.FREE
    src = np.asarray(
        jax.vmap(maze.sample_free_cell)(jax.random.split(jax.random.key(0), 8), jnp.asarray(grids))
    )
    out = np.asarray(bfs(jnp.asarray(free), jnp.asarray(src), 51 * 51))
    for f, s, o in zip(free, src, out):
        np.testing.assert_array_equal(o, reference.bfs_distances(f, s))


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([0.002, 0.02, 0.2]))
def test_nearest_target_is_a_nearest_target(seed, target_density):
    free, src, rng = random_grids(seed)
    target = rng.random(free.shape) < target_density
    found, cell, dist = (
        np.asarray(x) for x in nearest(jnp.asarray(free), jnp.asarray(target), jnp.asarray(src), BOUND)
    )
    for i in range(len(free)):
        ref_found, ref_cell, ref_dist = reference.nearest_target(free[i], target[i], src[i], BOUND)
        assert bool(found[i]) == ref_found
        assert int(dist[i]) == ref_dist
        if ref_found:
            assert tuple(cell[i]) == ref_cell
            full = reference.bfs_distances(free[i], src[i])
            reachable_targets = full[target[i] & free[i] & (full >= 0)]
            assert int(dist[i]) == reachable_targets.min()
            assert target[i][tuple(cell[i])] and full[tuple(cell[i])] == dist[i]


def test_nearest_target_respects_the_bound_and_source():
    free = jnp.ones((5, 12), bool)
    target = jnp.zeros((5, 12), bool).at[2, 11].set(True)
    assert not bool(paths.nearest_target(free, target, jnp.array([2, 0]), 10)[0])
    found, cell, dist = paths.nearest_target(free, target, jnp.array([2, 0]), 11)
    assert bool(found) and tuple(np.asarray(cell)) == (2, 11) and int(dist) == 11
    # A target under the agent is at distance 0; ties go to the first cell in row-major order.
    found, cell, dist = paths.nearest_target(free, target.at[2, 0].set(True), jnp.array([2, 0]), 11)
    assert int(dist) == 0 and tuple(np.asarray(cell)) == (2, 0)
    tie = jnp.zeros((5, 12), bool).at[3, 5].set(True).at[1, 5].set(True)
    _, cell, dist = paths.nearest_target(free, tie, jnp.array([2, 5]), 11)
    assert tuple(np.asarray(cell)) == (1, 5) and int(dist) == 1


def _check_path(free, src, dst, path, length, dist):
    n = int(length)
    assert n == dist
    cells = np.asarray(path)[: n + 1]
    assert tuple(cells[0]) == tuple(src) and tuple(cells[-1]) == tuple(dst)
    assert free[cells[:, 0], cells[:, 1]].all()
    assert (np.abs(np.diff(cells, axis=0)).sum(axis=1) == 1).all()  # 4-connected steps
    assert (np.asarray(path)[n + 1 :] == np.asarray(dst)).all()


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_shortest_path_is_connected_free_and_as_long_as_the_distance(seed):
    free, src, rng = random_grids(seed)
    dst = np.stack([rng.integers(0, SHAPE[0], len(free)), rng.integers(0, SHAPE[1], len(free))], 1).astype(
        np.int32
    )
    path, length, found = path_of(jnp.asarray(free), jnp.asarray(src), jnp.asarray(dst), BOUND)
    for i in range(len(free)):
        dist = reference.bfs_distances(free[i], src[i])[tuple(dst[i])]
        assert bool(found[i]) == (dist >= 0)
        if dist >= 0:
            _check_path(free[i], src[i], dst[i], path[i], length[i], dist)
        else:
            assert int(length[i]) == paths.UNREACHABLE


def test_shortest_path_in_a_maze(mazes):
    grid = mazes(51, count=1)[0]
    free = grid == maps.FREE
    a, b = (
        np.asarray(maze.sample_free_cell(k, jnp.asarray(grid))) for k in jax.random.split(jax.random.key(9))
    )
    path, length, found = paths.shortest_path(jnp.asarray(free), jnp.asarray(a), jnp.asarray(b), 51 * 51)
    assert bool(found)
    _check_path(free, a, b, path, length, reference.bfs_distances(free, a)[tuple(b)])


def test_local_distances_equal_bfs_inside_the_box(mazes):
    grids = mazes(51, count=4, loop_fraction=0.3)
    size, bound = 45, 80
    local = jax.jit(jax.vmap(paths.local_distances, in_axes=(0, 0, None, None)), static_argnums=(2, 3))
    src = np.asarray(
        jax.vmap(maze.sample_free_cell)(jax.random.split(jax.random.key(1), 4), jnp.asarray(grids))
    )
    out = np.asarray(local(jnp.asarray(grids == maps.FREE), jnp.asarray(src), size, bound))
    for grid, s, o in zip(grids, src, out):
        box = np.asarray(maps.crop(jnp.asarray(grid == maps.FREE), jnp.asarray(s), size, False))
        np.testing.assert_array_equal(o, reference.bfs_distances(box, (size // 2, size // 2), bound))
    # Boxes past the grid's edges and corners, and sources off the grid (nothing reachable).
    free = np.ones((20, 20), bool)
    for s in ([0, 19], [19, 0], [3, 3], [-1, 5], [5, 20], [-30, -30]):
        o = np.asarray(paths.local_distances(jnp.asarray(free), jnp.array(s, jnp.int32), 11, 30))
        box = np.asarray(maps.crop(jnp.asarray(free), jnp.array(s, jnp.int32), 11, False))
        want = reference.bfs_distances(box, (5, 5), 30) if box[5, 5] else np.full((11, 11), -1)
        np.testing.assert_array_equal(o, want)


def partly_known_mazes(seed, size, loops, count, rng, most):
    """``count`` mazes and maps of them that know each cell with a chance in [0.3, ``most``):
    (grids, known maps, their FREE cells)."""
    grids = np.asarray(
        maze.generate_batch(jax.random.split(jax.random.key(seed), count), size, loop_fraction=loops)
    )
    known = np.where(rng.random(grids.shape) < rng.uniform(0.3, most), grids, maps.UNKNOWN).astype(np.int8)
    return grids, known, known == maps.FREE


lattice_nearest = jax.jit(jax.vmap(lattice.nearest_target_lattice, in_axes=(0, 0, 0, None)), static_argnums=3)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([15, 16, 51]), st.sampled_from([0.0, 0.3]))
def test_lattice_nearest_target_equals_a_deque_bfs(seed, size, loops):
    """The maze-cell search gives exactly the plain BFS answer, sources on openings included."""
    rng = np.random.default_rng(seed)
    count = 8
    grids, known, free = partly_known_mazes(seed, size, loops, count, rng, 0.95)
    for i in range(count):  # every map needs a known FREE cell to stand on
        if not free[i].any():
            r, c = np.argwhere(grids[i] == maps.FREE)[0]
            known[i, r, c], free[i, r, c] = maps.FREE, True
    target = np.array(jax.vmap(maps.frontier)(jnp.asarray(known)))
    if rng.random() < 0.3:
        target |= rng.random(target.shape) < 0.02  # arbitrary targets too
    src = np.stack([np.argwhere(f)[rng.integers(len(np.argwhere(f)))] for f in free]).astype(np.int32)
    for bound in (size * size, int(rng.integers(0, 12))):
        out = [
            np.asarray(x)
            for x in lattice_nearest(jnp.asarray(free), jnp.asarray(target), jnp.asarray(src), bound)
        ]
        for i in range(count):
            ref_found, ref_cell, ref_dist = reference.nearest_target(free[i], target[i], src[i], bound)
            assert (bool(out[0][i]), int(out[2][i])) == (ref_found, ref_dist)
            assert tuple(out[1][i]) == (ref_cell if ref_found else tuple(src[i]))


local_grid = jax.jit(jax.vmap(paths.local_distances, in_axes=(0, 0, None, None)), static_argnums=(2, 3))
local_lattice = jax.jit(
    jax.vmap(lattice.local_distances_lattice, in_axes=(0, 0, None, None)), static_argnums=(2, 3)
)


@settings(max_examples=6, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([15, 16, 51]), st.sampled_from([0.0, 0.3]))
def test_lattice_local_distances_equal_the_grid_search(seed, size, loops):
    """The node search's box distances equal the grid search's on maps of 1-wide mazes (boxes
    past the grid's edge, odd and even corners, sources on openings, bounds that cut the search)
    and on maps off the lattice (the last two items: random open cells), which fall back."""
    rng = np.random.default_rng(seed)
    count = 8
    _, _, free = partly_known_mazes(seed, size, loops, count, rng, 1.0)
    free[-2:] |= rng.random(free[-2:].shape) < 0.3
    src = np.stack(
        [np.argwhere(f)[rng.integers(len(np.argwhere(f)))] if f.any() else np.array([0, 0]) for f in free]
    ).astype(np.int32)
    for box, bound in ((15, 100), (45, int(rng.integers(1, 40)))):
        want = local_grid(jnp.asarray(free), jnp.asarray(src), box, bound)
        got = local_lattice(jnp.asarray(free), jnp.asarray(src), box, bound)
        np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_trace_field_is_the_shortest_path_batched_and_single(mazes):
    """Traced back through a BFS field, the path is ``shortest_path``'s (same preference), for
    a batch of goals near and far (one unreachable: the goal repeated), and one goal alone."""
    grid = mazes(21, count=1, loop_fraction=0.3)[0]
    free = jnp.asarray(grid == maps.FREE)
    src = np.argwhere(grid == maps.FREE)[0].astype(np.int32)
    field = np.asarray(paths.bfs_distances(free, jnp.asarray(src), 400))
    reach = np.argwhere(field >= 0)
    order = np.argsort(field[field >= 0], kind="stable")
    goals = np.concatenate([reach[order[:: max(1, len(order) // 9)]], [[0, 0]]]).astype(np.int32)
    max_len = int(field.max()) + 3
    traced = np.asarray(
        jax.vmap(paths.trace_field, in_axes=(None, 0, None))(jnp.asarray(field), jnp.asarray(goals), max_len)
    )
    for goal, path in zip(goals, traced):
        if field[tuple(goal)] < 0:
            np.testing.assert_array_equal(path, np.broadcast_to(goal, path.shape))
            continue
        want, length, found = paths.shortest_path(free, jnp.asarray(src), jnp.asarray(goal), max_len)
        assert bool(found) and int(length) == field[tuple(goal)]
        np.testing.assert_array_equal(path, np.asarray(want))
    far = goals[-2]
    np.testing.assert_array_equal(
        np.asarray(paths.trace_field(jnp.asarray(field), jnp.asarray(far), max_len)), traced[-2]
    )
    # An int16 field (as the local plan's) and a buffer shorter than the far paths: the first
    # max_len + 1 cells of the same path.
    short = 5
    cut = jax.vmap(paths.trace_field, in_axes=(None, 0, None))(
        jnp.asarray(field.astype(np.int16)), jnp.asarray(goals), short
    )
    for goal, path, whole in zip(goals, np.asarray(cut), traced):
        if field[tuple(goal)] >= 0:
            np.testing.assert_array_equal(path, whole[: short + 1])


def test_local_fields_are_int16_and_refuse_bounds_past_them(mazes):
    grid = jnp.asarray(mazes(15, count=1)[0] == maps.FREE)
    src = jnp.asarray(np.argwhere(np.asarray(grid))[0], jnp.int32)
    for local in (paths.local_distances, lattice.local_distances_lattice):
        field = local(grid, src, 9, 10**6)  # a bound past the box's 80 steps changes nothing
        assert field.dtype == paths.FIELD_DTYPE
        box = np.asarray(maps.crop(grid, src, 9, False))
        np.testing.assert_array_equal(np.asarray(field), reference.bfs_distances(box, (4, 4), 10**6))
        with pytest.raises(ValueError, match="distances up to 16383"):
            local(grid, src, 129, 20000)


def test_queries_do_not_retrace():
    import chex

    @jax.jit
    @chex.assert_max_traces(n=1)
    def query(free, target, src):
        return paths.nearest_target(free, target, src, 30), paths.shortest_path(free, src, src, 30)

    free, src, rng = random_grids(3)
    for i in range(4):
        target = jnp.asarray(rng.random(free.shape[1:]) < 0.1)
        query(jnp.asarray(free[i]), target, jnp.asarray(src[i]))
    fn = paths._batched(paths._nearest_core, 30)
    paths.nearest_target(jnp.asarray(free[0]), jnp.asarray(free[0]), jnp.asarray(src[0]), 30)
    before = fn._cache_size()
    assert before >= 1
    for i in range(4):
        paths.nearest_target(jnp.asarray(free[i]), jnp.asarray(free[i]), jnp.asarray(src[i]), 30)
    assert fn._cache_size() == before  # same shapes, same compiled function
