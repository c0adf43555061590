"""How much room each world family leaves above the nearest-frontier rule, measured before
anyone trains on it: the rule, the trivial policies, the shipped models and the clairvoyant
teachers on the same unseen worlds.

    python experiments/world_headroom.py                        # maze, rooms, caves at 50 and 100
    python experiments/world_headroom.py --worlds rooms --sizes 50 --episodes 8 --teacher-episodes 2

Per world family and size, every system plays the same ``--episodes`` worlds from the same
starts (eval.py's test worlds: ``fold_in(key(seed), size)``, 40 x size rounds, coverage 0.8):

- one agent: greedy-1 (the rule), own-cluster-1 (a constant action), random-1 (random among the
  feasible clusters), rl-1 (the shipped single-agent model, trained on mazes);
- five agents: greedy-5, coord-greedy-5 and MARS-5 (the shipped swarm model, trained on mazes);
- the clairvoyant teachers, on the first ``--teacher-episodes`` worlds of their own batch at the
  ``--teacher-sizes`` (they cost 40-300 times the rule): oracle-1 (each decision tries
  the ``--m`` nearest frontier clusters, each followed by greedy-1 to the end of the true world)
  and oracle-5 (the swarm teacher, one agent at a time, objective ``both``), each beside greedy
  on the same worlds.

Per system: mean reward, total steps and makespan, and each one's per-world ratio to greedy's
(greedy-1 for one agent, greedy-5 for five) as the mean with its 95% interval. JSON and a
Markdown table per world to ``experiments/results/world_headroom.{json,md}``, rewritten after
each (world, size): an interrupted run keeps what it measured.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import ROOT, load_swarm_model, machine, markdown_table, write_json  # noqa: E402

GENERATED = ("maze", "rooms", "caves")
METRICS = ("reward", "steps", "makespan")


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``."""
    p = argparse.ArgumentParser(prog="experiments/world_headroom.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--worlds", default="maze,rooms,caves", help="world families, comma-separated")
    p.add_argument("--sizes", default="50,100")
    p.add_argument("--episodes", type=int, default=32, help="worlds per family and size")
    p.add_argument("--agents", type=int, default=5)
    p.add_argument("--no-swarm", action="store_true", help="one agent only: no greedy-k, MARS-k, oracle-k")
    p.add_argument("--teacher-sizes", default="50", help="sizes the teachers play ('' for none)")
    p.add_argument("--teacher-episodes", type=int, default=8, help="worlds the teachers play")
    p.add_argument("--m", type=int, default=4, help="nearest frontier clusters a teacher tries")
    p.add_argument("--model", default=str(ROOT / "checkpoints" / "default"))
    p.add_argument("--swarm-model", default=str(ROOT / "checkpoints" / "swarm"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=str(ROOT / "experiments" / "results" / "world_headroom.json"))
    return p


def check_args(args: argparse.Namespace) -> tuple[list[str], list[int], list[int]]:
    """(worlds, sizes, teacher sizes); a one-line ``SystemExit`` at the first problem."""
    from mars_jax.infra.cli import int_list
    from mars_jax.world import maze

    worlds = [w.strip() for w in args.worlds.split(",") if w.strip()]
    if not worlds or any(w not in GENERATED for w in worlds):
        raise SystemExit(
            f"world_headroom.py: error: --worlds takes {', '.join(GENERATED)}, got {args.worlds!r}"
        )
    try:
        sizes = int_list(args.sizes, "--sizes", maze.MIN_SIZE)
        teacher = int_list(args.teacher_sizes, "--teacher-sizes", maze.MIN_SIZE) if args.teacher_sizes else []
    except ValueError as e:
        raise SystemExit(f"world_headroom.py: error: {e}") from None
    if args.episodes < 2 or args.teacher_episodes < 2 or args.agents < 2 or args.m < 1:
        raise SystemExit(
            "world_headroom.py: error: --episodes and --teacher-episodes must be at least 2 (for an "
            "interval), --agents at least 2, --m at least 1"
        )
    return worlds, sizes, teacher


def ratio_stats(values: np.ndarray, base: np.ndarray) -> dict[str, float]:
    """The mean of the per-world ratios ``values / base`` and its 95% half-width (1.96 standard
    errors); worlds where ``base`` is 0 are left out."""
    v, b = np.asarray(values, np.float64), np.asarray(base, np.float64)
    keep = b != 0
    r = v[keep] / b[keep]
    half = 1.96 * r.std(ddof=1) / np.sqrt(len(r)) if len(r) > 1 else 0.0
    return {"mean": float(r.mean()) if len(r) else float("nan"), "ci95": float(half)}


def system_row(name: str, out: dict, base: dict, seconds: float) -> dict:
    """A table row: the means of ``METRICS`` and their per-world ratios to ``base``'s."""
    row = {"system": name, "episodes": int(len(out["reward"])), "seconds": seconds}
    for m in METRICS:
        row[m] = float(np.mean(out[m]))
        stats = ratio_stats(out[m], base[m])
        row[f"{m}_ratio"], row[f"{m}_ratio_ci95"] = stats["mean"], stats["ci95"]
    row["reward_ratio_of_means"] = (
        row["reward"] / float(np.mean(base["reward"])) if np.mean(base["reward"]) else None
    )
    row["terminated"] = float(np.mean(out["terminated"]))
    return row


def systems(world: str, size: int, args, models: dict, params) -> tuple[dict, dict]:
    """({name: (env, policy)} of the cheap systems, of the teachers), greedy first in each
    group (the ratios' base)."""
    from mars_jax.envs import policies
    from mars_jax.evaluate import evaluation, oracle
    from mars_jax.learn import networks

    single, single_params = models["single"]
    swarm, swarm_params = models["swarm"]
    single, swarm = single.in_world(world), swarm.in_world(world)
    k = args.agents
    one = evaluation.swarm_env(single, size, 1)
    many = evaluation.swarm_env(single, size, k)  # the default sharing ("maps"): greedy-k's
    mates = evaluation.swarm_env(swarm, size, k)  # the swarm model's sharing
    cheap = {
        "greedy-1": (one, policies.greedy_policy),
        "own-cluster-1": (one, policies.own_cluster(one)),
        "random-1": (one, policies.random_feasible(one)),
        "rl-1": (one, networks.trained_policy(single, single_params, one)),
        f"greedy-{k}": (many, policies.greedy_policy),
        f"coord-greedy-{k}": (mates, policies.coordinated(mates)),
        f"MARS-{k}": (mates, networks.trained_policy(swarm, swarm_params, mates)),
    }
    teachers = {
        "greedy-1": cheap["greedy-1"],
        "oracle-1": (one, oracle.oracle(one, params, oracle.FULL, args.m)),
        f"greedy-{k}": cheap[f"greedy-{k}"],
        f"oracle-{k}": (many, oracle.swarm_oracle(many, params, args.m, "both")),
    }
    if args.no_swarm:
        cheap, teachers = ({n: v for n, v in d.items() if n.endswith("-1")} for d in (cheap, teachers))
    return cheap, teachers


def play(group: dict, key, episodes: int, params, k: int) -> list[dict]:
    """Rows of every system of ``group`` on the same ``episodes`` worlds, each beside greedy's
    with as many agents."""
    from mars_jax.evaluate import evaluation

    outs, rows = {}, []
    for name, (env, policy) in group.items():
        out, seconds = evaluation.timed_rollout(env, policy, key, episodes, params)
        outs[name] = out
        base = outs["greedy-1" if env.cfg.num_agents == 1 else f"greedy-{k}"]
        rows.append(system_row(name, out, base, seconds))
        r = rows[-1]
        print(
            f"    {name}: reward {r['reward']:.1f} ({r['reward_ratio']:.3f}), steps {r['steps']:.0f} "
            f"({r['steps_ratio']:.3f}), makespan {r['makespan']:.0f} ({r['makespan_ratio']:.3f}), "
            f"{seconds:.1f} s",
            flush=True,
        )
    return rows


COLUMNS = [
    ("system", "system"),
    ("episodes", "worlds"),
    ("reward", "reward"),
    ("reward_ratio", "reward / greedy"),
    ("reward_ratio_ci95", "+-"),
    ("steps", "steps"),
    ("steps_ratio", "steps / greedy"),
    ("steps_ratio_ci95", "+-"),
    ("makespan", "makespan"),
    ("makespan_ratio", "makespan / greedy"),
    ("makespan_ratio_ci95", "+-"),
]


def write(path: Path, result: dict) -> None:
    """The JSON and the Markdown tables (one per world and size)."""
    write_json(path, result)
    lines = [f"World headroom on {result['machine']['cpu']}, {result['machine']['date']}", ""]
    for entry in result["tables"]:
        lines += [
            f"## {entry['world']}, {entry['size']}x{entry['size']}",
            "",
            markdown_table(entry["rows"], COLUMNS),
            "",
        ]
    path.with_suffix(".md").write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    worlds, sizes, teacher_sizes = check_args(args)
    from mars_jax.evaluate import evaluation
    from mars_jax.learn import checkpoint

    try:
        single, single_params, _ = checkpoint.load_model(args.model)
    except ValueError as e:
        raise SystemExit(f"world_headroom.py: error: {e}") from None
    models = {
        "single": (single, single_params),
        "swarm": load_swarm_model(args.swarm_model, "world_headroom.py"),
    }
    info = machine()
    print(f"world headroom on {info['cpu']} ({info['cores']} cores), {info['date']}", flush=True)
    result = {"machine": info, "args": vars(args), "tables": []}
    start = time.perf_counter()
    for world in worlds:
        for size in sizes:
            print(f"  {world} {size}x{size}", flush=True)
            params = evaluation.eval_params(single.in_world(world), size, max_rounds=40 * size)
            key = jax.random.fold_in(jax.random.key(args.seed), size)
            cheap, teachers = systems(world, size, args, models, params)
            rows = play(cheap, key, args.episodes, params, args.agents)
            if size in teacher_sizes:
                print(f"    the teachers, on {args.teacher_episodes} worlds:", flush=True)
                rows += [
                    r | {"system": f"{r['system']} (teachers' worlds)"}
                    if r["system"].startswith("greedy")
                    else r
                    for r in play(teachers, key, args.teacher_episodes, params, args.agents)
                ]
            result["tables"].append({"world": world, "size": size, "rows": rows})
            result["wall_s"] = time.perf_counter() - start
            write(Path(args.out), result)
    for entry in result["tables"]:
        print(
            f"\n{entry['world']}, {entry['size']}x{entry['size']}\n{markdown_table(entry['rows'], COLUMNS)}"
        )
    print(f"\nwrote {args.out} in {result['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
