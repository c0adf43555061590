"""Pictures: the PNG of a state and the GIF of an episode are written, decodable, of the expected size."""

from __future__ import annotations

import jax
import numpy as np
from PIL import Image

from mars_jax import render, rollout
from mars_jax.env import SwarmEnv
from mars_jax.rollout import greedy_policy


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


def test_episode_gif(tmp_path):
    env, state = _state()
    path, final, trails = render.episode_gif(
        env,
        state,
        env.default_params,
        greedy_policy,
        tmp_path / "e.gif",
        max_rounds=40,
        max_frames=10,
        cell_px=2,
    )
    gif = Image.open(path)
    assert gif.format == "GIF" and 1 < gif.n_frames <= 10
    assert gif.size == (2 * 42 + 4, 42 + render.TITLE_PX)
    assert trails.shape[1:] == (2, 2) and len(trails) <= 40
    assert int(final.round) == len(trails)  # the episode's rounds, up to its end
