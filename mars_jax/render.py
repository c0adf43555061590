"""Pictures of the world: a PNG of one state (ground truth, the swarm map, every agent's map,
agents and their paths) and a GIF of a whole episode.

Colours: UNKNOWN grey, FREE white, WALL near-black; in the ground-truth panel the cells the swarm
has not seen are dimmed. Agent i has colour ``AGENT_COLOURS[i % 8]``; its path is a lighter trail.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image, ImageDraw

from mars_jax import maps
from mars_jax.env import SwarmEnv
from mars_jax.types import EnvParams, EnvState

CODE_COLOURS = np.array([[150, 150, 150], [255, 255, 255], [25, 25, 35]], np.uint8)  # UNKNOWN, FREE, WALL
AGENT_COLOURS = np.array(
    [[230, 25, 75], [0, 130, 200], [60, 180, 75], [245, 130, 48], [145, 30, 180], [70, 240, 240],
     [240, 50, 230], [128, 128, 0]],
    np.uint8,
)  # fmt: skip
TITLE_PX = 14


def _panel(codes: np.ndarray, cell_px: int) -> np.ndarray:
    rgb = CODE_COLOURS[np.asarray(codes, np.int64)]
    return rgb.repeat(cell_px, 0).repeat(cell_px, 1)


def _mark(img: np.ndarray, cells: np.ndarray, colour: np.ndarray, cell_px: int, alpha: float, grow: int = 0):
    for r, c in np.asarray(cells, np.int64).reshape(-1, 2):
        r0, c0 = max(r * cell_px - grow, 0), max(c * cell_px - grow, 0)
        r1, c1 = (r + 1) * cell_px + grow, (c + 1) * cell_px + grow
        img[r0:r1, c0:c1] = (alpha * colour + (1 - alpha) * img[r0:r1, c0:c1]).astype(np.uint8)


def _titled(img: np.ndarray, title: str) -> np.ndarray:
    out = Image.new("RGB", (img.shape[1], img.shape[0] + TITLE_PX), (255, 255, 255))
    out.paste(Image.fromarray(img), (0, TITLE_PX))
    ImageDraw.Draw(out).text((2, 1), title, fill=(0, 0, 0))
    return np.asarray(out)


def frame(
    truth: np.ndarray,
    swarm_map: np.ndarray,
    pos: np.ndarray,
    trails: np.ndarray | None = None,
    agent_maps: np.ndarray | None = None,
    cell_px: int = 4,
    title: str = "",
) -> np.ndarray:
    """uint8[H, W, 3]: ground truth (unseen cells dimmed), the swarm map, and (if given) each
    agent's map, side by side; agents (int[k, 2]) as squares, trails (int[T, k, 2]) behind them."""
    truth, swarm_map, pos = np.asarray(truth), np.asarray(swarm_map), np.asarray(pos)
    gt = _panel(truth, cell_px).astype(np.float32)
    unseen = (np.asarray(swarm_map) == maps.UNKNOWN).repeat(cell_px, 0).repeat(cell_px, 1)
    gt[unseen] = 0.55 * gt[unseen] + 0.45 * 150
    panels = [("ground truth", gt.astype(np.uint8)), (title or "swarm map", _panel(swarm_map, cell_px))]
    if agent_maps is not None:
        panels += [(f"agent {i}", _panel(m, cell_px)) for i, m in enumerate(np.asarray(agent_maps))]
    out = []
    for name, img in panels:
        img = img.copy()
        if trails is not None:
            for i in range(pos.shape[0]):
                _mark(img, np.asarray(trails)[:, i], AGENT_COLOURS[i % 8], cell_px, 0.35)
        for i in range(pos.shape[0]):
            _mark(img, pos[i], AGENT_COLOURS[i % 8], cell_px, 1.0, grow=max(cell_px // 2, 1))
        out.append(_titled(img, name))
    sep = np.full((out[0].shape[0], 4, 3), 255, np.uint8)
    return np.concatenate([x for img in out for x in (img, sep)][:-1], axis=1)


def save_png(image: np.ndarray, path: str | Path) -> Path:
    path = Path(path)
    Image.fromarray(image).save(path, format="PNG")
    return path


def state_png(state: EnvState, path: str | Path, trails: np.ndarray | None = None, cell_px: int = 4) -> Path:
    """PNG of one (unbatched) state: ground truth, swarm map, each agent's map."""
    image = frame(state.truth, state.swarm_map, state.agents.pos, trails, state.agents.map, cell_px)
    return save_png(image, path)


def record_episode(env: SwarmEnv, state: EnvState, params: EnvParams, policy, max_rounds: int):
    """Play one maze for at most ``max_rounds`` rounds (jitted ``lax.scan``); returns the final
    state, per-round swarm maps int8[T, L, L], positions int32[T, k, 2] and a done flag bool[T]."""

    def body(carry, _):
        s, done = carry
        actions = policy(env.observe(s), s)
        new, _, term, trunc = env.play_round(s, actions, params)
        s = jax.tree_util.tree_map(lambda a, b: jnp.where(done, b, a), new, s)
        done = done | term | trunc
        return (s, done), (s.swarm_map, s.agents.pos, done)

    @jax.jit
    def run(s):
        (final, _), (maps_t, pos_t, done_t) = jax.lax.scan(body, (s, jnp.bool_(False)), None, max_rounds)
        return final, maps_t, pos_t, done_t

    return run(state)


def episode_gif(
    env: SwarmEnv,
    state: EnvState,
    params: EnvParams,
    policy,
    path: str | Path,
    max_rounds: int = 2000,
    max_frames: int = 120,
    cell_px: int = 3,
    title: str = "",
) -> tuple[Path, EnvState, np.ndarray]:
    """GIF of one episode (ground truth + swarm map, agents and trails), at most ``max_frames``
    frames; returns (path, final state, positions int[T, k, 2] up to the end)."""
    final, maps_t, pos_t, done_t = jax.device_get(record_episode(env, state, params, policy, max_rounds))
    end = int(np.argmax(done_t)) + 1 if done_t.any() else max_rounds
    truth = np.asarray(state.truth)
    idx = np.unique(np.linspace(0, end - 1, min(max_frames, end)).astype(int))
    frames = []
    for t in idx:
        label = f"{title} round {t + 1}".strip()
        frames.append(
            Image.fromarray(frame(truth, maps_t[t], pos_t[t], pos_t[: t + 1], None, cell_px, label))
        )
    path = Path(path)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=80, loop=0, format="GIF")
    return path, final, pos_t[:end]
