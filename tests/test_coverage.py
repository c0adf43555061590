"""The swarm's exploration metrics (mars_jax.envs.swarm_metrics): the levels' makespans and the overlap
counted by hand on hand-made corridors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mars_jax.envs import rollout, swarm_metrics
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.world import lidar, maps

L = 45


def corridor():
    """45x45 WALL with one corridor: row 22, columns 1..43 (43 FREE cells)."""
    truth = np.full((L, L), maps.WALL, np.int8)
    truth[22, 1:44] = maps.FREE
    return jnp.asarray(truth)


def test_reached_by_hand():
    """20 of 40 FREE cells known reach 5%..50% (integer comparison: exactly 50% counts); a level
    already reached keeps its makespan."""
    at = swarm_metrics.unreached().at[0].set(3)
    out = np.asarray(swarm_metrics.reached(at, jnp.int32(20), jnp.int32(40), jnp.int32(17)))
    np.testing.assert_array_equal(out, [3] + [17] * 9 + [-1] * 10)
    out = np.asarray(swarm_metrics.reached(jnp.asarray(out), jnp.int32(19), jnp.int32(40), jnp.int32(30)))
    assert out[9] == 17 and out[10] == -1  # 19 cells: still below 55%
    assert swarm_metrics.makespan_at(out, 0.5) == 17 and swarm_metrics.makespan_at(out, 0.8) == -1
    with pytest.raises(ValueError, match="multiples of 0.05"):
        swarm_metrics.level_index(0.83)


def test_one_agent_down_a_corridor_reaches_the_levels_by_hand():
    """From the corridor's west end the first scan knows columns 1..11 (the LiDAR's 10 cells):
    11 of 43 FREE cells. The 64 rays miss side-wall cells a few cells ahead, so the frontier is 4
    cells east: each greedy move walks 4 cells and knows 4 more FREE cells (11 + 4t at makespan
    4t), and level i (i/20 of the cells) is reached when 20 * known >= 43 * i: levels 1-5 at 0,
    6 at 4, 7-8 at 8, 9-10 at 12, ..., 19-20 at 32."""
    env = SwarmEnv(size=L, num_agents=1)
    params = env.default_params.replace(coverage=1.0, max_rounds=10)
    state = env.new_maze(jax.random.key(0), params, corridor(), jnp.array([[22, 1]], jnp.int32))
    assert int(state.free_known) == 11 and int(state.free_total) == 43
    batch = jax.tree_util.tree_map(lambda x: x[None], state)  # one maze
    out = jax.jit(lambda s: rollout.rollout(env, s, params))(batch)
    assert int(out["steps"][0]) == 32 and int(out["decisions"][0]) == 8  # 8 moves of 4 cells
    at = np.asarray(out["coverage_makespan"][0])
    expected = [0] * 5 + [4] + [8, 8, 12, 12, 16, 16, 20, 20, 24, 24, 28, 28, 32, 32]
    np.testing.assert_array_equal(at, expected)
    assert float(out["overlap"][0]) == 1.0  # one agent: every known cell revealed once


def test_two_agents_overlap_is_their_scans_set_arithmetic():
    """Two agents 10 cells apart in the corridor: each first scan reveals its own cells, and the
    overlap is the sum of the two scans over their union (the cells both see count twice)."""
    env = SwarmEnv(size=L, num_agents=2)
    params = env.default_params
    starts = jnp.array([[22, 10], [22, 20]], jnp.int32)
    state = env.new_maze(jax.random.key(0), params, corridor(), starts)
    cfg = env.cfg
    scans = [
        np.asarray(lidar.reveal(jnp.zeros((L, L), jnp.int8), corridor(), p, cfg.num_rays, cfg.lidar_range))
        != 0
        for p in starts
    ]
    sizes = [int(s.sum()) for s in scans]
    union = int((scans[0] | scans[1]).sum())
    assert int((scans[0] & scans[1]).sum()) > 0  # they see common cells
    np.testing.assert_array_equal(np.asarray(state.metrics.first_scan), sizes)
    metrics = rollout.episode_metrics(state, jnp.bool_(False))
    assert int(metrics["known_cells"]) == union
    assert float(metrics["overlap"]) == pytest.approx(sum(sizes) / union, rel=1e-6)
