"""Agent decisions per second of greedy-1 and greedy-k, JAX beside the NumPy reference.

    python benchmarks/env_throughput.py                                  # the full grid
    python benchmarks/env_throughput.py --sizes 100 --num-envs 512 --agents 1

JAX: ``jit(vmap(SwarmEnv.play_round))`` on fresh mazes, ``--rounds`` rounds after a warm-up
call (compilation excluded), median of repeats. Reference: ``mars_jax.testing.reference.ReferenceSwarm``
on the first mazes of the same batch, the same rounds. Decisions are counted from the agents'
metrics (an agent that has finished its maze stops deciding). JSON to benchmarks/results/.

``--baseline REV`` also runs this script of git revision REV (its own ``mars_jax``, exported
with ``git archive`` to a temporary directory) on the same settings, one after the other in the
same run, and reports the JAX rate of this tree over REV's beside the reference ratio.
"""

from __future__ import annotations

import argparse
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
    machine,
    markdown_table,
    run_with_library_of,
    write_json,
)
from mars_jax import maze, rollout  # noqa: E402
from mars_jax.cli import int_list  # noqa: E402
from mars_jax.env import GREEDY, SwarmEnv  # noqa: E402
from mars_jax.testing import reference  # noqa: E402


def jax_rate(env: SwarmEnv, num_envs: int, rounds: int, repeats: int, seed: int) -> tuple[float, object]:
    params = env.default_params
    k = env.cfg.num_agents
    actions = jnp.full((num_envs, k), GREEDY, jnp.int32)
    play = jax.vmap(env.play_round, in_axes=(0, 0, None))

    @jax.jit
    def run(states):
        def body(_, s):
            return play(s, actions, params)[0]

        return jax.lax.fori_loop(0, rounds, body, states)

    states = rollout.new_mazes(env, jax.random.key(seed), num_envs, params)
    jax.block_until_ready(run(states))  # compile and warm up
    times, decisions = [], 0
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(run(states))
        times.append(time.perf_counter() - start)
        decisions = int(out.metrics.decisions.sum() - states.metrics.decisions.sum())
    return decisions / statistics.median(times), states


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


def baseline_rates(rev: str, args: argparse.Namespace) -> dict[tuple[int, int, int], float]:
    """JAX decisions/s of revision ``rev`` of this benchmark (and of the library) on ``args``'s
    settings, keyed by (size, agents, envs); run in a subprocess from a ``git archive`` export."""
    argv = ["--sizes", args.sizes, "--num-envs", args.num_envs, "--agents", args.agents]
    argv += ["--rounds", str(args.rounds), "--repeats", str(args.repeats), "--reference-mazes", "1"]
    argv += ["--seed", str(args.seed)]
    rows = run_with_library_of(rev, "benchmarks/env_throughput.py", argv, this_script=False)["rows"]
    return {(r["size"], r["agents"], r["num_envs"]): r["jax_dps"] for r in rows}


def profile_step(size: int, num_envs: int, warm_rounds: int = 20) -> list[dict]:
    """Where a greedy-1 round's time goes: each part of a decision timed alone, batched."""
    from benchmarks.common import time_jax
    from mars_jax import moves, planners

    env = SwarmEnv(size=size, num_agents=1)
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
    walk_fn = jax.jit(jax.vmap(lambda t, g, s, u, pa, st: moves.walk(t, g, s, u, pa, st, cfg)))
    parts = [
        ("whole round (greedy-1)", lambda: play(states, greedy, params)),
        ("local plan (box BFS, clusters)", lambda: plan_fn(grid, pos)),
        ("local path (trace back)", lambda: path_fn(plan, plan.greedy_goal)),
        ("global planner, no agent at a dead end", lambda: global_fn(grid, jnp.full_like(pos, -1))),
        ("global planner, every agent", lambda: global_fn(grid, pos)),
        (
            "walk + scans (greedy local move)",
            lambda: walk_fn(states.truth, grid, scanned, states.swarm_map, path, steps),
        ),
    ]
    rows = [dict(part=name, size=size, num_envs=num_envs, ms=time_jax(fn) * 1e3) for name, fn in parts]
    rows.append(
        dict(
            part="local move steps: mean / max",
            size=size,
            num_envs=num_envs,
            ms=None,
            note=f"{float(steps.mean()):.1f} / {int(steps.max())}",
        )
    )
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", default="50,100,200")
    parser.add_argument("--num-envs", default="1,64,512,4096")
    parser.add_argument("--agents", default="1,5", help="greedy-k swarm sizes")
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--reference-mazes", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="benchmarks/results/env_throughput.json")
    parser.add_argument("--profile", action="store_true", help="also time the parts of a round")
    parser.add_argument("--profile-size", type=int, default=100)
    parser.add_argument("--profile-envs", type=int, default=512)
    parser.add_argument("--baseline", metavar="REV", help="also run git revision REV's JAX side by side")
    args = parser.parse_args(argv)
    try:
        sizes = int_list(args.sizes, "--sizes", maze.MIN_SIZE)
        nums = int_list(args.num_envs, "--num-envs")
        ks = int_list(args.agents, "--agents")
        if args.rounds < 1 or args.repeats < 1 or args.reference_mazes < 1:
            raise ValueError("--rounds, --repeats and --reference-mazes must be at least 1")
    except ValueError as err:
        print(f"env_throughput.py: error: {err}", file=sys.stderr)
        return 2
    if args.baseline and not check_revision(args.baseline):
        print(f"env_throughput.py: error: --baseline {args.baseline} is not a git revision", file=sys.stderr)
        return 2
    info = machine()
    base = baseline_rates(args.baseline, args) if args.baseline else {}
    print(f"env throughput on {info['cpu']} ({info['cores']} cores, {info['backend']}), {info['date']}")
    rows = []
    for size in sizes:
        for k in ks:
            env = SwarmEnv(size=size, num_agents=k)
            ref_rate = None
            for n in nums:
                rate, states = jax_rate(env, n, args.rounds, args.repeats, args.seed)
                if ref_rate is None:
                    count = min(args.reference_mazes, n)
                    ref_rate = reference_rate(states, k, args.rounds, count)
                row = dict(
                    size=size,
                    agents=k,
                    num_envs=n,
                    jax_dps=rate,
                    reference_dps=ref_rate,
                    speedup=rate / ref_rate,
                )
                if (size, k, n) in base:
                    row.update(
                        baseline=args.baseline,
                        baseline_dps=base[size, k, n],
                        vs_baseline=rate / base[size, k, n],
                    )
                rows.append(row)
                # Written after every row: an interrupted run keeps what it measured.
                write_json(
                    args.out,
                    {"benchmark": "env_throughput", "machine": info, "args": vars(args), "rows": rows},
                )
                msg = (
                    f"  L={size:<4} k={k} envs={n:<5} jax {rate:10.0f} dec/s  reference {ref_rate:8.0f} dec/s"
                )
                extra = f"  ({row['vs_baseline']:.2f}x {args.baseline})" if "vs_baseline" in row else ""
                print(f"{msg}  x{rate / ref_rate:6.1f}{extra}", flush=True)
    cols = [
        ("size", "L"),
        ("agents", "k"),
        ("num_envs", "envs"),
        ("jax_dps", "JAX decisions/s"),
        ("reference_dps", "reference decisions/s"),
        ("speedup", "speed-up"),
    ]
    if base:
        cols += [("baseline_dps", f"{args.baseline} decisions/s"), ("vs_baseline", f"vs {args.baseline}")]
    print()
    print(markdown_table(rows, cols))
    payload = {"benchmark": "env_throughput", "machine": info, "args": vars(args), "rows": rows}
    if args.profile:
        payload["profile"] = profile_step(args.profile_size, args.profile_envs)
        print(f"\nwhere a greedy-1 round goes (L={args.profile_size}, {args.profile_envs} envs):")
        print(markdown_table(payload["profile"], [("part", "part"), ("ms", "ms per batch"), ("note", "")]))
    path = write_json(args.out, payload)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
