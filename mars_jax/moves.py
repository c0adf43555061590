"""A move and what it earns: walking a path with LiDAR scans, the reward, rendez-vous.

The reward is the paper's Eq. 1 (``reward`` below): -10 for an infeasible action (the agent
stays), otherwise ``new_squares - steps``, where new_squares counts the cells that became known
in the swarm map during the move.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mars_jax import batching, lidar, maps
from mars_jax.types import EnvConfig, EnvParams


class Walk(NamedTuple):
    """What a walk leaves behind (``walk``)."""

    agent_map: jax.Array  # int8[L, L] the agent's map G_i after the walk's scans
    scanned: jax.Array  # uint8[L, L] cells it has scanned from (1)
    swarm_map: jax.Array  # int8[L, L] the swarm map U
    new: jax.Array  # int32 cells that became known in U (Eq. 1's new squares, SPEC's reading)
    new_free: jax.Array  # int32 how many of them are FREE (U's coverage count)
    new_own: jax.Array  # int32 cells that became known in G_i (with ``count_own``; else ``new``)


def walk(
    truth: jax.Array,
    agent_map: jax.Array,
    scanned: jax.Array,
    swarm_map: jax.Array,
    path: jax.Array,
    steps: jax.Array,
    cfg: EnvConfig,
    count_own: bool = False,
) -> Walk:
    """Walk ``path[0..steps]`` scanning along the way (every ``cfg.scan_stride``-th cell and the
    last), merging each scan into the agent's map and the swarm map.

    A cell the agent has scanned from before cannot show it anything new, so such stops among
    the path's first ``cfg.path_bound + 1`` cells (all of a local path) are skipped; a longer
    global path scans its later stops whether or not they were scanned from (the same maps and
    counts either way, a cheaper set-up). ``count_own`` (static) also
    counts the cells new to the agent's own map (with one agent G_i is U and the two agree).

    Under ``jax.vmap`` a batching rule walks the whole batch at once without per-item selects
    of the maps (a vmapped ``while_loop`` would copy every map at every scan): the items are
    sorted by their number of scans, and after each halving of the items still scanning the
    loop goes on over that shorter prefix only, so the batch does not pay its longest walk for
    every item. Scans patch the maps in place; no step touches a whole map.
    """
    args = (truth, agent_map, scanned, swarm_map, path, jnp.asarray(steps, jnp.int32))
    return _walk_fn(cfg, count_own)(*args)


@functools.cache
def _walk_fn(cfg: EnvConfig, count_own: bool):
    return batching.whole_batch(lambda *args: _walk_batch(*args, cfg, count_own))


MIN_TIER = 8  # the walk's shortest item prefix (``walk``'s batching rule)


def _walk_batch(truth, agent_map, scanned, swarm_map, path, steps, cfg: EnvConfig, count_own: bool) -> Walk:
    """``walk`` over a leading batch axis B (every argument batched)."""
    b, n = path.shape[:2]
    stride = cfg.scan_stride
    rows = jnp.arange(b)[:, None]
    # Which scan stops are new is looked up for the path's first ``head`` cells only (every
    # local path fits; a longer global path scans its later stops whether or not they were
    # scanned before, which changes no map and no count): the set-up costs B * head, not
    # B * max_path.
    head = min(n, cfg.path_bound + 1)
    idx = jnp.arange(head)
    last = steps[:, None]
    stops = (idx >= 1) & (idx <= last) & ((idx % stride == 0) | (idx == last))
    first = path[:, :head]
    seen = scanned[rows, first[..., 0], first[..., 1]] != 0
    todo = stops & ~seen
    rank = jnp.cumsum(todo, axis=1) - 1
    order = jnp.zeros((b, head), jnp.int32).at[rows, jnp.where(todo, rank, head)].set(idx, mode="drop")
    in_head = jnp.sum(todo, axis=1, dtype=jnp.int32)
    # Stops past the head: the multiples of the stride from ``tail0`` to the last step, and the
    # last step itself when it is not one.
    tail0 = -(-head // stride) * stride
    multiples = jnp.where(steps >= tail0, steps // stride - tail0 // stride + 1, 0)
    in_tail = multiples + ((steps >= head) & (steps % stride != 0))
    count = in_head + in_tail
    perm = jnp.argsort(-count, stable=True).astype(jnp.int32)  # most scans first
    desc = count[perm]
    radius = lidar.ray_table(cfg.num_rays, cfg.lidar_range).radius
    side = 2 * radius + 1

    def scan(m: int):
        """One scan j (the carry's) of the ``m`` items with the most scans."""
        who = perm[:m]
        left = desc[:m]

        def body(s):
            j, agent_map, scanned, swarm_map, new, new_free, new_own = s
            t = j - in_head[who]  # the scan's place past the head (negative: in the head)
            past = jnp.where(t < multiples[who], tail0 + t * stride, steps[who])
            at_step = jnp.where(t < 0, order[who, jnp.minimum(j, head - 1)], past)
            cell = path[who, at_step]  # [m, 2]
            active = j < left
            at = _patch_at(who, cell, side, swarm_map.shape[1:])
            # The truth's patches read straight from the batch (``truth[who]`` would copy whole maps).
            lidar_scan = jax.vmap(lambda local: lidar.scan_of_patch(local, cfg.num_rays, cfg.lidar_range))
            codes = lidar_scan(_read(truth, at))
            codes = jnp.where(active[:, None, None], codes, maps.UNKNOWN)  # done: merge nothing
            before = _read(swarm_map, at)  # off the grid: WALL, never new
            fresh = (codes != maps.UNKNOWN) & (before == maps.UNKNOWN)
            new = new.at[who].add(jnp.sum(fresh, axis=(1, 2), dtype=jnp.int32))
            free = fresh & (codes == maps.FREE)
            new_free = new_free.at[who].add(jnp.sum(free, axis=(1, 2), dtype=jnp.int32))
            # Writing the merged patch (read, then written: the write depends on the read) lets
            # XLA update the maps in place; a scatter-max beside a separate read copied them.
            swarm_map = _write(swarm_map, at, maps.merge(before, codes))
            own_before = _read(agent_map, at)
            if count_own:
                own = (codes != maps.UNKNOWN) & (own_before == maps.UNKNOWN)
                new_own = new_own.at[who].add(jnp.sum(own, axis=(1, 2), dtype=jnp.int32))
            agent_map = _write(agent_map, at, maps.merge(own_before, codes))
            h = scanned.shape[1]  # a row past the grid: dropped (items done scanning)
            scanned = scanned.at[who, jnp.where(active, cell[:, 0], h), cell[:, 1]].set(1, mode="drop")
            return j + 1, agent_map, scanned, swarm_map, new, new_free, new_own

        return body

    sizes = [b]
    while sizes[-1] // 2 >= MIN_TIER:
        sizes.append(sizes[-1] // 2)
    zero = jnp.zeros(b, jnp.int32)
    state = (jnp.int32(0), agent_map, scanned, swarm_map, zero, zero, zero)
    for t, m in enumerate(sizes):
        # Tier m serves the scans at which at most m items still scan: it ends where the
        # (next tier's size)-th item has no scan left.
        end = desc[sizes[t + 1]] if t + 1 < len(sizes) else desc[0]
        state = jax.lax.while_loop(lambda s, end=end: s[0] < end, scan(m), state)
    _, agent_map, scanned, swarm_map, new, new_free, new_own = state
    # Every scan marked its cell in ``scanned``; the stops skipped were marked already.
    return Walk(agent_map, scanned, swarm_map, new, new_free, new_own if count_own else new)


class _PatchAt(NamedTuple):
    """Where a [m, P, P] patch centred on each item's cell lies in the batch's maps."""

    item: jax.Array  # int32[m, 1, 1] the maps' batch index
    rows: jax.Array  # int32[m, P, 1] row, clipped to the grid
    cols: jax.Array  # int32[m, 1, P] column, clipped
    inside: jax.Array  # bool[m, P, P] on the grid


def _patch_at(who: jax.Array, cells: jax.Array, side: int, shape: tuple[int, int]) -> _PatchAt:
    h, w = shape
    offs = jnp.arange(side) - side // 2
    rows, cols = cells[:, 0, None] + offs, cells[:, 1, None] + offs  # [m, P]
    inside = ((rows >= 0) & (rows < h))[:, :, None] & ((cols >= 0) & (cols < w))[:, None, :]
    rows, cols = jnp.clip(rows, 0, h - 1), jnp.clip(cols, 0, w - 1)
    return _PatchAt(who[:, None, None], rows[:, :, None], cols[:, None, :], inside)


def _read(grids: jax.Array, at: _PatchAt) -> jax.Array:
    """The patches of ``grids`` int8[B, L, L] at ``at``; off the grid reads WALL."""
    return jnp.where(at.inside, grids[at.item, at.rows, at.cols], maps.WALL).astype(grids.dtype)


def _write(grids: jax.Array, at: _PatchAt, patch: jax.Array) -> jax.Array:
    """``grids`` with the patches written at ``at`` (off-grid cells dropped), in place."""
    h = grids.shape[1]
    rows = jnp.where(at.inside, at.rows, h)  # h is out of bounds: dropped
    return grids.at[at.item, rows, at.cols].set(patch, mode="drop")


def reward(feasible: jax.Array, new_squares: jax.Array, steps: jax.Array, params: EnvParams) -> jax.Array:
    """Eq. 1: ``infeasible_reward`` (-10) if the action is infeasible, else new_squares - steps."""
    return jnp.where(feasible, (new_squares - steps).astype(jnp.float32), params.infeasible_reward)


def in_range(pos: jax.Array, comm_range: jax.Array) -> jax.Array:
    """bool[k, k]: pairs of agents within Euclidean ``comm_range`` (an agent is in its own)."""
    delta = (pos[:, None, :] - pos[None, :, :]).astype(jnp.float32)
    return jnp.sum(delta * delta, axis=-1) <= comm_range * comm_range


def rendezvous(agent_maps: jax.Array, pos: jax.Array, comm_range: jax.Array) -> jax.Array:
    """Every pair within range merges maps: agent i gets the union of the maps of all agents
    within range of it (maps int8[k, L, L] as they were before this exchange)."""
    k = agent_maps.shape[0]
    if k == 1:  # one agent: nothing to exchange
        return agent_maps
    near = in_range(pos, comm_range)
    # One select and max per pair (k is static): a max over a broadcast [k, k, L, L] select ran
    # 12x slower on XLA's CPU backend (a probe on [512, 5, 100, 100] maps: 47 against 3.7 ms).
    merged = []
    for i in range(k):
        union = jnp.where(near[i, i], agent_maps[i], maps.UNKNOWN)
        for j in range(k):
            if j != i:
                union = jnp.maximum(union, jnp.where(near[i, j], agent_maps[j], maps.UNKNOWN))
        merged.append(union)
    return jnp.stack(merged)
