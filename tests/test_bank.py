"""The user's own maps (mars_jax.world.bank): map_server YAML + PGM, PNG and .npy files written
by the tests, read by map_server's rule, resampled so that walls survive, with only the largest
FREE region kept; bad files name the problem; the environments play on a bank."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from mars_jax.envs.base import GREEDY
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.world import bank, maps
from tests.test_worlds import assert_one_region, plain_regions

F, W, U = maps.FREE, maps.WALL, maps.UNKNOWN


def write_pgm(path, pixels: np.ndarray) -> None:
    """A binary (P5) 8-bit PGM, written by hand (not by the library that reads it)."""
    h, w = pixels.shape
    path.write_bytes(f"P5\n{w} {h}\n255\n".encode() + pixels.astype(np.uint8).tobytes())


def write_yaml(path, image: str, **keys) -> None:
    meta = {"image": image, "resolution": 0.05, "origin": [0.0, 0.0, 0.0]} | keys
    path.write_text("".join(f"{k}: {v}\n" for k, v in meta.items()))


def plain_resample(wall: np.ndarray, size: int) -> np.ndarray:
    """Shrinking, cell (i, j) is WALL when a pixel of the square map overlaps it (pixel a
    overlaps cell i when a * size < (i + 1) * n and (a + 1) * size > i * n); growing, it is the
    pixel under its centre (the a with a <= (i + 1/2) * n / size < a + 1)."""
    n = wall.shape[0]
    out = np.zeros((size, size), bool)
    for i in range(size):
        for j in range(size):
            if n <= size:
                rows = [a for a in range(n) if a * 2 * size <= (2 * i + 1) * n < (a + 1) * 2 * size]
                cols = [b for b in range(n) if b * 2 * size <= (2 * j + 1) * n < (b + 1) * 2 * size]
            else:
                rows = [a for a in range(n) if a * size < (i + 1) * n and (a + 1) * size > i * n]
                cols = [b for b in range(n) if b * size < (j + 1) * n and (b + 1) * size > j * n]
            out[i, j] = wall[np.ix_(rows, cols)].any()
    return out


def test_map_server_rule_by_hand(tmp_path):
    # occupancy p = 1 - value / 255: 0 (black) p = 1, 254 p = 0.004, 205 p = 0.196 (not below
    # free_thresh 0.196: unknown), 100 p = 0.61 (between: unknown), 80 p = 0.69 (WALL)
    pixels = np.array([[0, 254, 205], [100, 80, 255]])
    write_pgm(tmp_path / "m.pgm", pixels)
    write_yaml(tmp_path / "m.yaml", "m.pgm", negate=0, occupied_thresh=0.65, free_thresh=0.196)
    np.testing.assert_array_equal(bank.read(tmp_path / "m.yaml"), [[W, F, U], [U, W, F]])
    write_yaml(tmp_path / "n.yaml", "m.pgm", negate=1, occupied_thresh=0.65, free_thresh=0.196)
    np.testing.assert_array_equal(bank.read(tmp_path / "n.yaml"), [[F, W, W], [U, U, W]])
    # the image alone: map_server's defaults, the same as the first YAML
    np.testing.assert_array_equal(bank.read(tmp_path / "m.pgm"), [[W, F, U], [U, W, F]])
    # a PNG of the same pixels (RGB: the channels are averaged)
    Image.fromarray(np.repeat(pixels[..., None], 3, -1).astype(np.uint8)).save(tmp_path / "m.png")
    np.testing.assert_array_equal(bank.read(tmp_path / "m.png"), [[W, F, U], [U, W, F]])


def test_thresholds_compare_exact_occupancies(tmp_path):
    # p = (255 - 204) / 255 is 0.2 exactly (1 - 204 / 255 is not): not below free_thresh 0.2
    write_pgm(tmp_path / "m.pgm", np.array([[204, 205]]))
    write_yaml(tmp_path / "m.yaml", "m.pgm", free_thresh=0.2, occupied_thresh=0.65)
    np.testing.assert_array_equal(bank.read(tmp_path / "m.yaml"), [[U, F]])


def test_npy_kinds_by_hand(tmp_path):
    np.save(tmp_path / "b.npy", np.array([[True, False]]))
    np.save(tmp_path / "c.npy", np.array([[0, 1, 2]], np.int8))  # this library's cell codes
    np.save(tmp_path / "g.npy", np.array([[-1, 0, 100, 50, 10]]))  # an OccupancyGrid
    np.save(tmp_path / "f.npy", np.array([[np.nan, 0.0, 0.9, 0.5]]))
    np.testing.assert_array_equal(bank.read(tmp_path / "b.npy"), [[W, F]])
    np.testing.assert_array_equal(bank.read(tmp_path / "c.npy"), [[U, F, W]])
    np.testing.assert_array_equal(bank.read(tmp_path / "g.npy"), [[U, F, W, U, F]])
    np.testing.assert_array_equal(bank.read(tmp_path / "f.npy"), [[U, F, W, U]])


def test_to_world_keeps_thin_walls_and_the_largest_region():
    # a 40 x 30 map: a thin wall splits it into a big left room and a small right one; the map
    # is padded to 40 x 40 with WALL, halved to 20 x 20: the one-pixel wall survives
    cells = np.full((30, 40), F, np.int8)
    cells[:, 29] = W
    cells[5, 3] = U  # unknown is WALL
    world = bank.to_world(cells, 20)  # the known part is the whole map here: no crop
    assert world.shape == (20, 20) and world.dtype == np.int8
    assert (world[15:] == W).all()  # the padding (rows 30-39 of the map)
    assert (world[:, 14:] == W).all()  # the wall's cell column and the smaller room beyond it
    assert world[2, 1] == W  # the unknown pixel's cell
    assert world[3, 3] == F
    assert_one_region(world)


@settings(max_examples=25, deadline=None)
@given(
    h=st.integers(3, 40),
    w=st.integers(3, 40),
    size=st.integers(15, 32),
    share=st.floats(0.0, 0.5),
    seed=st.integers(0, 2**31),
)
def test_resampling_agrees_with_a_plain_reference(h, w, size, share, seed):
    rng = np.random.default_rng(seed)
    wall = rng.random((h, w)) < share
    cells = np.where(wall, W, F).astype(np.int8)
    rows, cols = np.nonzero(~wall)  # the map's known part, one cell of margin
    if rows.size:
        wall = wall[max(rows.min() - 1, 0) : rows.max() + 2, max(cols.min() - 1, 0) : cols.max() + 2]
    h, w = wall.shape
    side = max(h, w)
    square = np.ones((side, side), bool)
    square[:h, :w] = wall
    expect = plain_resample(square, size)
    expect[0, :] = expect[-1, :] = expect[:, 0] = expect[:, -1] = True
    free = ~expect
    regions = plain_regions(free)
    if not regions:
        with pytest.raises(bank.MapError, match="no FREE cell"):
            bank.to_world(cells, size)
        return
    world = bank.to_world(cells, size)
    biggest = max(len(r) for r in regions)
    assert (world == F).sum() == biggest
    assert ((world == F) <= free).all()  # only cells the reference calls FREE
    assert_one_region(world)


def test_map_files_of_a_folder_read_each_map_once(tmp_path):
    write_pgm(tmp_path / "a.pgm", np.full((20, 20), 254))
    write_yaml(tmp_path / "a.yaml", "a.pgm")
    np.save(tmp_path / "b.npy", np.zeros((18, 18), bool))
    (tmp_path / "notes.txt").write_text("not a map")
    files = bank.map_files(tmp_path)
    assert [f.name for f in files] == ["a.yaml", "b.npy"]
    # Named twice, or an image beside the YAML that names it: still each map once.
    again = f"{tmp_path},{tmp_path / 'b.npy'},{tmp_path / 'a.pgm'}"
    assert [f.name for f in bank.map_files(again)] == ["a.yaml", "b.npy"]
    assert [f.name for f in bank.map_files(f"{tmp_path / 'a.pgm'},{tmp_path / 'a.yaml'}")] == ["a.yaml"]
    worlds = bank.load_bank(f"{tmp_path / 'a.yaml'},{tmp_path / 'b.npy'}", 16)
    assert worlds.shape == (2, 16, 16)
    for one in worlds:
        assert_one_region(one)
        assert (one[1:-1, 1:-1] == F).all()


@pytest.mark.parametrize(
    "name, setup, message",
    [
        ("gone.yaml", lambda d: None, "no such file"),
        ("m.yaml", lambda d: (d / "m.yaml").write_text("resolution: 0.05\n"), "no 'image' key"),
        ("m.yaml", lambda d: (d / "m.yaml").write_text("image: [unclosed\n"), "not a readable YAML"),
        ("m.yaml", lambda d: write_yaml(d / "m.yaml", "gone.pgm"), "gone.pgm does not exist"),
        ("m.yaml", lambda d: write_yaml(d / "m.yaml", "m.pgm", negate=2), "negate must be 0 or 1"),
        ("m.yaml", lambda d: write_yaml(d / "m.yaml", "m.pgm", free_thresh=0.9), "below occupied_thresh"),
        ("m.yaml", lambda d: write_yaml(d / "m.yaml", "m.pgm", occupied_thresh=1.5), "occupied_thresh must"),
        ("m.yaml", lambda d: write_yaml(d / "m.yaml", "m.pgm", mode="fancy"), "mode must be one of"),
        ("m.pgm", lambda d: (d / "m.pgm").write_bytes(b"P5 junk"), "not a readable image"),
        ("m.npy", lambda d: (d / "m.npy").write_bytes(b"junk"), "not a readable .npy"),
        ("m.npy", lambda d: np.save(d / "m.npy", np.zeros((2, 2, 2))), "2-D"),
        ("m.npy", lambda d: np.savez(d / "m.npz", a=1) or (d / "m.npz").rename(d / "m.npy"), "an archive"),
        ("m.npy", lambda d: np.save(d / "m.npy", np.array([[5, 300]])), "integer grids hold"),
        ("m.npy", lambda d: np.save(d / "m.npy", np.ones((20, 20), bool)), "no FREE cell"),
        ("m.txt", lambda d: (d / "m.txt").write_text("x"), "unknown kind"),
    ],
)
def test_bad_map_files_name_the_problem(tmp_path, name, setup, message):
    write_pgm(tmp_path / "m.pgm", np.full((20, 20), 254))  # a good image for the YAMLs
    setup(tmp_path)
    with pytest.raises(bank.MapError, match=message) as info:
        bank.load(tmp_path / name, 16)
    assert "\n" not in str(info.value) and name in str(info.value)


def test_envs_play_on_a_bank_of_maps(tmp_path):
    pixels = np.full((24, 24), 254)
    pixels[:, 12] = 0  # a wall with a gap: one region
    pixels[20:22, 12] = 254
    write_pgm(tmp_path / "m.pgm", pixels)
    write_yaml(tmp_path / "m.yaml", "m.pgm")
    worlds = jnp.asarray(bank.load_bank(tmp_path, 24))
    env = SwarmEnv(size=24, num_agents=2, world="bank")
    with pytest.raises(ValueError, match="needs maps"):
        env.params_with_maze_bank(jax.random.key(0), 4)
    params = env.params_with_maze_bank(jax.random.key(0), 4, env.default_params.replace(maze_bank=worlds))
    assert params.maze_bank.shape == (1, 24, 24)
    obs, state = env.reset(jax.random.key(1), params)
    np.testing.assert_array_equal(np.asarray(state.truth), np.asarray(worlds[0]))
    for t in range(3):
        obs, state, reward, done, info = env.step(
            jax.random.key(t), state, jnp.full(2, GREEDY, jnp.int32), params
        )
    assert float(info.coverage) > 0 and np.isfinite(np.asarray(reward)).all()


def test_growing_keeps_thin_corridors_and_the_known_part_is_kept():
    # a comb of 1-pixel corridors grown from 31 to 50 cells: every corridor survives
    comb = np.full((31, 31), W, np.int8)
    comb[1:-1, 1:-1:2] = F
    comb[1, 1:-1] = F  # the spine that joins the teeth
    world = bank.to_world(comb, 50)
    assert_one_region(world)
    assert len(plain_regions((world == F)[10:-1])) == 15  # below the spine: 15 separate teeth
    # a small building in a large unknown grid (what map_saver writes): cut to its known part
    grid = np.full((400, 400), U, np.int8)
    grid[200:220, 100:130] = F
    grid[199, 99:131] = grid[220, 99:131] = W
    grid[199:221, 99] = grid[199:221, 130] = W
    world = bank.to_world(grid, 20)
    assert (world == F).sum() >= 18 * 10  # the building fills the world, not a speck of it
