import jax
import jax.numpy as jnp
import numpy as np
import pytest
from grids import cells, mask
from hypothesis import given, settings
from hypothesis import strategies as st

from mars_jax.world import maps

U, F, W = maps.UNKNOWN, maps.FREE, maps.WALL


def _views_of(truth, rng, count):
    """Maps consistent with ``truth``: each cell known with probability 0.5."""
    known = rng.random((count, *truth.shape)) < 0.5
    return np.where(known, truth, U).astype(np.int8)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_merge_is_symmetric_idempotent_and_keeps_known_cells(seed):
    rng = np.random.default_rng(seed)
    truth = np.where(rng.random((17, 23)) < 0.6, F, W).astype(np.int8)
    a, b = _views_of(truth, rng, 2)
    ab = np.asarray(maps.merge(jnp.asarray(a), jnp.asarray(b)))
    np.testing.assert_array_equal(ab, np.asarray(maps.merge(jnp.asarray(b), jnp.asarray(a))))
    np.testing.assert_array_equal(np.asarray(maps.merge(jnp.asarray(a), jnp.asarray(a))), a)
    assert ((ab != U) == ((a != U) | (b != U))).all()  # known in either <=> known in the merge
    assert (ab[ab != U] == truth[ab != U]).all()


def test_frontier_on_a_hand_made_map():
    grid = cells("""
        #####
        #...?
        #.#.?
        #..??
    """)
    expected = mask("""
        .....
        ...x.
        ...x.
        ..x..
    """)  # FREE cells next to an UNKNOWN one
    np.testing.assert_array_equal(np.asarray(maps.frontier(jnp.asarray(grid))), expected)


def test_local_window_at_corners_and_edges():
    grid = (np.arange(60 * 50).reshape(60, 50) % 2 + 1).astype(np.int8)
    size, half = maps.WINDOW_SIZE, maps.WINDOW_SIZE // 2
    for pos in [(0, 0), (0, 49), (59, 0), (59, 49), (30, 0), (0, 25), (30, 25)]:
        win = np.asarray(maps.local_window(jnp.asarray(grid), jnp.asarray(pos)))
        assert win.shape == (size, size)
        assert win[half, half] == grid[pos]
        rows = np.arange(size) + pos[0] - half
        cols = np.arange(size) + pos[1] - half
        for i, r in enumerate(rows):
            for j, c in enumerate(cols):
                inside = 0 <= r < 60 and 0 <= c < 50
                assert win[i, j] == (grid[r, c] if inside else W)


def test_cluster_min_and_sum_are_per_cluster_reductions():
    rng = np.random.default_rng(0)
    win = rng.integers(-1000, 1000, (45, 45)).astype(np.int32)
    for r, c in [(0, 0), (2, 3), (4, 4)]:
        a = 5 * r + c
        block = win[9 * r : 9 * r + 9, 9 * c : 9 * c + 9]
        assert int(maps.cluster_min(jnp.asarray(win))[a]) == block.min()
        assert int(maps.cluster_sum(jnp.asarray(win > 0))[a]) == (block > 0).sum()
    np.testing.assert_array_equal(
        np.asarray(maps.cluster_min(jnp.asarray(win), 3)), win.reshape(3, 15, 3, 15).min(axis=(1, 3)).ravel()
    )


def test_clusters_tile_the_window_exactly():
    win = np.arange(45 * 45).reshape(45, 45)
    cl = np.asarray(maps.clusters(jnp.asarray(win)))
    assert cl.shape == (25, 9, 9)
    np.testing.assert_array_equal(np.sort(cl.ravel()), np.arange(45 * 45))  # each cell once
    idx = np.asarray(maps.cluster_index_map())
    for a in range(25):
        r, c = divmod(a, 5)
        np.testing.assert_array_equal(cl[a], win[9 * r : 9 * r + 9, 9 * c : 9 * c + 9])
        assert (idx[9 * r : 9 * r + 9, 9 * c : 9 * c + 9] == a).all()
    assert idx[22, 22] == 12  # the agent's own cluster
    batched = np.asarray(maps.clusters(jnp.asarray(np.stack([win, win + 1]))))
    np.testing.assert_array_equal(batched[1], cl + 1)


def test_observation_encoding():
    win = np.full((45, 45), U, np.int8)
    win[0, :] = W
    win[22, 10:30] = F
    obs = np.asarray(maps.encode_observation(jnp.asarray(win)))
    assert obs.shape == (45, 45, maps.NUM_CHANNELS) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs[..., :3].argmax(-1), win)
    assert (obs[..., :3].sum(-1) == 1).all()
    assert obs[..., 3].sum() == 1 and obs[22, 22, 3] == 1


def test_coverage_counts_known_free_cells():
    truth = np.array([[W, F, F], [F, F, W]], np.int8)
    grid = np.array([[W, F, U], [U, F, U]], np.int8)
    assert float(maps.coverage(jnp.asarray(grid), jnp.asarray(truth))) == 0.5


def test_window_vmaps_over_agents():
    grid = jnp.asarray((np.arange(30 * 30).reshape(30, 30) % 3).astype(np.int8))
    pos = jnp.array([[0, 0], [15, 15], [29, 3]])
    many = jax.vmap(maps.local_window, in_axes=(None, 0))(grid, pos)
    for p, w in zip(pos, many):
        np.testing.assert_array_equal(np.asarray(w), np.asarray(maps.local_window(grid, p)))


@pytest.mark.parametrize("h,w,size,fill", [(23, 37, 65, W), (40, 40, 45, U), (7, 12, 9, W), (9, 9, 1, F)])
def test_sliced_crop_equals_the_gathered_crop(h, w, size, fill):
    """``sliced_crop`` (one slice of a padded grid) is ``crop`` (a gather per cell), single and
    batched, at every corner and edge and inside, for crops smaller and larger than the grid."""
    rng = np.random.default_rng(h * w + size)
    n = 12
    grid = rng.integers(0, 3, (n, h, w)).astype(np.int8)
    centres = np.stack([rng.integers(0, h, n), rng.integers(0, w, n)], -1).astype(np.int32)
    centres[:4] = [(0, 0), (0, w - 1), (h - 1, 0), (h - 1, w - 1)]
    centres[4:6] = [(h // 2, 0), (0, w // 2)]
    got = jax.jit(jax.vmap(lambda g, c: maps.sliced_crop(g, c, size, fill)))(grid, centres)
    want = jax.vmap(lambda g, c: maps.crop(g, c, size, fill))(grid, centres)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    one = maps.sliced_crop(jnp.asarray(grid[1]), jnp.asarray(centres[1]), size, fill)
    np.testing.assert_array_equal(np.asarray(one), np.asarray(want[1]))


@pytest.mark.parametrize("radius", [0, 1, 2, 5, 7, 10])
def test_box_sums_equal_the_plain_square_counts(radius):
    rng = np.random.default_rng(radius)
    mask = rng.random((2 * radius + 13, 2 * radius + 9)) < 0.4
    got = np.asarray(maps.box_sums(jnp.asarray(mask), radius))
    r = radius
    want = np.array(
        [[mask[i - r : i + r + 1, j - r : j + r + 1].sum() for j in range(r, mask.shape[1] - r)]
         for i in range(r, mask.shape[0] - r)]
    )  # fmt: skip
    assert got.dtype == np.int32 and got.shape == (13, 9)
    np.testing.assert_array_equal(got, want)


@pytest.mark.parametrize("width", [40, 41, 100, 15])
def test_known_cells_counts_the_cells_not_unknown(width):
    """Four codes to a word where the width allows (40, 100), one by one otherwise (41, 15)."""
    rng = np.random.default_rng(width)
    grids = rng.integers(0, 3, (5, 23, width)).astype(np.int8)
    grids[1] = U
    grids[2] = W
    grids[3] = rng.choice([U, F], (23, width))
    got = np.asarray(jax.vmap(maps.known_cells)(jnp.asarray(grids)))
    np.testing.assert_array_equal(got, (grids != U).sum(axis=(1, 2)))
    assert got[1] == 0 and got[2] == 23 * width
