"""What teammates tell each other (issue 23): each agent's table of where every teammate was last
known to stand, and in which round, kept under ``EnvConfig.sharing``:

- ``"maps"`` (SPEC, the paper's four systems): maps merge at rendez-vous, nothing else is told;
  an agent's table holds only itself (teammates stay unknown, round -1).
- ``"intents"``: at a rendez-vous (within ``comm_range``) the agents also tell each other where
  they stand and pass on their tables: each entry becomes the freshest any agent in range holds.
- ``"radio"``: a cheap radio broadcasts every agent's position after every turn at any range;
  maps still merge only at rendez-vous.

An agent walks all the way to its goal in its own turn, so a teammate's current goal, once told,
is the cell it stands on: the table keeps positions (``AgentState.mates`` int32[k, 2] per agent,
stacked [k, k, 2]) and the round they were known (``AgentState.mates_round`` int32[k], -1 never).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mars_jax.readings import SHARING  # noqa: F401  (the options, JAX-free for the CLI)


def update(
    mates: jax.Array, mates_round: jax.Array, pos: jax.Array, near: jax.Array, now: jax.Array, sharing: str
) -> tuple[jax.Array, jax.Array]:
    """The tables after a turn: ``mates`` int32[k, k, 2] (agent i's row j: where it knows j to
    be), ``mates_round`` int32[k, k], ``pos`` int32[k, 2] where the agents stand now, ``near``
    bool[k, k] the pairs within rendez-vous range (each agent in its own), ``now`` the round."""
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
    mates_round = jnp.where(told, now, mates_round)
    if sharing == "intents":  # pass on the tables: the freshest entry among the agents in range
        heard = jnp.where(near[:, :, None], mates_round[None, :, :], -2)  # [i, j, about]
        best = jnp.argmax(heard, axis=1)  # [i, about]: whose entry is freshest
        mates = mates[best, jnp.arange(k)[None, :]]  # [i, about, 2]: mates[best[i, about], about]
        mates_round = jnp.max(heard, axis=1)
    return mates.astype(jnp.int32), mates_round.astype(jnp.int32)


def initial(pos: jax.Array, near: jax.Array, sharing: str) -> tuple[jax.Array, jax.Array]:
    """The tables at a maze's start (round 0, after the first scans): each agent knows itself,
    and what ``sharing`` tells it of the others."""
    k = pos.shape[0]
    mates = jnp.zeros((k, k, 2), jnp.int32)
    unknown = jnp.full((k, k), -1, jnp.int32)
    return update(mates, unknown, pos, near, jnp.int32(0), sharing)
