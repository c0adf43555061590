"""Benchmark the world functions against their plain NumPy/Python versions, side by side.

    python benchmarks/world.py                       # sizes 50,100,200, 512 items
    python benchmarks/world.py --sizes 50 --num 64   # quicker

Times exclude compilation (a warm-up call first) and are medians over repeats. The plain
versions (mars_jax.testing.reference) run on a subset of the same inputs; figures are per item.
Writes JSON (default benchmarks/results/world.json) and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import machine, markdown_table, time_jax, time_python, write_json  # noqa: E402
from mars_jax.infra.cli import int_list  # noqa: E402
from mars_jax.testing import reference  # noqa: E402
from mars_jax.world import lattice, lidar, maps, maze, paths  # noqa: E402

WINDOW_BOX = 45  # the local window
WINDOW_BOUND = 100  # path-length bound of the local-window distance field


def half_explored(grids: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Maps that know the FREE cells within the median BFS distance of a start, and the walls
    next to them; plus one agent per map on a known FREE cell. Returns (maps, positions)."""
    k_start, k_agent = jax.random.split(key)
    size = grids.shape[-1]
    starts = jax.vmap(maze.sample_free_cell)(jax.random.split(k_start, len(grids)), grids)
    dist = jax.vmap(paths.bfs_distances, in_axes=(0, 0, None))(grids == maps.FREE, starts, size * size)

    def one(grid, d):
        reach = d >= 0
        median = jnp.nanmedian(jnp.where(reach, d.astype(jnp.float32), jnp.nan))
        known_free = reach & (d <= median)
        near = jnp.pad(known_free, 1)
        near = near[:-2, 1:-1] | near[2:, 1:-1] | near[1:-1, :-2] | near[1:-1, 2:]
        known_wall = (grid == maps.WALL) & near
        return jnp.where(known_free, maps.FREE, jnp.where(known_wall, maps.WALL, maps.UNKNOWN)).astype(
            jnp.int8
        )

    explored = jax.jit(jax.vmap(one))(grids, dist)
    agents = jax.vmap(maze.sample_free_cell)(jax.random.split(k_agent, len(grids)), explored)
    return explored, agents


def add_row(rows: list[dict], item: str, size: int, num: int, jax_batch_s: float, plain_s: float) -> None:
    """Append (and print) the row of ``item``: the JAX batch's seconds over ``num`` items beside
    one plain item's seconds, per item and their ratio."""
    per = jax_batch_s / num
    rows.append(
        dict(
            item=item,
            size=size,
            num=num,
            jax_batch_s=jax_batch_s,
            jax_us=per * 1e6,
            plain_us=plain_s * 1e6,
            speedup=plain_s / per,
        )
    )
    us, plain_us = per * 1e6, plain_s * 1e6
    print(
        f"  {item:<28} {size:>4}  jax {us:10.1f} us  plain {plain_us:10.1f} us  x{plain_s / per:7.1f}",
        flush=True,
    )


def bench_maze(
    rows: list[dict], size: int, keys: jax.Array, plain: int, repeats: int, seed: int
) -> jax.Array:
    """Time maze generation (a row into ``rows``); returns the mazes of ``keys``."""
    num = keys.shape[0]
    gen = jax.jit(lambda k: maze.generate_batch(k, size))
    t_jax = time_jax(gen, keys, repeats=repeats)
    lat = maze.lattice(size)
    rng = np.random.default_rng(seed)

    def plain_maze(_):
        right, down = rng.random((lat.n, lat.n - 1)), rng.random((lat.n - 1, lat.n))
        reference.render(*reference.prim_tree(right, down), size)

    t_plain = time_python(plain_maze, list(range(max(2, plain // 4))), repeats=3)
    add_row(rows, "maze generation", size, num, t_jax, t_plain)
    return gen(keys)


def bench_lidar(
    rows: list[dict], size: int, grids: jax.Array, pos: jax.Array, sub: list[int], repeats: int
) -> None:
    """Time LiDAR: one scan per agent (the revealed patch, and merged into a full map)."""
    num = len(grids)
    truth_np, pos_np = np.asarray(grids), np.asarray(pos)
    blank = np.zeros_like(truth_np[0])
    t_plain = time_python(lambda i: reference.lidar_reveal(blank, truth_np[i], pos_np[i]), sub * 4, repeats)
    scan_patch = jax.jit(jax.vmap(lidar.scan_patch))
    add_row(rows, "lidar scan (patch)", size, num, time_jax(scan_patch, grids, pos, repeats=repeats), t_plain)
    reveal = jax.jit(jax.vmap(lidar.reveal))
    t_jax = time_jax(reveal, jnp.zeros_like(grids), grids, pos, repeats=repeats)
    add_row(rows, "lidar scan (into map)", size, num, t_jax, t_plain)


def bench_bfs(
    rows: list[dict],
    size: int,
    grids: jax.Array,
    pos: jax.Array,
    k_half: jax.Array,
    sub: list[int],
    repeats: int,
) -> None:
    """Time the BFS queries on half-explored maps, and the full field from ``pos`` on the truth."""
    num = len(grids)
    explored, agents = half_explored(grids, k_half)
    known_free = explored == maps.FREE
    front = jax.vmap(maps.frontier)(explored)
    kf_np, front_np, ag_np = np.asarray(known_free), np.asarray(front), np.asarray(agents)
    local = jax.jit(jax.vmap(lambda f, p: paths.local_distances(f, p, WINDOW_BOX, WINDOW_BOUND)))
    centre = (WINDOW_BOX // 2, WINDOW_BOX // 2)

    def plain_local(i):
        box = np.asarray(_crop_np(kf_np[i], ag_np[i], WINDOW_BOX))
        reference.bfs_distances(box, centre, WINDOW_BOUND)

    t_jax = time_jax(local, known_free, agents, repeats=repeats)
    add_row(rows, "bfs local window field", size, num, t_jax, time_python(plain_local, sub, repeats))
    t_plain = time_python(lambda i: reference.nearest_target(kf_np[i], front_np[i], ag_np[i]), sub, repeats)
    near = jax.jit(jax.vmap(lambda f, t, p: paths.nearest_target(f, t, p, size * size)))
    t_jax = time_jax(near, known_free, front, agents, repeats=repeats)
    add_row(rows, "bfs nearest frontier", size, num, t_jax, t_plain)
    near_lattice = jax.jit(jax.vmap(lambda f, t, p: lattice.nearest_target_lattice(f, t, p, size * size)))
    t_jax = time_jax(near_lattice, known_free, front, agents, repeats=repeats)
    add_row(rows, "bfs nearest frontier, lattice", size, num, t_jax, t_plain)
    dist = np.asarray(near(known_free, front, agents)[2])
    rows[-1]["frontier_dist_mean"] = float(dist.mean())
    rows[-1]["frontier_dist_max"] = int(dist.max())
    print(
        f"    nearest-frontier distance: mean {dist.mean():.0f}, max {dist.max()} (a batch waits for its max)"
    )
    truth_np, pos_np = np.asarray(grids), np.asarray(pos)
    free = grids == maps.FREE
    free_np = truth_np == maps.FREE
    full = jax.jit(jax.vmap(lambda f, p: paths.bfs_distances(f, p, size * size)))
    t_jax = time_jax(full, free, pos, repeats=max(1, repeats // 2))
    t_plain = time_python(
        lambda i: reference.bfs_distances(free_np[i], pos_np[i]), sub[: max(2, len(sub) // 4)], 1
    )
    add_row(rows, "bfs full field (worst case)", size, num, t_jax, t_plain)


def bench_size(size: int, num: int, plain: int, repeats: int, seed: int) -> list[dict]:
    """The rows of every timed item at maze side ``size``: ``num`` items a JAX batch, ``plain``
    of them (fewer for the slow ones) for the plain versions."""
    key = jax.random.key(seed)
    k_maze, k_pos, k_half = jax.random.split(key, 3)
    keys = jax.random.split(k_maze, num)
    rows = []
    grids = bench_maze(rows, size, keys, plain, repeats, seed)
    pos = jax.vmap(maze.sample_free_cell)(jax.random.split(k_pos, num), grids)
    sub = list(range(min(plain, num)))
    bench_lidar(rows, size, grids, pos, sub, repeats)
    bench_bfs(rows, size, grids, pos, k_half, sub, repeats)
    return rows


def _crop_np(grid: np.ndarray, center, size: int) -> np.ndarray:
    half = size // 2
    out = np.zeros((size, size), grid.dtype)
    h, w = grid.shape
    r0, c0 = center[0] - half, center[1] - half
    rs, re = max(r0, 0), min(r0 + size, h)
    cs, ce = max(c0, 0), min(c0 + size, w)
    out[rs - r0 : re - r0, cs - c0 : ce - c0] = grid[rs:re, cs:ce]
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="50,100,200", help="comma-separated maze sizes (>= 15)")
    parser.add_argument("--num", type=int, default=512, help="mazes / agents per batch")
    parser.add_argument("--plain", type=int, default=32, help="items timed for the plain versions")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="benchmarks/results/world.json")
    args = parser.parse_args(argv)
    try:
        sizes = int_list(args.sizes, "--sizes", maze.MIN_SIZE)
        if args.num < 1 or args.plain < 1 or args.repeats < 1:
            raise ValueError("--num, --plain and --repeats must be at least 1")
    except ValueError as err:
        print(f"world.py: error: {err}", file=sys.stderr)
        return 2
    info = machine()
    print(f"world benchmark on {info['cpu']} ({info['cores']} cores, {info['backend']}), {info['date']}")
    rows = []
    for size in sizes:
        rows += bench_size(size, args.num, args.plain, args.repeats, args.seed)
    cols = [
        ("item", "work"),
        ("size", "L"),
        ("num", "batch"),
        ("jax_batch_s", "JAX batch (s)"),
        ("jax_us", "JAX per item (us)"),
        ("plain_us", "plain per item (us)"),
        ("speedup", "speed-up"),
    ]
    print()
    print(markdown_table(rows, cols))
    path = write_json(args.out, {"benchmark": "world", "machine": info, "args": vars(args), "rows": rows})
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
