"""The privileged teacher's reward and cost at several look-aheads, beside greedy-1 and the
shipped model on the same mazes.

    python experiments/teacher.py                                  # 50x50, 8 mazes, H = 4, 16, 64, full
    python experiments/teacher.py --size 50 --mazes 32 --horizons 16,full

Each row plays whole episodes of ``oracle-H`` (``oracle.oracle``: every cluster action
followed by H greedy-1 rounds on the ground truth, the best kept, greedy's cluster on ties) on
the same mazes and starts as greedy-1 and rl-1 (``evaluation.swarm_env`` in the model's world,
``eval.py``'s round limit 40 L): total reward per maze, its ratio to greedy-1 (mean of the
per-maze ratios and their range) and the seconds of the
batched rollout (compiled ahead, one timed run: the oracle's look-aheads dominate it). JSON to
``experiments/results/teacher.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import ROOT, machine, markdown_table, write_json  # noqa: E402
from mars_jax.learn import networks  # noqa: E402


def parse_horizons(text: str) -> list[int]:
    from mars_jax.evaluate import oracle

    out = []
    for part in (p.strip() for p in text.split(",") if p.strip()):
        if part == "full":
            out.append(oracle.FULL)
            continue
        try:
            value = int(part)
        except ValueError:
            value = -1
        if value < 0:
            message = f"--horizons takes rounds (0 or more) or 'full', got {part!r}"
            raise SystemExit(f"teacher.py: error: {message}")
        out.append(value)
    if not out:
        raise SystemExit("teacher.py: error: --horizons is empty")
    return out


def timed(env, params, states, policy) -> tuple[dict, float]:
    from mars_jax.envs import rollout

    compiled = jax.jit(lambda s: rollout.rollout(env, s, params, policy)).lower(states).compile()
    start = time.perf_counter()
    out = jax.block_until_ready(compiled(states))
    return {k: np.asarray(v) for k, v in out.items()}, time.perf_counter() - start


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``."""
    p = argparse.ArgumentParser(prog="experiments/teacher.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=50)
    p.add_argument("--world", default="maze", help="the world family: maze, rooms or caves")
    p.add_argument("--mazes", type=int, default=8)
    p.add_argument("--horizons", default="4,16,64,full", help="look-aheads in rounds ('full': to the end)")
    p.add_argument("--model", default=str(ROOT / "checkpoints" / "default"))
    p.add_argument("--seed", type=int, default=2029)
    p.add_argument("--out", default=str(ROOT / "experiments" / "results" / "teacher.json"))
    return p


def check_args(args: argparse.Namespace) -> list[int]:
    """The look-aheads of ``args``; a one-line ``SystemExit`` at the first problem."""
    from mars_jax.world import maze

    if args.size < maze.MIN_SIZE or args.mazes < 1:
        raise SystemExit(f"teacher.py: error: --size must be at least {maze.MIN_SIZE} and --mazes at least 1")
    if not Path(args.model).is_dir():
        raise SystemExit(f"teacher.py: error: --model {args.model} is not a model directory")
    return parse_horizons(args.horizons)


def play_runs(env, params, states, runs: list[tuple]) -> list[dict]:
    """A row per (name, policy, horizon) of ``runs`` (greedy-1 first: the ratios' base), each
    printed as it comes."""
    from mars_jax.evaluate import oracle

    rows, greedy, g_s = [], None, None
    for name, policy, h in runs:  # greedy-1 first: the ratios' base
        out, seconds = timed(env, params, states, policy)
        if greedy is None:
            greedy, g_s = out, seconds
        ratio = out["reward"] / greedy["reward"]
        row = {
            "system": name,
            "horizon": "full" if h == oracle.FULL else h,
            "reward": float(out["reward"].mean()),
            "per_greedy": float(ratio.mean()),
            "per_greedy_min": float(ratio.min()),
            "per_greedy_max": float(ratio.max()),
            "fallbacks": float(out["fallbacks"].mean()),
            "decisions": float(out["decisions"].mean()),
            "seconds": seconds,
            "seconds_per_greedy": seconds / g_s,
        }
        rows.append(row)
        print(
            f"{name}: reward {row['reward']:.1f} ({row['per_greedy']:.3f} of greedy-1, per maze "
            f"{row['per_greedy_min']:.2f}-{row['per_greedy_max']:.2f}), {seconds:.1f} s",
            flush=True,
        )
    return rows


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from mars_jax.envs import policies, rollout
    from mars_jax.evaluate import evaluation, oracle
    from mars_jax.learn import checkpoint

    horizons = check_args(args)
    config, net_params, _ = checkpoint.load_model(args.model)
    config = config.in_world(args.world)  # the model plays in --world
    env = evaluation.swarm_env(config, args.size, 1)
    params = evaluation.eval_params(config, max_rounds=40 * args.size)
    states = rollout.new_mazes(env, jax.random.key(args.seed), args.mazes, params)
    info = machine()
    where = f"{args.size}x{args.size}, {args.mazes} mazes, on {info['cpu']}, {info['date']}"
    print(f"teacher at {where}", flush=True)
    rl = networks.trained_policy(config, net_params, env)
    runs = [("greedy-1", policies.greedy_policy, None), ("rl-1", rl, None)]
    for h in horizons:
        name = "oracle-full" if h == oracle.FULL else f"oracle-{h}"
        runs.append((name, oracle.oracle(env, params, h), h))
    rows = play_runs(env, params, states, runs)
    cols = [
        ("system", "system"),
        ("reward", "reward / maze"),
        ("per_greedy", "/ greedy-1"),
        ("per_greedy_min", "min"),
        ("per_greedy_max", "max"),
        ("seconds", "s (all mazes)"),
        ("seconds_per_greedy", "s / greedy-1's"),
    ]
    print(markdown_table(rows, cols))
    path = write_json(args.out, {"machine": info, "args": vars(args), "rows": rows})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
