"""A hand-made 45x45 maze for the trainer's tests: two corridors, a map that knows part of one,
and a run's initial state with every env in it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mars_jax.learn import dqn
from mars_jax.world import maps


def two_corridors():
    """45x45: corridors on rows 22 and 40 joined by column 43, and a map that knows row 22 up
    to column 30 with its side walls, so its only frontier cell, (22, 30), is 18 cells from an
    agent at (22, 12): inside the window, but every move west of it ends in a dead end."""
    truth = np.full((45, 45), maps.WALL, np.int8)
    truth[22, 1:44] = truth[40, 1:44] = maps.FREE
    truth[22:41, 43] = maps.FREE
    known = np.full((45, 45), maps.UNKNOWN, np.int8)
    known[21, 0:32] = known[23, 0:32] = maps.WALL
    known[22, 0] = maps.WALL
    known[22, 1:31] = maps.FREE
    return truth, known


def corridor_state(env, params, key, start=(22, 3)):
    """One env's state in ``two_corridors`` with the agent at ``start`` and the known part of
    row 22 in its map (with the local plan there)."""
    truth, known = two_corridors()
    s = env.new_maze(key, params, jnp.asarray(truth), jnp.array([start], jnp.int32))
    agents = s.agents.replace(map=jnp.maximum(s.agents.map, jnp.asarray(known)[None]))
    s = s.replace(agents=agents, swarm_map=jnp.maximum(s.swarm_map, jnp.asarray(known)))
    free = (s.truth == maps.FREE) & (s.swarm_map != maps.UNKNOWN)  # as new_maze counts them
    return env.with_plan(s.replace(free_known=jnp.sum(free, dtype=jnp.int32)))


def start_in_corridors(cfg, key):
    """The run's initial state with every env (and every new maze) in ``two_corridors``, the
    agents at (22, 3), where the frontier is off the window: every decision there is at a dead
    end, and every move but one east to column 8 or beyond (the frontier (22, 30) then in
    the window) ends in one."""
    env = dqn.make_env(cfg)
    truth, _ = two_corridors()
    s0 = jax.jit(dqn.make_init(cfg))(key)
    params = s0.env_params.replace(maze_bank=jnp.asarray(np.stack([truth] * 4)))
    state = jax.jit(jax.vmap(lambda k: corridor_state(env, params, k)))(jax.random.split(key, cfg.num_envs))
    obs = dqn._compact(cfg, jax.jit(jax.vmap(env.observe))(state)[:, 0])
    return s0.replace(env_state=state, env_params=params, obs=obs)
