"""The world families (mars_jax.world.worlds): floor plans, caves and their connected regions.
Every FREE cell is reachable (checked by a plain BFS, not the library's), the same key gives
the same world, the settings do what they say, bad settings name the problem, and the
environments play on every world."""

from __future__ import annotations

import collections

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mars_jax.envs.base import GREEDY
from mars_jax.envs.exploration import ExplorationEnv
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvConfig
from mars_jax.world import caves, maps, regions, rooms, worlds

F, W = maps.FREE, maps.WALL


def plain_regions(free: np.ndarray) -> list[set]:
    """The 4-connected regions of ``free`` by a deque BFS."""
    seen = np.zeros_like(free, bool)
    out = []
    for start in zip(*np.nonzero(free)):
        if seen[start]:
            continue
        seen[start] = True
        queue, region = collections.deque([start]), {start}
        while queue:
            r, c = queue.popleft()
            for a, b in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
                if 0 <= a < free.shape[0] and 0 <= b < free.shape[1] and free[a, b] and not seen[a, b]:
                    seen[a, b] = True
                    queue.append((a, b))
                    region.add((a, b))
        out.append(region)
    return out


def assert_one_region(grid: np.ndarray):
    free = grid == F
    assert free.any()
    assert len(plain_regions(free)) == 1
    assert (
        (grid[0] == W).all()
        and (grid[-1] == W).all()
        and (grid[:, 0] == W).all()
        and (grid[:, -1] == W).all()
    )


ROOMS = jax.jit(jax.vmap(lambda k, e, o: rooms.generate(k, 50, 1, 5, 4, 2, e, o), in_axes=(0, None, None)))
CAVES = jax.jit(jax.vmap(lambda k, f: caves.generate(k, 40, f), in_axes=(0, None)))


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**30), extra=st.floats(0, 1), open_plan=st.floats(0, 1))
def test_every_floor_plan_cell_is_reachable(seed, extra, open_plan):
    for grid in np.asarray(ROOMS(jax.random.split(jax.random.key(seed), 8), extra, open_plan)):
        assert_one_region(grid)


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 2**30), fill=st.floats(0.3, 0.55))
def test_every_cave_cell_is_reachable(seed, fill):
    for grid in np.asarray(CAVES(jax.random.split(jax.random.key(seed), 8), fill)):
        assert_one_region(grid)


def test_one_split_by_hand():
    # 15x15, walls 1 thick: a 13x13 room splits only at its middle (6 cells each side), and
    # the wall across it has one door 2 wide: 13 - 2 wall cells inside.
    grid = np.asarray(rooms.generate(jax.random.key(0), 15, 1, depth=1, min_side=6, door_width=2))
    inner = grid[1:-1, 1:-1]
    assert (inner == W).sum() == 11
    line = inner[6] if (inner[6] == W).sum() == 11 else inner[:, 6]
    assert (line == W).sum() == 11 and (line == F).sum() == 2
    assert np.flatnonzero(line == F)[1] - np.flatnonzero(line == F)[0] == 1  # one door, 2 wide
    # Depth 0 or every wall left out: one open room.
    for g in (
        rooms.generate(jax.random.key(0), 15, depth=0),
        rooms.generate(jax.random.key(0), 15, open_plan=1.0),
    ):
        assert (np.asarray(g)[1:-1, 1:-1] == F).all()


def test_settings_change_what_they_say():
    keys = jax.random.split(jax.random.key(7), 8)
    plain, doors, open_ = (np.asarray(ROOMS(keys, e, o)) for e, o in ((0.0, 0.0), (1.0, 0.0), (0.0, 0.5)))
    # The same key draws the same partition: second doors and left-out walls only add FREE cells.
    assert ((plain == F) <= (doors == F)).all() and (doors == F).sum() > (plain == F).sum()
    assert ((plain == F) <= (open_ == F)).all() and (open_ == F).sum() > (plain == F).sum()
    deeper = [
        np.asarray(jax.jit(jax.vmap(lambda k, d=d: rooms.generate(k, 50, depth=d)))(keys)) for d in (2, 4)
    ]
    assert (deeper[1] == W).sum() > (deeper[0] == W).sum()  # more rooms, more wall
    thick = np.asarray(jax.jit(jax.vmap(lambda k: rooms.generate(k, 50, thickness=2, depth=4)))(keys))
    assert (thick == W).sum() > (deeper[1] == W).sum()
    sparse, dense = (np.asarray(CAVES(keys, f)) for f in (0.35, 0.5))
    assert (sparse == F).mean() > (dense == F).mean()
    open_cave = np.asarray(caves.generate(jax.random.key(0), 20, 0.0))  # only the ring's corners smooth in
    assert (open_cave[2:-2, 2:-2] == F).all() and (open_cave == F).sum() == 18 * 18 - 4
    assert not (np.asarray(caves.generate(jax.random.key(0), 20, 1.0)) == F).any()


def test_same_key_same_world_and_batches_equal_single_draws():
    keys = jax.random.split(jax.random.key(3), 4)
    batch = np.asarray(ROOMS(keys, 0.2, 0.1))
    for key, grid in zip(keys, batch):
        np.testing.assert_array_equal(np.asarray(rooms.generate(key, 50, 1, 5, 4, 2, 0.2, 0.1)), grid)
    assert not (batch[0] == batch[1]).all()
    np.testing.assert_array_equal(np.asarray(CAVES(keys, 0.45)), np.asarray(CAVES(keys, 0.45)))


def test_regions_by_hand_and_against_a_plain_bfs():
    free = np.array(
        [[1, 1, 0, 1, 1], [0, 1, 0, 0, 1], [1, 0, 0, 1, 1], [1, 1, 0, 0, 0], [0, 1, 0, 1, 1]], bool
    )
    lab = np.asarray(regions.labels(jnp.asarray(free)))
    # Regions named by their first cell: {0,1,6}, {3,4,9,13,14}, {10,15,16,21}, {23,24}.
    expected = np.full((5, 5), 25)
    for name, cells in {0: (0, 1, 6), 3: (3, 4, 9, 13, 14), 10: (10, 15, 16, 21), 23: (23, 24)}.items():
        expected.flat[list(cells)] = name
    np.testing.assert_array_equal(lab, expected)
    np.testing.assert_array_equal(np.asarray(regions.largest(jnp.asarray(free))), lab == 3)
    rng = np.random.default_rng(0)
    for _ in range(5):
        free = rng.random((23, 17)) < 0.55
        largest = max(plain_regions(free), key=len)
        got = np.asarray(regions.largest(jnp.asarray(free)))
        assert got.sum() == len(largest) and all(got[c] for c in largest)


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: EnvConfig(world="room"), "did you mean 'rooms'"),
        (lambda: EnvConfig(world="rooms", door_width=7), "door_width must lie in"),
        (lambda: EnvConfig(world="rooms", room_depth=9), "room_depth must lie in"),
        (lambda: EnvConfig(world="caves", cave_steps=-1), "cave_steps must lie in"),
        (lambda: rooms.generate(jax.random.key(0), 30, extra_doors=1.5), "extra_doors must be a number in"),
        (lambda: caves.generate(jax.random.key(0), 30, fill=-0.1), "cave_fill must be a number in"),
        (lambda: worlds.generate(jax.random.key(0), "bank", 30), "world 'bank' generates nothing"),
        (lambda: SwarmEnv(size=31, world="bank").reset(jax.random.key(0)), "world 'bank' needs maps"),
    ],
)
def test_bad_settings_name_the_problem(make, message):
    with pytest.raises(ValueError, match=message):
        make()


@pytest.mark.parametrize("world", ["rooms", "caves"])
def test_envs_play_on_every_world(world):
    env = SwarmEnv(size=31, num_agents=3, world=world)
    assert not env.cfg.lattice_maze
    params = env.params_with_maze_bank(jax.random.key(1), 4)
    assert_one_region(np.asarray(params.maze_bank[0]))
    obs, state = env.reset(jax.random.key(0), params)
    for t in range(5):
        obs, state, reward, done, info = env.step(
            jax.random.key(t), state, jnp.full(3, GREEDY, jnp.int32), params
        )
    assert float(info.coverage) > 0 and np.isfinite(np.asarray(reward)).all()
    one = ExplorationEnv(size=31, world=world)
    obs, state = one.reset(jax.random.key(2))
    assert obs.shape == one.observation_shape and bool(state.plan.feasible.any())


def test_registry_names_every_generated_world():
    import mars_jax

    for world in ("maze", "rooms", "caves"):
        env = mars_jax.make(f"Exploration-{world}-100-v0")
        assert (env.cfg.world, env.cfg.size, env.cfg.num_agents, env.cfg.train) == (world, 100, 1, True)
        swarm = mars_jax.make(f"Swarm-{world}-50-k5-v0", door_width=3)
        assert (swarm.cfg.world, swarm.cfg.num_agents, swarm.cfg.door_width) == (world, 5, 3)
    assert mars_jax.make("Exploration-50-v0") == mars_jax.make("Exploration-maze-50-v0")
    with pytest.raises(ValueError, match="did you mean 'Exploration-rooms-50-v0'"):
        mars_jax.make("Exploration-room-50-v0")


def test_config_keys_reach_the_env_and_its_params(tmp_path):
    from mars_jax.learn.config import DQNConfig, check_config

    cfg = DQNConfig(world="rooms", room_depth=3, door_width=3, extra_doors=0.5, open_plan=0.25)
    env_cfg, params = cfg.env_config(), cfg.env_params()
    assert (env_cfg.world, env_cfg.room_depth, env_cfg.door_width) == ("rooms", 3, 3)
    assert (params.extra_doors, params.open_plan, params.maze_bank) == (0.5, 0.25, None)
    assert cfg.in_world("caves").env_config().world == "caves"
    np.save(tmp_path / "m.npy", np.zeros((30, 30), bool))
    banked = DQNConfig(world="bank", maps=str(tmp_path / "m.npy"))
    check_config(banked)
    assert banked.env_params().maze_bank.shape == (1, 50, 50)
    # The maps' files are read where they are used (a missing one: train.py's and eval.py's
    # one-line errors), so a config, or a saved model, holding them builds without them.
    assert DQNConfig(world="bank", maps=str(tmp_path / "gone.npy")).world == "bank"
    for bad, message in [
        (dict(world="bank"), "world 'bank' explores the user's maps"),
        (dict(maps=str(tmp_path / "m.npy")), "read by world 'bank' only"),
        (dict(world="room"), "did you mean 'rooms'"),
        (dict(world="rooms", open_plan=2.0), r"open_plan must be a number in \[0, 1\]"),
    ]:
        with pytest.raises(ValueError, match=message):
            check_config(DQNConfig(**bad))


@pytest.mark.slow
def test_adapters_and_renders_on_floor_plans(tmp_path, world="rooms"):
    from PIL import Image

    from mars_jax.adapters.gymnax import GymnaxExploration
    from mars_jax.adapters.jaxmarl import JaxMARLSwarm
    from mars_jax.evaluate import render

    # The adapters pass the world to the env they wrap, whose step is tested on every world above.
    gym = GymnaxExploration(size=31, world=world)
    obs, state = gym.reset(jax.random.key(0), gym.default_params)
    assert obs.shape == gym.observation_space(gym.default_params).shape
    assert gym.env.cfg.world == world and not gym.env.cfg.lattice_maze
    assert_one_region(np.asarray(state.truth))
    marl = JaxMARLSwarm(
        size=31, num_agents=2, world=world
    )  # its step is SwarmEnv's (tests/test_jaxmarl_adapter.py)
    obs, state = marl.reset(jax.random.key(2))
    assert set(obs) == set(marl.agents) and marl.env.cfg.world == world
    assert_one_region(np.asarray(state.truth))
    env = SwarmEnv(size=31, num_agents=2, world=world)
    _, s = env.reset(jax.random.key(4))
    assert_one_region(np.asarray(s.truth))
    path = render.state_png(s, tmp_path / "s.png", cell_px=2)
    assert Image.open(path).format == "PNG"
