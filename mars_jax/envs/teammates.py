"""What teammates tell each other: each agent's table of where every teammate was last
known to stand, and when, kept under ``EnvConfig.sharing`` (options: ``readings.SHARING``):

- ``"maps"`` (the default, the paper's four systems): maps merge at rendez-vous, nothing else is told;
  an agent's table holds only itself (teammates stay unknown, turn -1).
- ``"intents"``: at a rendez-vous (within ``comm_range``) the agents also tell each other where
  they stand and pass on their tables: each entry becomes the freshest any agent in range holds.
- ``"radio"``: a cheap radio broadcasts every agent's position after every turn at any range;
  maps still merge only at rendez-vous.

An agent walks all the way to its goal in its own turn, so a teammate's current goal, once told,
is the cell it stands on: the table keeps positions (``AgentState.mates`` int32[k, 2] per agent,
stacked [k, k, 2]) and the turn they were known (``AgentState.mates_turn`` int32[k]: ``stamp``,
0 at the start, -1 never). Turns, not rounds: a round's k turns are told apart, so the freshest
entry of a merge is the newest (a round stamp tied entries heard earlier in the round with later
ones). With one agent there are no teammates and the table is not kept past the start.

What an agent reads of its table, per cluster of its local plan (``columns``: the ``"team"``
observation's teammate numbers, ``observations``), and the coordinated rule's ``repulsion``,
live here too.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

# The ``"team"`` observation's teammate columns (``columns``), appended to the planner features.
COLUMNS = (
    "mate_near",  # 1 - d / NEAR_SCALE: Euclidean distance from the goal to the nearest known teammate
    "mate_push",  # p / (p + PUSH_RADIUS), p the coordinated rule's ``repulsion`` at the goal
    "mate_age",  # rounds since that teammate was known / AGE_SCALE (1: none known, or older)
    "mates_known",  # share of the teammates the agent knows of (the same for every cluster)
)
NEAR_SCALE = 45.0  # a window's side: a teammate farther from the goal reads 0
PUSH_RADIUS = 10.0  # the repulsion's radius (coord-greedy-k's, the default rendez-vous range)
AGE_SCALE = 20.0  # rounds


class Team(NamedTuple):
    """What one agent knows of its teammates, as its observation reads it."""

    mates: jax.Array  # int32[k, 2] where it knows each to stand
    known: jax.Array  # bool[k] it has been told of them (itself excluded)
    age: jax.Array  # float32[k] rounds since each was known


def stamp(round_: jax.Array, i: jax.Array, k: int) -> jax.Array:
    """int32: the turn count of agent ``i``'s turn in round ``round_`` (``round_ * k + i + 1``;
    0 is the maze's start)."""
    return (round_ * k + i + 1).astype(jnp.int32)


def update(
    mates: jax.Array, mates_turn: jax.Array, pos: jax.Array, near: jax.Array, now: jax.Array, sharing: str
) -> tuple[jax.Array, jax.Array]:
    """The tables after a turn: ``mates`` int32[k, k, 2] (agent i's row j: where it knows j to
    be), ``mates_turn`` int32[k, k], ``pos`` int32[k, 2] where the agents stand now, ``near``
    bool[k, k] the pairs within rendez-vous range (each agent in its own), ``now`` the turn
    (``stamp``)."""
    k = pos.shape[0]
    me = jnp.eye(k, dtype=bool)
    if sharing == "radio":
        told = jnp.ones((k, k), bool)
    elif sharing == "intents":
        told = near
    else:
        told = me
    # What each agent sees for itself, or hears from those in range: their position now.
    mates = jnp.where(told[:, :, None], pos[None, :, :], mates)
    mates_turn = jnp.where(told, now, mates_turn)
    if sharing == "intents":  # pass on the tables: the freshest entry among the agents in range
        heard = jnp.where(near[:, :, None], mates_turn[None, :, :], -2)  # [i, j, about]
        best = jnp.argmax(heard, axis=1)  # [i, about]: whose entry is freshest
        mates = mates[best, jnp.arange(k)[None, :]]  # [i, about, 2]: mates[best[i, about], about]
        mates_turn = jnp.max(heard, axis=1)
    return mates.astype(jnp.int32), mates_turn.astype(jnp.int32)


def initial(pos: jax.Array, near: jax.Array, sharing: str) -> tuple[jax.Array, jax.Array]:
    """The tables at a maze's start (turn 0, after the first scans): each agent knows itself,
    and what ``sharing`` tells it of the others."""
    k = pos.shape[0]
    mates = jnp.zeros((k, k, 2), jnp.int32)
    unknown = jnp.full((k, k), -1, jnp.int32)
    return update(mates, unknown, pos, near, jnp.int32(0), sharing)


def repulsion(goal: jax.Array, mates: jax.Array, known: jax.Array, radius: float) -> jax.Array:
    """float32[A]: sum over the teammates the agent knows of (``mates`` int32[k, 2] where it
    knows them to stand, ``known`` bool[k], itself excluded by the caller) of
    ``max(0, radius - |goal - teammate|)`` (Euclidean) for each cluster's goal ``goal`` int32[A, 2]."""
    delta = (goal[:, None, :] - mates[None, :, :]).astype(jnp.float32)
    dist = jnp.sqrt(jnp.sum(delta * delta, axis=-1))  # [A, k]
    return jnp.sum(jnp.where(known[None, :], jnp.maximum(0.0, radius - dist), 0.0), axis=-1)


def teams(mates: jax.Array, mates_turn: jax.Array, round_: jax.Array) -> Team:
    """Every agent's ``Team`` at the start of round ``round_`` (stacked over k): from the tables
    ``mates`` int32[k, k, 2] and ``mates_turn`` int32[k, k]; ages in rounds since the turn an
    entry was stamped (the round's first turn is ``round_ * k + 1``)."""
    k = mates.shape[0]
    known = (mates_turn >= 0) & ~jnp.eye(k, dtype=bool)
    age = (round_ * k - mates_turn).astype(jnp.float32) / k
    return Team(mates, known, jnp.maximum(age, 0.0))


def columns(goal: jax.Array, team: Team | None) -> jax.Array:
    """float32[A, len(COLUMNS)]: the teammate numbers of each cluster (goal int32[A, 2]) for an
    agent that knows ``team`` (None: no teammate known, as with one agent)."""
    a = goal.shape[0]
    if team is None:
        return jnp.tile(jnp.array([0.0, 0.0, 1.0, 0.0], jnp.float32), (a, 1))
    delta = (goal[:, None, :] - team.mates[None, :, :]).astype(jnp.float32)
    dist = jnp.where(team.known[None, :], jnp.sqrt(jnp.sum(delta * delta, axis=-1)), jnp.inf)  # [A, k]
    nearest = jnp.argmin(dist, axis=-1)
    d = jnp.min(dist, axis=-1)
    near = jnp.where(jnp.isfinite(d), 1.0 - jnp.minimum(d, NEAR_SCALE) / NEAR_SCALE, 0.0)
    push = repulsion(goal, team.mates, team.known, PUSH_RADIUS)
    age = jnp.where(jnp.isfinite(d), jnp.minimum(team.age[nearest] / AGE_SCALE, 1.0), 1.0)
    k = team.known.shape[0]
    share = jnp.sum(team.known).astype(jnp.float32) / max(k - 1, 1)
    return jnp.stack([near, push / (push + PUSH_RADIUS), age, jnp.broadcast_to(share, (a,))], axis=-1)
