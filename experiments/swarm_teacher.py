"""How much a clairvoyant swarm could gain over greedy-k, beside the trivial swarms and the
learnt one on the same mazes (the swarm probes' teacher).

    python experiments/swarm_teacher.py                           # k = 5 at 50x50, 16 mazes
    python experiments/swarm_teacher.py --size 100 --mazes 4 --objectives both

Every system plays the same ``--mazes`` of eval.py's test mazes (``fold_in(key(seed), size)``,
a round limit of 40 x size, coverage 0.8, the default range 10):

- greedy-k (the default maps), coord-greedy-k and the shipped swarm model MARS-k with its untrained
  architecture (both in the model's sharing option);
- the trivial swarms: every agent on its own cluster (a constant action) and every agent
  random among its feasible clusters;
- ``oracle-k/<objective>`` (``oracle.swarm_oracle``): one agent at a time tries greedy's
  choice and its ``--m`` nearest frontier clusters, each followed by greedy-k to the end of
  the maze on the ground truth, and keeps the least cost (total steps, makespan, or both: the
  mean steps per agent plus the makespan). Centralised and clairvoyant: what a perfect choice
  of clusters, one round deep, buys over the rule.

Per system: total steps, makespan, the makespan to 50% and 80% of the FREE cells, overlap and
the paper's reward, steps and makespan over greedy-k's (mean and range of the per-maze ratios)
and the rollout's seconds. JSON to ``experiments/results/swarm_teacher.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import ROOT, load_swarm_model, machine, markdown_table, write_json  # noqa: E402
from experiments.coordination import summary  # noqa: E402
from mars_jax.learn import networks  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``."""
    p = argparse.ArgumentParser(prog="experiments/swarm_teacher.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=50)
    p.add_argument("--world", default="maze", help="the world family: maze, rooms or caves")
    p.add_argument("--agents", type=int, default=5)
    p.add_argument("--mazes", type=int, default=16)
    p.add_argument("--m", type=int, default=4, help="nearest frontier clusters tried beside greedy's")
    p.add_argument("--objectives", default="both", help="the oracle's costs: steps, makespan, both")
    p.add_argument("--model", default=str(ROOT / "checkpoints" / "swarm"), help="the swarm model")
    p.add_argument("--seed", type=int, default=0, help="eval.py's test mazes")
    p.add_argument("--out", default=str(ROOT / "experiments" / "results" / "swarm_teacher.json"))
    return p


def check_args(args: argparse.Namespace) -> list[str]:
    """The oracle's objectives of ``args``; a one-line ``SystemExit`` at the first problem."""
    from mars_jax.evaluate import oracle
    from mars_jax.world import maze

    objectives = [o.strip() for o in args.objectives.split(",") if o.strip()]
    bad = [o for o in objectives if o not in oracle.OBJECTIVES]
    if bad or not objectives:
        raise SystemExit(f"swarm_teacher.py: error: --objectives takes {', '.join(oracle.OBJECTIVES)}")
    if args.size < maze.MIN_SIZE or args.mazes < 1 or args.agents < 2 or args.m < 1:
        raise SystemExit(
            f"swarm_teacher.py: error: --size must be at least {maze.MIN_SIZE}, --mazes and --m at "
            "least 1, --agents at least 2"
        )
    return objectives


def teacher_systems(args: argparse.Namespace, config, net_params, params, objectives: list[str]) -> dict:
    """{name: (env, policy)}: greedy-k first (the ratios' base), the model's, the trivial swarms
    and the oracle at each of ``objectives``."""
    from mars_jax.envs import policies
    from mars_jax.evaluate import evaluation, oracle

    k, size = args.agents, args.size
    spec_env = evaluation.swarm_env(config, size, k, {"sharing": "maps"})
    model_env = evaluation.swarm_env(config, size, k)
    systems = {
        f"greedy-{k}": (spec_env, policies.greedy_policy),
        f"coord-greedy-{k}": (model_env, policies.coordinated(model_env)),
        f"MARS-{k}": (model_env, networks.trained_policy(config, net_params, model_env)),
        f"untrained-{k}": (
            model_env,
            networks.trained_policy(config, evaluation.untrained_params(config), model_env),
        ),
        f"own-cluster-{k}": (spec_env, policies.own_cluster(spec_env)),
        f"random-{k}": (spec_env, policies.random_feasible(spec_env)),
    }
    for objective in objectives:
        systems[f"oracle-{k}/{objective}"] = (
            spec_env,
            oracle.swarm_oracle(spec_env, params, args.m, objective),
        )
    return systems


def system_row(out: dict, base: dict, seconds: float) -> dict:
    """A system's row from its rollout ``out``: ``summary``, the seconds, and steps and makespan
    over greedy-k's rollout ``base`` (the ratio of the means and the range of the per-maze ratios)."""
    row = summary(out) | {"wall_s": seconds, "terminated": float(np.mean(out["terminated"]))}
    for m in ("steps", "makespan"):
        r = np.asarray(out[m], np.float64) / np.asarray(base[m], np.float64)
        row[f"{m}_vs_greedy"] = float(np.mean(out[m]) / np.mean(base[m]))
        row[f"{m}_ratio_min"], row[f"{m}_ratio_max"] = float(r.min()), float(r.max())
    return row


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from mars_jax.evaluate import evaluation

    objectives = check_args(args)
    config, net_params = load_swarm_model(args.model, "swarm_teacher.py")
    config = config.in_world(args.world)  # the model plays in --world
    k, size = args.agents, args.size
    key = jax.random.fold_in(jax.random.key(args.seed), size)
    params = evaluation.eval_params(config, max_rounds=40 * size)
    systems = teacher_systems(args, config, net_params, params, objectives)
    result = {"machine": machine(), "args": vars(args), "sharing": config.sharing, "systems": {}}
    outs = {}
    for name, (env, policy) in systems.items():
        out, seconds = evaluation.timed_rollout(env, policy, key, args.mazes, params)
        outs[name] = out
        row = system_row(out, outs[f"greedy-{k}"], seconds)
        result["systems"][name] = row
        print(
            f"L={size} {name}: steps {row['steps']:.1f} ({row['steps_vs_greedy']:.3f}), makespan "
            f"{row['makespan']:.1f} ({row['makespan_vs_greedy']:.3f}), {seconds:.1f} s",
            flush=True,
        )
        write_json(Path(args.out), result)
    columns = [("system", "system"), ("steps", "steps"), ("steps_vs_greedy", "/ greedy"),
               ("makespan", "makespan"), ("makespan_vs_greedy", "/ greedy"), ("makespan_80", "to 80%"),
               ("overlap", "overlap"), ("reward", "reward"), ("wall_s", "s")]  # fmt: skip
    print(markdown_table([{"system": n, **r} for n, r in result["systems"].items()], columns))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
