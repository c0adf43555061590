"""Pictures: the PNG of a state and the GIF of an episode are written, decodable, of the expected size."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from PIL import Image

from mars_jax.envs import rollout
from mars_jax.envs.policies import greedy_policy
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.evaluate import render


def _state(size=21, k=2):
    env = SwarmEnv(size=size, num_agents=k)
    states = rollout.new_mazes(env, jax.random.key(0), 1, env.default_params)
    return env, jax.tree_util.tree_map(lambda x: x[0], states)


def test_state_png(tmp_path):
    env, state = _state()
    path = render.state_png(state, tmp_path / "s.png", cell_px=3)
    img = Image.open(path)
    assert img.format == "PNG"
    # ground truth, swarm map, 2 agent maps: 4 panels of 21 * 3 pixels and 3 separators of 4
    assert img.size == (4 * 63 + 3 * 4, 63 + render.TITLE_PX)
    pixels = np.asarray(img.convert("RGB"))
    # Agent 0's colour is drawn (its square sits on the swarm-map panel too).
    assert (pixels == render.AGENT_COLOURS[0]).all(axis=-1).any()


def test_frame_colours_codes():
    truth = np.array([[2, 2, 2], [2, 1, 2], [2, 2, 2]], np.int8)
    seen = np.array([[0, 2, 0], [2, 1, 0], [0, 0, 0]], np.int8)
    img = render.frame(truth, seen, np.array([[1, 1]]), cell_px=4)
    assert img.shape == (12 + render.TITLE_PX, 2 * 12 + 4, 3)
    swarm = img[render.TITLE_PX :, 12 + 4 :]  # the second panel; cell (r, c) at pixels 4r.., 4c..
    np.testing.assert_array_equal(swarm[0, 0], render.CODE_COLOURS[0])  # UNKNOWN
    np.testing.assert_array_equal(swarm[0, 4], render.CODE_COLOURS[2])  # WALL
    np.testing.assert_array_equal(swarm[5, 5], render.AGENT_COLOURS[0])  # the agent's square
    np.testing.assert_array_equal(swarm[0, 11], render.CODE_COLOURS[0])  # far from the agent


@pytest.mark.slow
def test_episode_gif(tmp_path):
    env, state = _state()
    params = env.default_params
    batch = jax.tree_util.tree_map(lambda x: x[None], state)
    rounds = int(rollout.rollout(env, batch, params)["rounds"][0])
    path, final = render.episode_gif(
        env, state, params, greedy_policy, tmp_path / "e.gif", max_frames=10, cell_px=2
    )
    gif = Image.open(path)
    assert gif.format == "GIF" and 1 < gif.n_frames <= 10
    assert gif.size == (2 * 42 + 4, 42 + render.TITLE_PX)
    assert int(final.round) == rounds  # played to the episode's end, not beyond


def test_recording_frames_follow_the_episode():
    env, state = _state()
    params = env.default_params
    batch = jax.tree_util.tree_map(lambda x: x[None], state)
    rounds = int(rollout.rollout(env, batch, params)["rounds"][0])
    rec = render.record_episodes(env, batch, params, greedy_policy, np.array([2]), rounds)
    # A frame every 2 rounds until the end, then the final state repeats.
    expected = np.minimum(2 * np.arange(1, rounds + 1), rounds)
    np.testing.assert_array_equal(rec.round[0], expected)
    assert rec.done[0, -1] and not rec.done[0, 0] or rounds <= 2
    # Trails: exactly the cells the agents walked (scanned from), coded 1 + agent index.
    walked = np.asarray(rec.final.agents.scanned[0])
    np.testing.assert_array_equal(rec.trails[0, -1] > 0, walked.any(axis=0))
    assert set(np.unique(rec.trails[0, -1])) <= {0, 1, 2}
    np.testing.assert_array_equal(rec.pos[0, -1], np.asarray(rec.final.agents.pos[0]))
