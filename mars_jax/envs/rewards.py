"""What a move earns: the paper's Eq. 1 (new squares minus steps) in the training MDP and in the
swarm, in each reading of the swarm rules that the paper leaves open, and the same readings of a
rollout's per-episode metrics.

The readings' names and choices live in ``readings.READINGS`` (JAX-free, for the CLI); each
choice of ``new_squares`` and ``step_cost`` is one entry of the tables below, keyed by them:

- ``new_squares``: ``"swarm"`` (the default) counts the cells a move makes known in the swarm map U,
  ``"own"`` those new to the mover's own map G_i;
- ``step_cost``: ``"total"`` (the default) charges the mover's own steps, ``"makespan"`` the growth
  of the swarm's makespan the move causes (so a maze's swarm reward is its new squares minus
  the most any agent walked).

The readings change what a move earns, not what the agents do, so one rollout gives every
reward reading (``by_reading``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mars_jax.envs.rule_variants import READINGS
from mars_jax.envs.types import EnvConfig, EnvParams

# Each reading's term of Eq. 1: (the name in a ``walking.Walk`` or the turn's costs, the rollout
# metric that sums it over a maze).
NEW_SQUARES = {"swarm": ("new", "new_squares"), "own": ("new_own", "new_own")}
STEP_COST = {"total": ("steps", "steps"), "makespan": ("makespan_growth", "makespan")}
assert tuple(NEW_SQUARES) == READINGS["new_squares"] and tuple(STEP_COST) == READINGS["step_cost"]


def training_move(
    feasible: jax.Array, idle: jax.Array, new_squares: jax.Array, steps: jax.Array, params: EnvParams
) -> jax.Array:
    """float32: a decision of the training MDP. ``params.infeasible_reward`` (-10) for an
    infeasible cluster (the agent stays); ``params.idle_reward`` for a feasible move of 0 steps
    (the goal is the agent's own cell; 0, Eq. 1 as written, by default); else Eq. 1,
    new_squares - steps."""
    eq1 = jnp.where(feasible, (new_squares - steps).astype(jnp.float32), params.infeasible_reward)
    return jnp.where(idle, params.idle_reward, eq1)


def relocation(new_squares: jax.Array, steps: jax.Array) -> jax.Array:
    """float32: Eq. 1 of the global planner's walk after a dead end (charged to the move that
    reached the dead end with ``params.charge_relocation``)."""
    return (new_squares - steps).astype(jnp.float32)


def swarm_move(cfg: EnvConfig, walk, steps: jax.Array, makespan_growth: jax.Array) -> jax.Array:
    """float32: Eq. 1 for a feasible move of Algorithm 1 in ``cfg``'s readings: the walk's
    (``walking.Walk``) new squares, ``walk.new`` or ``walk.new_own``, minus the mover's ``steps``
    or the swarm's ``makespan_growth``."""
    new = getattr(walk, NEW_SQUARES[cfg.new_squares][0])
    cost = {"steps": steps, "makespan_growth": makespan_growth}[STEP_COST[cfg.step_cost][0]]
    return (new - cost).astype(jnp.float32)


def by_reading(metrics: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Per-episode swarm reward in each reading of Eq. 1 (``"<new_squares>/<step_cost>"``), from
    one rollout's metrics (``rollout.rollout``: ``new_squares``, ``new_own``, ``steps``,
    ``makespan``)."""
    return {
        f"{a}/{b}": metrics[NEW_SQUARES[a][1]] - metrics[STEP_COST[b][1]]
        for a in READINGS["new_squares"]
        for b in READINGS["step_cost"]
    }
