"""Agent decisions per second of greedy-1 and greedy-k, JAX beside the NumPy reference.

    python benchmarks/env_throughput.py                                  # the full grid
    python benchmarks/env_throughput.py --sizes 100 --num-envs 512 --agents 1
    python benchmarks/env_throughput.py --sizes 100 --num-envs 512 --agents 1 --worlds maze,rooms,caves

JAX: ``jit(vmap(SwarmEnv.play_round))`` on fresh mazes, ``--rounds`` rounds after a warm-up
call (compilation excluded), median of repeats. Reference: ``mars_jax.testing.reference.ReferenceSwarm``
on the first mazes of the same batch, the same rounds. Decisions are counted from the agents'
metrics (an agent that has finished its maze stops deciding). JSON to benchmarks/results/.
``--worlds`` times each world family (``mars_jax.world.worlds``) and reports its rate beside the
maze's at the same size, agents and envs (``vs_maze``); all worlds of a row are timed in one
alternation, call by call, so that the ratio does not depend on the machine's drift.

``--baseline REV`` also builds the same rounds with git revision REV's ``mars_jax`` (exported
with ``git archive`` and imported beside this tree's in this process), on the same mazes, and
times both in alternation, call by call, so that the machine's drift falls on both alike; it
checks that both make the same decisions and reports this tree's rate over REV's as the median
of the per-pair ratios.
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import (  # noqa: E402
    check_revision,
    load_library,
    machine,
    markdown_table,
    paired_ratio,
    write_json,
)
from mars_jax.envs import rollout  # noqa: E402
from mars_jax.envs.base import GREEDY  # noqa: E402
from mars_jax.envs.swarm import SwarmEnv  # noqa: E402
from mars_jax.infra.cli import int_list  # noqa: E402
from mars_jax.world import maps, maze, worlds  # noqa: E402

MODULES = {
    "base": "envs.base",
    "rollout": "envs.rollout",
    "swarm": "envs.swarm",
}  # what a revision's library lends the timing (``load_library``)
from mars_jax.testing import reference  # noqa: E402


def round_runner(lib: dict, size: int, k: int, num_envs: int, rounds: int, seed: int, world: str = "maze"):
    """(run, states) of one library (``lib``: its ``env`` and ``rollout`` modules): ``run`` plays
    ``rounds`` greedy rounds of ``jit(vmap(SwarmEnv.play_round))`` from the fresh mazes ``states``
    (compiled and warmed up here)."""
    env = lib["swarm"].SwarmEnv(size=size, num_agents=k, **({} if world == "maze" else {"world": world}))
    params = env.default_params
    actions = jnp.full((num_envs, k), lib["base"].GREEDY, jnp.int32)
    play = jax.vmap(env.play_round, in_axes=(0, 0, None))

    @jax.jit
    def run(states):
        def body(_, s):
            return play(s, actions, params)[0]

        return jax.lax.fori_loop(0, rounds, body, states)

    states = lib["rollout"].new_mazes(env, jax.random.key(seed), num_envs, params)
    jax.block_until_ready(run(states))  # compile and warm up
    return run, states


def jax_rates(entries: dict, size: int, k: int, num_envs: int, rounds: int, repeats: int, seed: int) -> dict:
    """The greedy rounds of every entry ({key: (library, world)}) on fresh worlds, timed in
    alternation call by call, so that the machine's drift falls on every entry alike:
    {key: (decisions/s from the median time, [seconds per call], states, decisions, cells the
    swarm maps came to know)}. Entries of
    the same world play the same worlds and should make the same decisions (a warning says
    where they do not: they do other work)."""
    built = {
        key: round_runner(lib, size, k, num_envs, rounds, seed, world)
        for key, (lib, world) in entries.items()
    }
    times = {key: [] for key in built}
    decisions, known = {}, {}
    for _ in range(repeats):
        for key, (run, states) in built.items():
            start = time.perf_counter()
            out = jax.block_until_ready(run(states))
            times[key].append(time.perf_counter() - start)
            decisions[key] = int(out.metrics.decisions.sum() - states.metrics.decisions.sum())
            gained = jnp.sum(out.swarm_map != maps.UNKNOWN) - jnp.sum(states.swarm_map != maps.UNKNOWN)
            known[key] = int(gained)
    for world in {w for _, w in entries.values()}:
        made = {key: d for key, d in decisions.items() if entries[key][1] == world}
        if len(set(made.values())) > 1:  # a revision that plays otherwise does other work
            print(f"  warning: the revisions make different decisions in {world}: {made}", flush=True)
    return {
        key: (decisions[key] / statistics.median(ts), ts, built[key][1], decisions[key], known[key])
        for key, ts in times.items()
    }


def reference_rate(states, k: int, rounds: int, count: int) -> float:
    total_time, total_decisions = 0.0, 0
    for e in range(count):
        ref = reference.ReferenceSwarm(np.asarray(states.truth[e]), np.asarray(states.agents.pos[e]))
        start = time.perf_counter()
        for _ in range(rounds):
            ref.play_round([GREEDY] * k)
        total_time += time.perf_counter() - start
        total_decisions += sum(ref.metrics["decisions"])
    return total_decisions / total_time


def profile_parts(size: int, num_envs: int, warm_rounds: int = 20, world: str = "maze") -> tuple[dict, str]:
    """({part: call} of a greedy-1 round in ``world``, each part of a decision alone, batched,
    compiled and warmed up; the local moves' steps, mean / max)."""
    from mars_jax.envs import planners, walking

    env = SwarmEnv(size=size, num_agents=1, world=world)
    cfg, params = env.cfg, env.default_params
    play = jax.jit(jax.vmap(env.play_round, in_axes=(0, None, None)))
    greedy = jnp.array([GREEDY])
    states = rollout.new_mazes(env, jax.random.key(0), num_envs, params)
    for _ in range(warm_rounds):  # mid-exploration maps
        states = play(states, greedy, params)[0]
    grid, pos, scanned = states.agents.map[:, 0], states.agents.pos[:, 0], states.agents.scanned[:, 0]
    plan_fn = jax.jit(jax.vmap(lambda g, p: planners.local_plan(g, p, cfg)))
    plan = plan_fn(grid, pos)
    path_fn = jax.jit(jax.vmap(lambda pl, goal: planners.local_path(pl, goal, cfg)))
    path, steps = path_fn(plan, plan.greedy_goal)
    global_fn = jax.jit(jax.vmap(lambda g, p: planners.greedy_global(g, p, cfg)))
    dead_ends = jnp.where(plan.dead_end[:, None], pos, -1)
    walk_fn = jax.jit(
        jax.vmap(lambda t, g, s, u, pa, st: walking.walk(t, g, s, u, pa, st, cfg, one_map=True))
    )
    parts = {
        "whole round (greedy-1)": lambda: play(states, greedy, params),
        "local plan (lattice in mazes, box BFS elsewhere)": lambda: plan_fn(grid, pos),
        "local path (trace back)": lambda: path_fn(plan, plan.greedy_goal),
        f"global planner, the round's dead ends ({int(plan.dead_end.sum())})": lambda: global_fn(
            grid, dead_ends
        ),
        "global planner, every agent": lambda: global_fn(grid, pos),
        "walk + scans (greedy local move)": lambda: walk_fn(
            states.truth, grid, scanned, states.swarm_map, path, steps
        ),
    }
    for call in parts.values():
        jax.block_until_ready(call())
    return parts, f"{float(steps.mean()):.1f} / {int(steps.max())}"


def profile_step(size: int, num_envs: int, worlds_: list[str], repeats: int = 7) -> list[dict]:
    """Where a greedy-1 round's time goes in each world: the parts of ``profile_parts``, every
    world's timed in one alternation (so that the machine's drift falls on all alike), the
    median ms of ``repeats`` calls each."""
    built = {w: profile_parts(size, num_envs, world=w) for w in worlds_}
    times = {(w, name): [] for w, (parts, _) in built.items() for name in parts}
    for _ in range(repeats):
        for (w, name), ts in times.items():
            start = time.perf_counter()
            jax.block_until_ready(built[w][0][name]())
            ts.append(time.perf_counter() - start)
    rows = [
        dict(part=name, world=w, size=size, num_envs=num_envs, ms=statistics.median(ts) * 1e3)
        for (w, name), ts in times.items()
    ]
    rows += [
        dict(part="local move steps: mean / max", world=w, size=size, num_envs=num_envs, ms=None, note=steps)
        for w, (_, steps) in built.items()
    ]
    return rows


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="50,100,200")
    parser.add_argument("--num-envs", default="1,64,512,4096")
    parser.add_argument("--agents", default="1,5", help="greedy-k swarm sizes")
    parser.add_argument("--worlds", default="maze", help="world families, comma-separated (maze first)")
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--reference-mazes", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="benchmarks/results/env_throughput.json")
    parser.add_argument("--profile", action="store_true", help="also time the parts of a round")
    parser.add_argument("--profile-size", type=int, default=100)
    parser.add_argument("--profile-envs", type=int, default=512)
    parser.add_argument("--baseline", metavar="REV", help="also time git revision REV's JAX, interleaved")
    return parser


def check_args(args: argparse.Namespace) -> tuple[list[int], list[int], list[int]] | None:
    """(sizes, num_envs, agents) of ``args`` (and ``args.world_list``); None once the first
    problem is printed as a usage error."""
    try:
        sizes = int_list(args.sizes, "--sizes", maze.MIN_SIZE)
        nums = int_list(args.num_envs, "--num-envs")
        ks = int_list(args.agents, "--agents")
        args.world_list = [w.strip() for w in args.worlds.split(",") if w.strip()]
        bad = [w for w in args.world_list if w not in worlds.WORLDS or w == "bank"]
        if bad or not args.world_list:
            raise ValueError(f"--worlds takes maze, rooms, caves, got {args.worlds!r}")
        if args.rounds < 1 or args.repeats < 1 or args.reference_mazes < 1:
            raise ValueError("--rounds, --repeats and --reference-mazes must be at least 1")
    except ValueError as err:
        print(f"env_throughput.py: error: {err}", file=sys.stderr)
        return None
    if args.baseline and not check_revision(args.baseline):
        print(f"env_throughput.py: error: --baseline {args.baseline} is not a git revision", file=sys.stderr)
        return None
    return sizes, nums, ks


def grid_row(
    size: int, k: int, n: int, rates: dict, ref_rate: float, baseline: str | None, world: str = "maze"
) -> dict:
    """One row of the grid from ``jax_rates``'s ``rates`` (keyed by (world, library)) and the
    reference's rate. Beside the maze (timed in the same alternation): ``vs_maze``, this world's
    decisions per second over the maze's, from the median of the per-call time ratios."""
    rate, ours, _, made, known = rates[(world, "this")]
    row = dict(
        world=world,
        size=size,
        agents=k,
        num_envs=n,
        jax_dps=rate,
        reference_dps=ref_rate,
        speedup=rate / ref_rate if ref_rate else float("nan"),
        cells_per_decision=known / made if made else float("nan"),
    )
    if baseline and (world, baseline) in rates:
        theirs = rates[(world, baseline)][1]
        row.update(
            baseline=baseline,
            baseline_dps=rates[(world, baseline)][0],
            # this tree's rate over REV's: the median of the per-pair time ratios REV / this
            vs_baseline=paired_ratio(theirs, ours),
        )
    if world != "maze" and ("maze", "this") in rates:
        _, maze_times, _, maze_made, maze_known = rates[("maze", "this")]
        row["vs_maze"] = made / maze_made * paired_ratio(maze_times, ours) if maze_made else float("nan")
        # the same per cell the swarm map came to know (what the decisions explored)
        per_cell = known / maze_known if maze_known else float("nan")
        row["vs_maze_per_cell"] = per_cell * paired_ratio(maze_times, ours)
    return row


def print_row(row: dict, baseline: str | None) -> None:
    """The progress line of one grid row."""
    size, k, n, rate, ref_rate = (row[c] for c in ("size", "agents", "num_envs", "jax_dps", "reference_dps"))
    msg = f"  {row['world']:<5} L={size:<4} k={k} envs={n:<5} jax {rate:10.0f} dec/s"
    msg += f"  reference {ref_rate:8.0f} dec/s"
    extra = f"  ({row['vs_baseline']:.2f}x {baseline})" if "vs_baseline" in row else ""
    extra += f"  ({row['vs_maze']:.2f}x the maze)" if "vs_maze" in row else ""
    print(f"{msg}  x{row['speedup']:6.1f}{extra}", flush=True)


def has_worlds(lib: dict) -> bool:
    """Whether a library's envs take a ``world`` (revisions before the worlds do not)."""
    try:
        lib["swarm"].SwarmEnv(size=15, num_agents=1, world="caves")
    except TypeError:
        return False
    return True


def measure_grid(
    args: argparse.Namespace, libs: dict, info: dict, sizes: list[int], nums: list[int], ks: list[int]
) -> list[dict]:
    """Every (world, size, agents, num_envs) row, the JSON written after each (size, agents,
    num_envs) (an interrupted run keeps what it measured). Every world and revision of a
    (size, agents, num_envs) is timed in one alternation; the reference is timed once per
    (world, size, agents), on the first batch."""
    rows = []
    # a revision older than the worlds times the mazes only
    entries = {
        (world, name): (lib, world)
        for world in args.world_list
        for name, lib in libs.items()
        if world == "maze" or has_worlds(lib)
    }
    for size, k in itertools.product(sizes, ks):
        ref_rates = {}
        for n in nums:
            rates = jax_rates(entries, size, k, n, args.rounds, args.repeats, args.seed)
            for world in args.world_list:
                if world not in ref_rates:
                    states = rates[(world, "this")][2]
                    count = min(args.reference_mazes, n)
                    ref_rates[world] = reference_rate(states, k, args.rounds, count)
                row = grid_row(size, k, n, rates, ref_rates[world], args.baseline, world)
                rows.append(row)
                print_row(row, args.baseline)
            write_json(
                args.out, {"benchmark": "env_throughput", "machine": info, "args": vars(args), "rows": rows}
            )
    return rows


def print_grid(rows: list[dict], baseline: str | None) -> None:
    """The grid as a Markdown table, after a blank line."""
    cols = [
        ("world", "world"),
        ("size", "L"),
        ("agents", "k"),
        ("num_envs", "envs"),
        ("jax_dps", "JAX decisions/s"),
        ("reference_dps", "reference decisions/s"),
        ("speedup", "speed-up"),
        ("cells_per_decision", "cells known per decision"),
    ]
    if any("vs_maze" in r for r in rows):
        cols += [("vs_maze", "vs the maze"), ("vs_maze_per_cell", "vs the maze per cell known")]
    if baseline:
        cols += [("baseline_dps", f"{baseline} decisions/s"), ("vs_baseline", f"vs {baseline}")]
    print()
    print(markdown_table(rows, cols))


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    lists = check_args(args)
    if lists is None:
        return 2
    sizes, nums, ks = lists
    info = machine()
    libs = {"this": load_library(None, MODULES)}
    if args.baseline:
        libs[args.baseline] = load_library(args.baseline, MODULES)
    print(f"env throughput on {info['cpu']} ({info['cores']} cores, {info['backend']}), {info['date']}")
    rows = measure_grid(args, libs, info, sizes, nums, ks)
    print_grid(rows, args.baseline)
    payload = {"benchmark": "env_throughput", "machine": info, "args": vars(args), "rows": rows}
    if args.profile:
        payload["profile"] = profile_step(args.profile_size, args.profile_envs, args.world_list)
        print(f"\nwhere a greedy-1 round goes (L={args.profile_size}, {args.profile_envs} envs):")
        cols = [("world", "world"), ("part", "part"), ("ms", "ms per batch"), ("note", "")]
        print(markdown_table(payload["profile"], cols))
    path = write_json(args.out, payload)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
