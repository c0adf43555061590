"""Pictures of the world: a PNG of one state (ground truth, the swarm map, every agent's map,
agents and their paths) and a GIF of a whole episode.

Colours: UNKNOWN grey, FREE white, WALL near-black; in the ground-truth panel the cells the swarm
has not seen are dimmed. Agent i has colour ``AGENT_COLOURS[i % 8]``; its path is a lighter trail.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from PIL import Image, ImageDraw

from mars_jax.envs import rollout
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvParams, EnvState
from mars_jax.world import maps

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


def _blend(img: np.ndarray, mask: np.ndarray, colour: np.ndarray, cell_px: int, alpha: float):
    px = np.asarray(mask, bool).repeat(cell_px, 0).repeat(cell_px, 1)
    img[px] = (alpha * colour + (1 - alpha) * img[px]).astype(np.uint8)


def trail_codes(walked: np.ndarray | jax.Array) -> jax.Array:
    """int8[L, L] from bool or uint8 [k, L, L] (the agents' ``scanned`` cells, i.e. where they walked):
    0 where no agent walked, else 1 + the lowest index of an agent that did."""
    walked = jnp.asarray(walked)
    first = jnp.argmax(walked, axis=0).astype(jnp.int8)
    return jnp.where(walked.any(axis=0), first + 1, 0).astype(jnp.int8)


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
    agent's map, side by side; agents (int[k, 2]) as squares, trails behind them: either cells
    int[T, k, 2] or a code map int8[L, L] (``trail_codes``)."""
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
        if trails is not None and np.ndim(trails) == 2:
            for i in range(pos.shape[0]):
                _blend(img, np.asarray(trails) == i + 1, AGENT_COLOURS[i % 8], cell_px, 0.35)
        elif trails is not None:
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
    """PNG of one (unbatched) state: ground truth, swarm map, each agent's map; the trails are
    where the agents walked (their ``scanned`` cells) unless given."""
    trails = np.asarray(trail_codes(state.agents.scanned)) if trails is None else trails
    image = frame(state.truth, state.swarm_map, state.agents.pos, trails, state.agents.map, cell_px)
    return save_png(image, path)


class Recording(NamedTuple):
    """Frames of a batch of episodes (leading axis N; F frames each)."""

    final: EnvState  # the states after the last frame
    swarm_map: np.ndarray  # int8[N, F, L, L]
    pos: np.ndarray  # int32[N, F, k, 2]
    trails: np.ndarray  # int8[N, F, L, L] (trail_codes)
    round: np.ndarray  # int32[N, F] rounds played at each frame
    done: np.ndarray  # bool[N, F] the episode had ended by that frame


def record_episodes(
    env: SwarmEnv, states: EnvState, params: EnvParams, policy, rounds_per_frame: jax.Array, frames: int
) -> Recording:
    """Play a batch of mazes (``states`` stacked over N), keeping a frame every
    ``rounds_per_frame`` (int32[N]) rounds, ``frames`` frames in all (one jitted call; memory
    N * frames * L^2 bytes, whatever the episode's length)."""

    def one(state, stride):
        def rounds(carry, _):
            def cond(c):
                i, _, done = c
                return (i < stride) & ~done

            def body(c):
                i, s, done = c
                new, _, term, trunc = env.play_round(s, policy(env.observe(s), s), params)
                return i + 1, new, done | term | trunc

            s, done = carry
            _, s, done = jax.lax.while_loop(cond, body, (jnp.int32(0), s, done))
            return (s, done), (s.swarm_map, s.agents.pos, trail_codes(s.agents.scanned), s.round, done)

        (final, _), out = jax.lax.scan(rounds, (state, jnp.bool_(False)), None, frames)
        return final, out

    final, (swarm, pos, trails, rnd, done) = jax.jit(jax.vmap(one))(
        states, jnp.asarray(rounds_per_frame, jnp.int32)
    )
    return Recording(final, *jax.device_get((swarm, pos, trails, rnd, done)))


def write_gif(
    truth: np.ndarray,
    swarm_map: np.ndarray,
    pos: np.ndarray,
    trails: np.ndarray,
    rounds: np.ndarray,
    done: np.ndarray,
    path: str | Path,
    cell_px: int = 3,
    title: str = "",
) -> Path:
    """GIF from one episode's frames (one row of a ``Recording``): frames up to the first one
    at which the episode had ended."""
    end = int(np.argmax(done)) + 1 if np.any(done) else len(done)
    images = [
        Image.fromarray(
            frame(
                truth,
                swarm_map[t],
                pos[t],
                trails[t],
                None,
                cell_px,
                f"{title} round {int(rounds[t])}".strip(),
            )
        )
        for t in range(end)
    ]
    path = Path(path)
    images[0].save(path, save_all=True, append_images=images[1:], duration=80, loop=0, format="GIF")
    return path


def episode_gif(
    env: SwarmEnv,
    state: EnvState,
    params: EnvParams,
    policy,
    path: str | Path,
    max_frames: int = 120,
    cell_px: int = 3,
    title: str = "",
) -> tuple[Path, EnvState]:
    """GIF of one (unbatched) episode, at most ``max_frames`` frames evenly spaced in rounds (the
    episode is played once first to learn its length); returns (path, final state)."""
    batch = jax.tree_util.tree_map(lambda x: x[None], state)
    rounds = int(jax.jit(lambda s: rollout.rollout(env, s, params, policy)["rounds"])(batch)[0])
    stride = max(-(-rounds // max_frames), 1)
    rec = record_episodes(env, batch, params, policy, jnp.full((1,), stride), -(-rounds // stride))
    one = [np.asarray(x[0]) for x in (rec.swarm_map, rec.pos, rec.trails, rec.round, rec.done)]
    write_gif(np.asarray(state.truth), *one, path, cell_px, title)
    return Path(path), jax.tree_util.tree_map(lambda x: x[0], rec.final)
