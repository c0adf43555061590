"""A move: walking a path cell by cell with a LiDAR scan at each, into the agent's map and the
swarm map, counting the cells that became known (Eq. 1's new squares; what a move earns is in
``envs/rewards.py``, map merging in ``envs/rendezvous.py``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mars_jax.envs.types import EnvConfig
from mars_jax.world import batching, lidar, maps


class Walk(NamedTuple):
    """What a walk leaves behind (``walk``)."""

    # With ``walk(..., agent=i)``, agent_map and scanned are the swarm's [k, L, L] stacks.
    agent_map: jax.Array  # int8[L, L] the agent's map G_i after the walk's scans
    scanned: jax.Array  # uint8[L, L] cells it has scanned from (1)
    swarm_map: jax.Array  # int8[L, L] the swarm map U
    new: jax.Array  # int32 cells that became known in U (Eq. 1's new squares, the default reading)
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
    agent: jax.Array | None = None,
    one_map: bool = False,
) -> Walk:
    """Walk ``path[0..steps]`` scanning along the way (every ``cfg.scan_stride``-th cell and the
    last), merging each scan into the agent's map and the swarm map.

    A cell the agent has scanned from before cannot show it anything new, so such stops among
    the path's first ``cfg.path_bound + 1`` cells (all of a local path) are skipped; a longer
    global path scans its later stops whether or not they were scanned from (the same maps and
    counts either way, a cheaper set-up). ``count_own`` (static) also
    counts the cells new to the agent's own map (with one agent G_i is U and the two agree).

    With ``agent`` (int32), ``agent_map`` and ``scanned`` are the swarm's stacks [k, L, L] and
    agent ``agent``'s maps are walked in place in them; the returned ``agent_map`` and
    ``scanned`` are the stacks (the other agents' maps unchanged). A swarm's turn then writes
    no copy of the agent's maps back into its stacks.

    ``one_map`` (static; one agent, whose map G_i is the swarm map U): the scans merge into U
    only and the returned ``agent_map`` is a copy of it, one copy a walk instead of a second
    merge at every scan (``agent_map`` must equal ``swarm_map``; ``count_own`` is moot).

    Under ``jax.vmap`` a batching rule walks the whole batch at once without per-item selects
    of the maps (a vmapped ``while_loop`` would copy every map at every scan): the items are
    sorted by their number of scans, and after each halving of the items still scanning the
    loop goes on over that shorter prefix only, down to ``MIN_TIER`` items (``MIN_TIER_LARGE``
    in batches of ``LARGE_BATCH`` or more), so the batch does not pay its longest walk for
    every item. Scans patch the maps in place; no step touches a whole map.
    """
    stacked = agent is not None
    if not stacked:
        agent_map, scanned, agent = agent_map[None], scanned[None], 0
    agent = jnp.asarray(agent, jnp.int32)
    args = (truth, agent_map, scanned, agent, swarm_map, path, jnp.asarray(steps, jnp.int32))
    if one_map and agent_map.shape[0] != 1:
        raise ValueError(f"walk: one_map is for one agent, got {agent_map.shape[0]} maps")
    out = _walk_fn(cfg, count_own and not one_map, one_map)(*args)
    return out if stacked else out._replace(agent_map=out.agent_map[0], scanned=out.scanned[0])


@functools.cache
def _walk_fn(cfg: EnvConfig, count_own: bool, one_map: bool):
    return batching.whole_batch(lambda *args: _walk_batch(*args, cfg, count_own, one_map))


# The walk's shortest item prefix (``walk``'s batching rule; each prefix is a loop in the compiled
# program): 8 items, and 2 in batches of ``LARGE_BATCH`` or more. Greedy-1 at 100x100 and 512
# envs, prefixes down to 2 against down to 8, interleaved (``env_throughput.py --baseline``, two
# runs; AMD EPYC, 2 cores, 2026-12-21): floor plans 1.08 and 1.04x the decisions per second,
# caves 1.04 and 1.05x, mazes 1.00 and 1.02x. A floor plan's longest walk of a round scans 47
# times, a maze's 4. Smaller batches (the tests') keep the shorter program.
MIN_TIER = 8
MIN_TIER_LARGE = 2
LARGE_BATCH = 64


def _walk_batch(
    truth, agent_map, scanned, agent, swarm_map, path, steps, cfg: EnvConfig, count_own: bool, one_map: bool
) -> Walk:
    """``walk`` over a leading batch axis B (every argument batched; ``agent_map`` and
    ``scanned`` are stacks [B, k, L, L] of which agent ``agent`` int32[B] walks)."""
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
    seen = scanned[rows, agent[:, None], first[..., 0], first[..., 1]] != 0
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
            at = _window_at(cell, side, swarm_map.shape[1:])
            mine = jnp.stack([who, agent[who]], 1)  # the agent's maps in the stacks
            # The truth's windows read straight from the batch (``truth[who]`` would copy whole maps).
            lidar_scan = jax.vmap(lambda local: lidar.scan_of_patch(local, cfg.num_rays, cfg.lidar_range))
            codes = lidar_scan(_centred(_read(truth, who[:, None], at), at, maps.WALL))
            codes = jnp.where(active[:, None, None], codes, maps.UNKNOWN)  # done: merge nothing
            codes = _windowed(codes, at, maps.UNKNOWN)  # off the grid: dropped
            before = _read(swarm_map, who[:, None], at)
            fresh = (codes != maps.UNKNOWN) & (before == maps.UNKNOWN)
            new = new.at[who].add(jnp.sum(fresh, axis=(1, 2), dtype=jnp.int32))
            free = fresh & (codes == maps.FREE)
            new_free = new_free.at[who].add(jnp.sum(free, axis=(1, 2), dtype=jnp.int32))
            # Writing the merged window (read, then written: the write depends on the read) lets
            # XLA update the maps in place; a scatter-max beside a separate read copied them.
            swarm_map = _write(swarm_map, who[:, None], at, maps.merge(before, codes))
            if not one_map:
                own_before = _read(agent_map, mine, at)
                if count_own:
                    own = (codes != maps.UNKNOWN) & (own_before == maps.UNKNOWN)
                    new_own = new_own.at[who].add(jnp.sum(own, axis=(1, 2), dtype=jnp.int32))
                agent_map = _write(agent_map, mine, at, maps.merge(own_before, codes))
            h = scanned.shape[2]  # a row past the grid: dropped (items done scanning)
            row = jnp.where(active, cell[:, 0], h)
            scanned = scanned.at[who, agent[who], row, cell[:, 1]].set(1, mode="drop")
            return j + 1, agent_map, scanned, swarm_map, new, new_free, new_own

        return body

    sizes, floor = [b], MIN_TIER_LARGE if b >= LARGE_BATCH else MIN_TIER
    while sizes[-1] // 2 >= floor:
        sizes.append(sizes[-1] // 2)
    zero = jnp.zeros(b, jnp.int32)
    state = (jnp.int32(0), agent_map, scanned, swarm_map, zero, zero, zero)
    for t, m in enumerate(sizes):
        # Tier m serves the scans at which at most m items still scan: it ends where the
        # (next tier's size)-th item has no scan left.
        end = desc[sizes[t + 1]] if t + 1 < len(sizes) else desc[0]
        state = jax.lax.while_loop(lambda s, end=end: s[0] < end, scan(m), state)
    _, agent_map, scanned, swarm_map, new, new_free, new_own = state
    if one_map:
        agent_map = swarm_map[:, None]
    # Every scan marked its cell in ``scanned``; the stops skipped were marked already.
    return Walk(agent_map, scanned, swarm_map, new, new_free, new_own if count_own else new)


class _Window(NamedTuple):
    """Where the [P, P] patches centred on the items' cells (on the grid) meet the batch's maps
    ([B, H, W], or [B, k, H, W] stacks): each patch's largest window of grid cells (``size`` =
    min(P, H), min(P, W) cells, clamped inside the grid) and the patch's corner relative to the
    window's. Read as whole windows (one index per item) and written one window row at a time
    (one index per row), not cell by cell."""

    top: jax.Array  # int32[m, 2]: the window's top row and left column
    shift: jax.Array  # int32[m, 2]: the patch's top-left cell minus the window's
    size: tuple[int, int]  # the window's rows and columns (static)
    side: int  # P (static)


def _window_at(cells: jax.Array, side: int, shape: tuple[int, int]) -> _Window:
    size = (min(side, shape[0]), min(side, shape[1]))
    corner = cells - side // 2
    top = jnp.clip(corner, 0, jnp.array([shape[0] - size[0], shape[1] - size[1]]))
    return _Window(top, corner - top, size, side)


def _read(grids: jax.Array, lead: jax.Array, at: _Window) -> jax.Array:
    """The windows at ``at`` of the maps ``grids[lead]``: ``grids`` [*N, H, W] with n leading
    axes, ``lead`` int32[m, n] their indices (in range: out-of-range ones are clipped) ->
    [m, *at.size]."""
    n = lead.shape[1]
    dims = jax.lax.GatherDimensionNumbers(
        offset_dims=(1, 2), collapsed_slice_dims=tuple(range(n)), start_index_map=tuple(range(n + 2))
    )
    start = jnp.concatenate([lead, at.top], 1)
    return jax.lax.gather(grids, start, dims, (1,) * n + at.size, mode=jax.lax.GatherScatterMode.CLIP)


def _write(grids: jax.Array, lead: jax.Array, at: _Window, windows: jax.Array) -> jax.Array:
    """``grids`` with ``windows`` [m, *at.size] written at ``at`` of ``grids[lead]`` (``_read``'s
    arguments; the rows of ``lead`` distinct), in place.

    Written one window row at a time (one index per row, a scatter of [m * rows, columns]):
    XLA's CPU scatter of whole 2-D windows cost about three times as much here.
    """
    m, n = lead.shape
    rows, cols = at.size
    dims = jax.lax.ScatterDimensionNumbers(
        update_window_dims=(1,),
        inserted_window_dims=tuple(range(n + 1)),
        scatter_dims_to_operand_dims=tuple(range(n + 2)),
    )
    offset = jnp.zeros((rows, n + 2), jnp.int32).at[:, n].set(jnp.arange(rows, dtype=jnp.int32))
    start = (jnp.concatenate([lead, at.top], 1)[:, None, :] + offset).reshape(m * rows, n + 2)
    mode = jax.lax.GatherScatterMode.CLIP
    updates = windows.reshape(m * rows, cols)
    return jax.lax.scatter(grids, start, updates, dims, unique_indices=True, mode=mode)


def _centred(windows: jax.Array, at: _Window, fill: int) -> jax.Array:
    """The [m, P, P] patches centred on the cells from their windows; off the grid reads ``fill``."""
    r = at.side // 2  # the shift lies in [-r, size - 1 - r]
    pad = jnp.pad(windows, ((0, 0), (r, r), (r, r)), constant_values=fill)
    take = lambda p, d: jax.lax.dynamic_slice(p, (r + d[0], r + d[1]), (at.side, at.side))  # noqa: E731
    return jax.vmap(take)(pad, at.shift)


def _windowed(patches: jax.Array, at: _Window, fill: int) -> jax.Array:
    """``_centred``'s inverse: the [m, *at.size] windows of [m, P, P] centred patches (window
    cells the patch does not cover read ``fill``)."""
    r = at.side // 2
    lo = tuple(max(0, q - 1 - r) for q in at.size)
    pad = jnp.pad(patches, ((0, 0), (lo[0], lo[0]), (lo[1], lo[1])), constant_values=fill)
    take = lambda p, d: jax.lax.dynamic_slice(p, (lo[0] - d[0], lo[1] - d[1]), at.size)  # noqa: E731
    return jax.vmap(take)(pad, at.shift)
