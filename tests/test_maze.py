import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mars_jax.testing import reference
from mars_jax.world import maps, maze


def _components(free: np.ndarray) -> int:
    """Number of 4-connected components of FREE cells (plain flood fill)."""
    seen = np.zeros_like(free)
    count = 0
    for r, c in zip(*np.nonzero(free)):
        if seen[r, c]:
            continue
        count += 1
        seen |= reference.bfs_distances(free, (r, c)) >= 0
    return count


@pytest.mark.parametrize("size", [15, 16, 51, 100])
def test_one_connected_component_and_wall_border(mazes, size):
    for grid in mazes(size, count=24):
        assert set(np.unique(grid)) == {maps.FREE, maps.WALL}
        assert _components(grid == maps.FREE) == 1
        border = np.concatenate([grid[0], grid[-1], grid[:, 0], grid[:, -1]])
        assert (border == maps.WALL).all()


def test_sizes_off_the_lattice_are_padded_with_wall():
    grid = np.asarray(maze.generate(jax.random.key(3), 16))
    lat = maze.lattice(16)
    assert lat.used == 15
    assert (grid[15:] == maps.WALL).all() and (grid[:, 15:] == maps.WALL).all()


def test_same_key_same_maze_and_keys_differ():
    a = maze.generate(jax.random.key(7), 31)
    b = maze.generate(jax.random.key(7), 31)
    c = maze.generate(jax.random.key(8), 31)
    assert (a == b).all()
    assert (a != c).any()


def test_batch_and_vmap_equal_single_calls():
    keys = jax.random.split(jax.random.key(11), 5)
    singles = np.stack([np.asarray(maze.generate(k, 15, loop_fraction=0.2)) for k in keys])
    batch = np.asarray(maze.generate_batch(keys, 15, loop_fraction=0.2))
    vmapped = np.asarray(jax.jit(jax.vmap(lambda k: maze.generate(k, 15, loop_fraction=0.2)))(keys))
    np.testing.assert_array_equal(batch, singles)
    np.testing.assert_array_equal(vmapped, singles)


@pytest.mark.parametrize("size", [15, 16, 51])
def test_equals_prims_algorithm_grown_from_the_centre(size):
    """Boruvka's tree is the one randomised Prim's grows from the centre on the same weights."""
    lat = maze.lattice(size)
    for seed in range(4):
        key = jax.random.key(seed)
        k_weights, _, _ = jax.random.split(key, 3)  # as maze.generate splits its key
        right, down = (np.asarray(w) for w in maze.edge_weights(k_weights, lat.n))
        open_r, open_d = reference.prim_tree(right, down)
        expected = reference.render(open_r, open_d, size)
        np.testing.assert_array_equal(np.asarray(maze.generate(key, size)), expected)


@pytest.mark.parametrize("width,thickness", [(1, 1), (2, 1), (3, 2)])
def test_corridor_width_and_wall_thickness(width, thickness):
    size = 40
    lat = maze.lattice(size, width, thickness)
    grid = np.asarray(maze.generate(jax.random.key(5), size, width, thickness))
    pitch = width + thickness
    v = lat.n * lat.n
    # A perfect maze: n*n cell blocks plus n*n - 1 opened walls, each width x thickness.
    assert (grid == maps.FREE).sum() == v * width * width + (v - 1) * width * thickness
    for i in range(lat.n):
        for j in range(lat.n):
            r, c = thickness + i * pitch, thickness + j * pitch
            assert (grid[r : r + width, c : c + width] == maps.FREE).all()  # the corridor cell
            corner = grid[r + width : r + pitch, c + width : c + pitch]
            assert (corner == maps.WALL).all()
            for wall in (
                grid[r : r + width, c + width : c + pitch],
                grid[r + width : r + pitch, c : c + width],
            ):
                assert len(np.unique(wall)) == 1  # a wall is opened whole or not at all
    assert _components(grid == maps.FREE) == 1


def test_loop_fraction_opens_that_share_of_the_remaining_walls():
    size, count = 101, 8
    lat = maze.lattice(size)
    v, e = lat.n * lat.n, lat.num_edges
    closed_by_tree = e - (v - 1)
    full = maze.generate_batch(jax.random.split(jax.random.key(0), count), size, loop_fraction=1.0)
    assert ((np.asarray(full) == maps.FREE).sum(axis=(1, 2)) == v + e).all()
    for fraction in (0.1, 0.5):
        grids = np.asarray(
            maze.generate_batch(jax.random.split(jax.random.key(1), count), size, loop_fraction=fraction)
        )
        extra = (grids == maps.FREE).sum(axis=(1, 2)) - (2 * v - 1)
        mean, sd = fraction * closed_by_tree, np.sqrt(closed_by_tree * fraction * (1 - fraction))
        assert np.all(np.abs(extra - mean) < 5 * sd), (extra, mean)


def test_large_size_works():
    grid = np.asarray(maze.generate(jax.random.key(0), 401))
    lat = maze.lattice(401)
    assert (grid == maps.FREE).sum() == 2 * lat.n * lat.n - 1


@pytest.mark.parametrize(
    "kwargs,needle",
    [
        (dict(size=14), "size"),
        (dict(size=50, width=0), "corridor width"),
        (dict(size=50, thickness=0), "wall thickness"),
        (dict(size=50, loop_fraction=-0.1), "maze: loop_fraction must be a number in"),
        (dict(size=50, loop_fraction=1.5), "maze: loop_fraction must be a number in"),
        (dict(size=15, width=7), "too small"),
        (dict(size=50.0), "integer"),
    ],
)
def test_bad_parameters_raise_value_error_naming_them(kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        maze.generate(jax.random.key(0), **kwargs)
    with pytest.raises(ValueError, match=needle):
        maze.generate_batch(jax.random.split(jax.random.key(0), 2), **kwargs)


def test_sample_free_cell_is_free_and_spread(mazes):
    grid = jnp.asarray(mazes(31, count=1)[0])
    cells = np.asarray(
        jax.vmap(maze.sample_free_cell, in_axes=(0, None))(jax.random.split(jax.random.key(0), 400), grid)
    )
    assert (np.asarray(grid)[cells[:, 0], cells[:, 1]] == maps.FREE).all()
    assert len({tuple(c) for c in cells}) > 100  # 421 free cells: far from a constant


def test_generate_does_not_retrace_across_keys_and_loop_fractions():
    maze.generate(jax.random.key(0), 15)
    before = maze._generate._cache_size()
    for seed, fraction in [(1, 0.0), (2, 0.5), (3, 1.0)]:
        maze.generate(jax.random.key(seed), 15, loop_fraction=fraction)
    assert maze._generate._cache_size() == before
