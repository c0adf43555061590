"""The swarm rules' readings (EnvConfig.new_squares / step_cost / stop, EnvParams.comm_range),
each pinned on a hand-made two-agent corridor."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mars_jax.envs.base import GREEDY
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvConfig
from mars_jax.testing import reference
from mars_jax.world import maps

F, W, U = maps.FREE, maps.WALL, maps.UNKNOWN
L = 45
STARTS = ((22, 3), (22, 25))  # 22 cells apart on one corridor


def corridor():
    """WALL everywhere but row 22, columns 1..43 (43 FREE cells)."""
    truth = np.full((L, L), W, np.int8)
    truth[22, 1:44] = F
    return truth


def scans(truth, cells, start=None):
    out = np.zeros_like(truth) if start is None else start.copy()
    for c in cells:
        out = np.maximum(out, reference.lidar_scan(truth, c))
    return out


def known(grid):
    return int((grid != U).sum())


@functools.cache
def play(**readings):
    """A jitted round of the two-agent corridor env in the given readings."""
    env = SwarmEnv(size=L, num_agents=2, **readings)
    return env, jax.jit(env.play_round)


def corridor_state(env, comm_range=1.0, coverage=1.0):
    params = env.default_params.replace(comm_range=comm_range, coverage=coverage)
    state = env.new_maze(jax.random.key(0), params, jnp.asarray(corridor()), jnp.asarray(STARTS, jnp.int32))
    return state, params


@pytest.fixture(scope="module")
def by_hand():
    """One greedy round on the corridor, worked out with the NumPy LiDAR. The LiDAR sees the
    corridor 10 cells either way but its side walls only 3 columns either way, so a corridor
    cell with an unseen wall beside it is a frontier cell: agent 0 (column 3) walks 4 steps to
    (22, 7); agent 1 (column 25) ties (22, 21) with (22, 29) and takes (22, 21) (row-major).
    Range 1: no merging."""
    truth = corridor()
    own0, own1 = (scans(truth, [s]) for s in STARTS)
    assert [tuple(c) for c in np.argwhere(reference.frontier(own0))][0] == (22, 7)
    swarm = np.maximum(own0, own1)
    after0 = scans(truth, [(22, c) for c in range(4, 8)], own0)
    swarm_mid = np.maximum(swarm, after0)
    after1 = scans(truth, [(22, c) for c in range(24, 20, -1)], own1)
    swarm_end = np.maximum(swarm_mid, after1)
    return {
        "own": (known(after0) - known(own0), known(after1) - known(own1)),
        "swarm": (known(swarm_mid) - known(swarm), known(swarm_end) - known(swarm_mid)),
    }


def test_spec_readings_by_hand(by_hand):
    env, step = play()
    state, params = corridor_state(env)
    state, rewards, terminated, _ = step(state, jnp.full(2, GREEDY), params)
    assert [tuple(p) for p in np.asarray(state.agents.pos).tolist()] == [(22, 7), (22, 21)]
    new0, new1 = by_hand["swarm"]
    np.testing.assert_array_equal(np.asarray(rewards), [new0 - 4, new1 - 4])
    np.testing.assert_array_equal(np.asarray(state.metrics.new_squares), by_hand["swarm"])
    np.testing.assert_array_equal(np.asarray(state.metrics.new_own), by_hand["own"])
    assert not bool(terminated)


def test_own_map_new_squares_by_hand(by_hand):
    env, step = play(new_squares="own")
    state, params = corridor_state(env)
    state, rewards, _, _ = step(state, jnp.full(2, GREEDY), params)
    own0, own1 = by_hand["own"]
    # Agent 1 scans columns agent 0 has just seen (new to its map, not to U); agent 0 meets
    # wall cells beside columns 15..17 that agent 1 saw at the start.
    assert own0 > by_hand["swarm"][0] and own1 > by_hand["swarm"][1]
    np.testing.assert_array_equal(np.asarray(rewards), [own0 - 4, own1 - 4])


def test_makespan_steps_by_hand(by_hand):
    env, step = play(step_cost="makespan")
    state, params = corridor_state(env)
    state, rewards, _, _ = step(state, jnp.full(2, GREEDY), params)
    new0, new1 = by_hand["swarm"]
    # Agent 0's 4 steps raise the makespan 0 -> 4; agent 1's 4 steps leave it at 4: free.
    np.testing.assert_array_equal(np.asarray(rewards), [new0 - 4, new1 - 0])
    state, rewards2, _, _ = step(state, jnp.full(2, GREEDY), params)
    m = state.metrics
    total = float(np.asarray(m.reward).sum())
    assert total == float(np.asarray(m.new_squares).sum() - np.asarray(m.steps).max())


def test_communication_range_boundary():
    env, _ = play()
    maps_at = {r: np.asarray(corridor_state(env, comm_range=r)[0].agents.map) for r in (21.9, 22.0, np.inf)}
    truth = corridor()
    own = [scans(truth, [s]) for s in STARTS]
    np.testing.assert_array_equal(maps_at[21.9], np.stack(own))  # 22 cells apart: out of range
    for r in (22.0, np.inf):  # at exactly the range (Euclidean <=) and unlimited: both get the union
        np.testing.assert_array_equal(maps_at[r], np.stack([np.maximum(*own)] * 2))


def test_stop_by_swarm_or_own_map_by_hand(by_hand):
    """Coverage 16 of 43 FREE cells: the swarm map knows 34 at the start; agent 0's map 13,
    agent 1's 21. the default stop ends the maze before anyone moves; the own-map stop lets agent 0
    walk (its map then knows columns 1..17) and agent 1 stay, and ends the maze after the round."""
    truth = corridor()
    own0, own1 = (int((scans(truth, [s]) == F).sum()) for s in STARTS)
    assert (own0, own1) == (13, 21)
    coverage = 16 / 43
    env, step = play()
    state, params = corridor_state(env, coverage=coverage)
    after, rewards, terminated, _ = step(state, jnp.full(2, GREEDY), params)
    assert bool(terminated) and np.asarray(rewards).tolist() == [0.0, 0.0]
    np.testing.assert_array_equal(np.asarray(after.agents.pos), np.asarray(STARTS))

    env, step = play(stop="own")
    state, params = corridor_state(env, coverage=coverage)
    after, rewards, terminated, _ = step(state, jnp.full(2, GREEDY), params)
    assert [tuple(p) for p in np.asarray(after.agents.pos).tolist()] == [(22, 7), STARTS[1]]
    assert int((np.asarray(after.agents.map[0]) == F).sum()) == 17
    np.testing.assert_array_equal(np.asarray(rewards), [by_hand["swarm"][0] - 4, 0.0])
    assert bool(terminated)
    # Above agent 1's 21 cells, agent 1 walks too and the round does not end the maze.
    state, params = corridor_state(env, coverage=24 / 43)
    after, _, terminated, _ = step(state, jnp.full(2, GREEDY), params)
    assert not bool(terminated) and tuple(np.asarray(after.agents.pos[1])) == (22, 21)


@pytest.mark.parametrize("field", ["new_squares", "step_cost", "stop"])
def test_unknown_reading_is_a_one_line_error(field):
    with pytest.raises(ValueError, match=f"{field} must be one of"):
        EnvConfig(**{field: "everyone"})
