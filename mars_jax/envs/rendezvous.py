"""Map merging at rendez-vous: agents within the communication range pool their maps.

Each agent's map becomes the union of the maps of every agent within range of it (a cell known
to one of them is known to it), taken from the maps as they were before the exchange.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from mars_jax.world import batching, maps


def in_range(pos: jax.Array, comm_range: jax.Array) -> jax.Array:
    """bool[k, k]: pairs of agents within Euclidean ``comm_range`` (an agent is in its own)."""
    delta = (pos[:, None, :] - pos[None, :, :]).astype(jnp.float32)
    return jnp.sum(delta * delta, axis=-1) <= comm_range * comm_range


def rendezvous(agent_maps: jax.Array, pos: jax.Array, comm_range: jax.Array) -> jax.Array:
    """Every pair within range merges maps: agent i gets the union of the maps of all agents
    within range of it (maps int8[k, L, L] as they were before this exchange).

    Under ``jax.vmap`` a batching rule exchanges only in the envs where two agents are in range
    (a few in a hundred at 200x200, a quarter at 100x100), batch // ``RENDEZVOUS_FRACTION`` envs
    at a time, gathered from and written back into the batch's stack in place; the other envs'
    maps are not touched (a select over the whole batch rewrote every map of every agent at
    every turn). An agent is in its own range (``in_range``), so an env where none meets keeps
    its maps.
    """
    if agent_maps.shape[0] == 1:  # one agent: nothing to exchange
        return agent_maps
    return _rendezvous(agent_maps, pos, comm_range)


RENDEZVOUS_FRACTION = 8  # the batching rule exchanges in batch // 8 envs at a time (at least 1)


def _exchange(agent_maps: jax.Array, near: jax.Array) -> jax.Array:
    """One env's exchange: agent i's map is the union of the maps of the agents ``near`` it."""
    k = agent_maps.shape[0]
    # A chain of k selects and maxes, each over the whole [k, L, L] result (agent j's map
    # broadcast to the agents near it): no [k, k, L, L] intermediate and no concatenation of
    # per-agent unions, so XLA on CPU fuses it into one vectorised loop.
    union = jnp.where(near[:, 0, None, None], agent_maps[0], maps.UNKNOWN)
    for j in range(1, k):
        union = jnp.maximum(union, jnp.where(near[:, j, None, None], agent_maps[j], maps.UNKNOWN))
    return union


@jax.custom_batching.custom_vmap
def _rendezvous(agent_maps: jax.Array, pos: jax.Array, comm_range: jax.Array) -> jax.Array:
    return _exchange(agent_maps, in_range(pos, comm_range))


@_rendezvous.def_vmap
def _rendezvous_rule(axis_size, in_batched, agent_maps, pos, comm_range):
    agent_maps, pos, comm_range = batching.broadcast_unbatched(
        axis_size, in_batched, agent_maps, pos, comm_range
    )
    k = agent_maps.shape[1]
    near = jax.vmap(in_range)(pos, comm_range)  # [B, k, k]
    meets = jnp.any(near & ~jnp.eye(k, dtype=bool), axis=(1, 2))
    count = jnp.sum(meets, dtype=jnp.int32)
    chunk = max(1, axis_size // RENDEZVOUS_FRACTION)
    # The meeting envs first; the slots past them name env B, out of bounds (reads clipped,
    # writes dropped).
    order = jnp.nonzero(meets, size=axis_size + chunk, fill_value=axis_size)[0].astype(jnp.int32)

    def body(s):
        done, stacks = s
        envs = jax.lax.dynamic_slice(order, (done,), (chunk,))
        read = jnp.minimum(envs, axis_size - 1)
        merged = jax.vmap(_exchange)(stacks[read], near[read])
        return done + chunk, stacks.at[envs].set(merged, mode="drop")

    _, out = jax.lax.while_loop(lambda s: s[0] < count, body, (jnp.int32(0), agent_maps))
    return out, True
