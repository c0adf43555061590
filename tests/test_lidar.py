import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mars_jax.testing import reference
from mars_jax.world import lidar, maps, maze

F, W = maps.FREE, maps.WALL

scan = jax.jit(lidar.scan)
scan_many = jax.jit(jax.vmap(lidar.scan, in_axes=(None, 0)))


def corridor(length=30, row=5, height=11):
    grid = np.full((height, length), W, np.int8)
    grid[row, 1:-1] = F
    return grid


def test_straight_corridor_is_revealed_to_range():
    grid = corridor()
    out = np.asarray(scan(jnp.asarray(grid), jnp.array([5, 2])))
    free = set(zip(*np.nonzero(out == F)))
    assert free == {(5, c) for c in range(1, 13)}  # offsets -1 .. +10 along the corridor
    assert out[5, 0] == W  # the end wall is seen
    assert out[5, 13] == maps.UNKNOWN  # 11 cells away: beyond range 10
    assert out[4, 2] == W and out[6, 2] == W  # side walls next to the agent
    assert out[3, 2] == maps.UNKNOWN  # behind the side wall


def test_a_wall_stops_the_ray():
    grid = corridor()
    grid[5, 6] = W
    out = np.asarray(scan(jnp.asarray(grid), jnp.array([5, 2])))
    assert out[5, 6] == W
    assert (out[5, 7:] == maps.UNKNOWN).all()
    assert set(zip(*np.nonzero(out == F))) == {(5, c) for c in range(1, 6)}


def test_corner_hides_the_far_arm():
    # An L-shaped corridor: row 5 from col 1 to col 8, then column 8 down to row 18.
    grid = np.full((20, 12), W, np.int8)
    grid[5, 1:9] = F
    grid[5:19, 8] = F
    at_corner = np.asarray(scan(jnp.asarray(grid), jnp.array([5, 8])))
    assert set(zip(*np.nonzero(at_corner == F))) == {(5, c) for c in range(1, 9)} | {
        (r, 8) for r in range(5, 16)
    }
    in_arm = np.asarray(scan(jnp.asarray(grid), jnp.array([5, 2])))
    assert in_arm[5, 8] == F and in_arm[6, 8] == maps.UNKNOWN  # round the corner stays unknown


def test_open_room_reveals_a_disc():
    grid = np.full((41, 41), F, np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = W
    out = np.asarray(scan(jnp.asarray(grid), jnp.array([20, 20])))
    rr, cc = np.mgrid[:41, :41]
    dist = np.hypot(rr - 20, cc - 20)
    assert (out[dist <= 6] == F).all()  # rays are dense enough to cover the near disc
    assert (out[dist > 10.8] == maps.UNKNOWN).all()  # nothing beyond range (cell corners)
    assert (out != W).all()


@pytest.mark.parametrize("size", [5, 12, 30])
def test_outside_the_grid_reads_as_wall(size):
    """A scan of a grid without border walls is the scan of the same grid inside a ring of
    WALL, cropped back, for agents in corners, on edges and inside; in the ringed grid the
    rays do reach the ring. The bugs it catches: the patch filled with FREE off the grid (its
    cells there are WALL), a merge that wraps around or writes across the edge."""
    rng = np.random.default_rng(size)
    grid = np.where(rng.random((size, size)) < 0.2, W, F).astype(np.int8)
    cells = [(0, 0), (0, size - 1), (size - 1, 0), (size - 1, size - 1), (0, size // 2), (size // 2, 1)]
    ringed = np.pad(grid, 1, constant_values=W)
    for r, c in cells:
        grid[r, c] = ringed[r + 1, c + 1] = F
    for r, c in cells:
        out = np.asarray(scan(jnp.asarray(grid), jnp.array([r, c])))
        inside = np.asarray(scan(jnp.asarray(ringed), jnp.array([r + 1, c + 1])))
        np.testing.assert_array_equal(out, inside[1:-1, 1:-1], err_msg=f"{(r, c)}")
        ring = np.ones_like(inside, bool)
        ring[1:-1, 1:-1] = False
        assert (inside[ring] == W).any()  # some ray went to the edge and met the wall there
        assert (out != W).sum() > 0 and out[r, c] == F
    # An open 5x5 from its corner: everything is seen. The scan's patch shows the cells just
    # off the grid as WALL (the rays stop there) and nothing else off it; the map drops them.
    open_grid = jnp.full((5, 5), F, jnp.int8)
    assert (np.asarray(scan(open_grid, jnp.array([0, 0]))) == F).all()
    local = np.asarray(lidar.scan_patch(open_grid, jnp.array([0, 0])))
    p = local.shape[0] // 2
    off = np.ones_like(local, bool)
    off[p : p + 5, p : p + 5] = False
    assert set(np.unique(local[off])) == {maps.UNKNOWN, W}
    assert local[p - 1, p] == W and local[p, p - 1] == W
    np.testing.assert_array_equal(local[p : p + 5, p : p + 5], F)


def _ray_hits_cell(angle, cell, origin):
    """Midpoint of the chord a ray cuts through ``cell`` (None if it misses), grid coordinates."""
    dy, dx = math.sin(angle), math.cos(angle)
    oy, ox = origin[0] + 0.5, origin[1] + 0.5
    lo, hi = 0.0, math.inf
    for o, d, c in ((oy, dy, cell[0]), (ox, dx, cell[1])):
        if abs(d) < 1e-15:
            if not (c <= o < c + 1):
                return None
            continue
        t0, t1 = sorted(((c - o) / d, (c + 1 - o) / d))
        lo, hi = max(lo, t0), min(hi, t1)
    if hi <= lo:
        return None
    t = 0.5 * (lo + hi)
    return t, (oy + t * dy, ox + t * dx)


def _line_of_sight(truth, origin, point, cell, steps=400):
    """True if the straight segment from the agent's centre to ``point`` crosses no WALL cell
    other than ``cell`` itself (dense sampling; a plain reference written for the test)."""
    oy, ox = origin[0] + 0.5, origin[1] + 0.5
    for s in np.linspace(0.0, 1.0, steps):
        r = math.floor(oy + s * (point[0] - oy))
        c = math.floor(ox + s * (point[1] - ox))
        if (r, c) != tuple(cell) and truth[r, c] == W:
            return False
    return True


def test_random_mazes_match_reference_and_have_line_of_sight(mazes):
    grids = mazes(51, count=6, loop_fraction=0.3)
    angles = [2 * math.pi * (k + 0.5) / lidar.NUM_RAYS for k in range(lidar.NUM_RAYS)]
    for g, grid in enumerate(grids):
        key = jax.random.key(g)
        cells = np.asarray(
            jax.vmap(maze.sample_free_cell, in_axes=(0, None))(jax.random.split(key, 8), jnp.asarray(grid))
        )
        outs = np.asarray(scan_many(jnp.asarray(grid), jnp.asarray(cells)))
        for pos, out in zip(cells, outs):
            np.testing.assert_array_equal(out, reference.lidar_scan(grid, pos))
            assert (out[out > 0] == grid[out > 0]).all()  # revealed cells carry the truth
            for cell in zip(*np.nonzero(out)):
                seen = False
                for a in angles:
                    hit = _ray_hits_cell(a, cell, pos)
                    if (
                        hit
                        and hit[0] < lidar.MAX_RANGE
                        and _line_of_sight(grid, pos, hit[1], cell, steps=120)
                    ):
                        seen = True
                        break
                assert seen, (tuple(pos), cell)


def test_batched_scans_equal_single_scans(mazes):
    grid = jnp.asarray(mazes(51, count=1)[0])
    cells = jax.vmap(maze.sample_free_cell, in_axes=(0, None))(jax.random.split(jax.random.key(2), 16), grid)
    batch = np.asarray(scan_many(grid, cells))
    for pos, out in zip(np.asarray(cells), batch):
        np.testing.assert_array_equal(out, np.asarray(scan(grid, jnp.asarray(pos))))


@pytest.mark.parametrize(("num_rays", "max_range"), [(7, 3), (16, 6.5), (33, 14)])
def test_other_ray_settings_match_the_reference(mazes, num_rays, max_range):
    # The occurrence groups (cells by entry count) differ per setting: each must reassemble
    # the patch in cell order, single and batched.
    grid = jnp.asarray(mazes(31, count=1, loop_fraction=0.3)[0])
    cells = jax.vmap(maze.sample_free_cell, in_axes=(0, None))(jax.random.split(jax.random.key(5), 12), grid)
    one = jax.jit(lambda g, p: lidar.scan(g, p, num_rays, max_range))
    batch = np.asarray(jax.jit(jax.vmap(one, in_axes=(None, 0)))(grid, cells))
    for pos, out in zip(np.asarray(cells), batch):
        want = reference.lidar_scan(np.asarray(grid), pos, num_rays, max_range)
        np.testing.assert_array_equal(out, want)
        np.testing.assert_array_equal(np.asarray(one(grid, jnp.asarray(pos))), want)


def test_occurrence_groups_hold_every_entry_once():
    table = lidar.ray_table()
    groups, place = lidar._occurrence_groups(table)
    pad = table.cell.size
    widths = [entries.shape[1] for _, entries in groups]
    assert widths == sorted(widths) and sum(e.size for _, e in groups) < table.occurrences.size // 4
    listed = np.concatenate([cells for cells, _ in groups])
    assert len(set(listed.tolist())) == listed.size  # no cell in two groups
    for cells, entries in groups:
        for c, row in zip(cells, entries):
            want = table.occurrences[c][table.occurrences[c] != pad]
            assert sorted(row[row != pad].tolist()) == sorted(want.tolist())
    unreached = np.sum(table.occurrences != pad, axis=1) == 0
    assert set(listed.tolist()) | set(np.flatnonzero(unreached).tolist()) == set(range(place.size))
    assert (place[unreached] == listed.size).all() and (place[listed] == np.arange(listed.size)).all()


@pytest.mark.parametrize("stride", [1, 3])
def test_scan_along_a_path_is_the_union_of_scans(mazes, stride):
    from mars_jax.world import paths

    grid = jnp.asarray(mazes(51, count=1)[0])
    free = grid == F
    a, b = (maze.sample_free_cell(k, grid) for k in jax.random.split(jax.random.key(4)))
    path, length, found = paths.shortest_path(free, a, b, 400)
    assert bool(found)
    out = lidar.reveal_path(jnp.zeros_like(grid), grid, path, length, stride=stride)
    expected = np.zeros_like(np.asarray(grid))
    n = int(length)
    for i in sorted(set(range(0, n + 1, stride)) | {n}):
        expected = np.maximum(expected, reference.lidar_scan(np.asarray(grid), np.asarray(path[i])))
    np.testing.assert_array_equal(np.asarray(out), expected)


@pytest.mark.parametrize("num_rays", [4, 12, 20, 60, 68])
def test_ray_counts_with_diagonal_rays_are_rejected(num_rays):
    with pytest.raises(ValueError, match=f"num_rays {num_rays} is 4 modulo 8"):
        lidar.ray_table(num_rays, 10)


def _mirrored_rays(num_rays: int, max_range: int = 10) -> tuple[list, list]:
    """Each ray's crossed cells, and the same rays mirrored on the diagonal (row <-> col)."""
    rays = [lidar.ray_cells(2 * math.pi * (k + 0.5) / num_rays, max_range) for k in range(num_rays)]
    return sorted(map(sorted, rays)), sorted(sorted((c, r) for r, c in ray) for ray in rays)


@pytest.mark.parametrize("num_rays", [8, 16, 24, 64])
def test_valid_ray_counts_give_mirror_symmetric_scans(num_rays):
    """For R = 0 mod 8 the angles are symmetric about the diagonal, and with no ray through a
    corner so are the cells they cross; a 4-mod-8 count (bypassing the check) is not."""
    lidar.ray_table(num_rays, 10)  # accepted
    rays, mirrored = _mirrored_rays(num_rays)
    assert rays == mirrored
    rays, mirrored = _mirrored_rays(num_rays + 4)  # has 45-degree rays
    assert rays != mirrored


def test_bad_settings_raise():
    with pytest.raises(ValueError, match="num_rays"):
        lidar.ray_table(0, 10)
    with pytest.raises(ValueError, match="max_range"):
        lidar.ray_table(64, 0)
    with pytest.raises(ValueError, match="stride"):
        lidar.reveal_path(
            jnp.zeros((15, 15), jnp.int8),
            jnp.ones((15, 15), jnp.int8),
            jnp.zeros((3, 2), jnp.int32),
            2,
            stride=0,
        )
