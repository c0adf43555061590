"""What teammates tell each other (issue 23): each agent's table of where every teammate was last
known to stand, and when, kept under ``EnvConfig.sharing`` (options: ``readings.SHARING``):

- ``"maps"`` (SPEC, the paper's four systems): maps merge at rendez-vous, nothing else is told;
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
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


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
