"""Score swarm models (MARS-k trained in the swarm: several training seeds, with and without
demonstrations) on eval.py's test mazes, beside greedy-k, coord-greedy-k and MARS-k-alone.

    python experiments/swarm_seeds.py --models demo-s0=runs/swarm-s0/model,demo-s1=runs/swarm-s1/model
    python experiments/swarm_seeds.py --models ... --sizes 50,100 --episodes 32

Every system plays the same mazes and starts as ``eval.py --seed 0`` (per size
``fold_in(key(seed), size)``, a round limit of 40 x size, coverage 0.8, the default range 10):
greedy-k (the default maps), coord-greedy-k and every model in the models' sharing option (they must
share one), MARS-k-alone (the single-agent model, ``--alone``). Per system: total steps,
makespan, the makespan to 50% and 80% of the FREE cells, overlap and the paper's reward, and
steps and makespan over greedy-k's. Models named ``<group>-s<seed>`` are grouped: the mean and
standard deviation over seeds of the ratios, and the swarm's aim (steps and makespan at most
0.88 of greedy-k's, neither worse than coord-greedy-k's). JSON to
``experiments/results/swarm_seeds.json``.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import ROOT, machine, markdown_table, write_json  # noqa: E402
from experiments.coordination import summary  # noqa: E402
from mars_jax.learn import networks  # noqa: E402

BAR = 0.88  # the aim: MARS-k's steps and makespan at most this fraction of greedy-k's


def parse_models(text: str) -> dict[str, Path]:
    models = {}
    for item in (t.strip() for t in text.split(",") if t.strip()):
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise SystemExit(f"swarm_seeds.py: error: --models takes name=path pairs, got {item!r}")
        models[name] = Path(path)
    if not models:
        raise SystemExit("swarm_seeds.py: error: --models names no model")
    return models


def group_of(name: str) -> str:
    """``demo-s1`` -> ``demo``: the name without its seed."""
    return re.sub(r"-s\d+$", "", name)


def groups(rows: dict[str, dict], names: list[str], coord: dict) -> dict[str, dict]:
    """Per group of models: mean and sd over seeds of steps and makespan over greedy-k's, and the
    bar (the mean at most ``BAR`` of greedy-k's, neither above coord-greedy-k's)."""
    out = {}
    for g in dict.fromkeys(group_of(n) for n in names):
        members = [n for n in names if group_of(n) == g]
        entry = {"seeds": members}
        for m in ("steps", "makespan"):
            v = np.array([rows[n][f"{m}_vs_greedy"] for n in members])
            entry[f"{m}_vs_greedy"] = {
                "mean": float(v.mean()),
                "sd": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
            }
        means = {m: entry[f"{m}_vs_greedy"]["mean"] for m in ("steps", "makespan")}
        entry["meets_bar"] = bool(
            all(v <= BAR for v in means.values())
            and all(means[m] <= coord[f"{m}_vs_greedy"] for m in ("steps", "makespan"))
        )
        out[g] = entry
    return out


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``."""
    p = argparse.ArgumentParser(prog="experiments/swarm_seeds.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--models", required=True, help="name=path of exported swarm models, comma-separated")
    p.add_argument("--alone", default=str(ROOT / "checkpoints" / "default"), help="MARS-k-alone's model")
    p.add_argument("--sizes", default="50,100")
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--agents", type=int, default=5)
    p.add_argument("--seed", type=int, default=0, help="eval.py's test mazes")
    p.add_argument("--out", default=str(ROOT / "experiments" / "results" / "swarm_seeds.json"))
    return p


def load_models(args: argparse.Namespace) -> tuple[list[int], dict[str, tuple], tuple, str]:
    """(sizes, {name: (config, params)} of the swarm models, MARS-k-alone's (config, params), the
    models' sharing option); a one-line ``SystemExit`` at the first problem."""
    from mars_jax.evaluate import evaluation
    from mars_jax.infra import cli
    from mars_jax.learn import checkpoint

    models = parse_models(args.models)
    try:
        sizes = cli.int_list(args.sizes, "--sizes", 15)
        loaded = {name: checkpoint.load_model(path)[:2] for name, path in models.items()}
        alone = checkpoint.load_model(args.alone)[:2]
        for cfg, _ in loaded.values():
            evaluation.check_swarm_model(cfg)
    except (cli.UsageError, ValueError) as e:
        raise SystemExit(f"swarm_seeds.py: error: {e}") from None
    sharing = {cfg.sharing for cfg, _ in loaded.values()}
    if len(sharing) > 1:
        raise SystemExit(
            f"swarm_seeds.py: error: the models differ in sharing ({', '.join(sorted(sharing))})"
        )
    (sharing,) = sharing
    return sizes, loaded, alone, sharing


def size_systems(loaded: dict[str, tuple], alone: tuple, sharing: str, size: int, k: int) -> dict[str, tuple]:
    """{name: (env, policy)} at ``size`` with ``k`` agents: greedy-k, coord-greedy-k (in the
    models' ``sharing``), MARS-k-alone and every model."""
    from mars_jax.envs import policies
    from mars_jax.evaluate import evaluation

    first_cfg = next(iter(loaded.values()))[0]
    spec_env = evaluation.swarm_env(alone[0], size, k)
    coord_env = evaluation.swarm_env(alone[0], size, k, {"sharing": sharing})
    systems = {
        f"greedy-{k}": (spec_env, policies.greedy_policy),
        f"coord-greedy-{k}": (coord_env, policies.coordinated(coord_env)),
        f"MARS-{k}-alone": (spec_env, networks.trained_policy(alone[0], alone[1], spec_env)),
    }
    for name, (cfg, net) in loaded.items():
        env = evaluation.swarm_env(cfg, size, k)
        systems[name] = (env, networks.trained_policy(cfg, net, env))
    assert first_cfg.sharing == sharing
    return systems


def score_systems(
    systems: dict[str, tuple], key: jax.Array, episodes: int, params, size: int, k: int
) -> dict:
    """Each system's row on the same ``episodes`` mazes of ``key`` (printed as it comes), with its
    steps and makespan over greedy-k's."""
    from mars_jax.evaluate import evaluation

    rows = {}
    for name, (env, policy) in systems.items():
        out, seconds = evaluation.timed_rollout(env, policy, key, episodes, params)
        rows[name] = summary(out) | {"wall_s": seconds, "terminated": float(np.mean(out["terminated"]))}
        print(
            f"L={size} {name}: steps {rows[name]['steps']:.1f}, makespan {rows[name]['makespan']:.1f}",
            flush=True,
        )
    base = rows[f"greedy-{k}"]
    for row in rows.values():
        row["steps_vs_greedy"] = row["steps"] / base["steps"]
        row["makespan_vs_greedy"] = row["makespan"] / base["makespan"]
    return rows


def print_size(rows: dict, size_groups: dict, size: int, k: int) -> None:
    """The systems' table at ``size`` and a line per group of models."""
    columns = [("system", "system"), ("steps", "steps"), ("steps_vs_greedy", "/ greedy"),
               ("makespan", "makespan"), ("makespan_vs_greedy", "/ greedy"), ("overlap", "overlap"),
               ("reward", "reward")]  # fmt: skip
    print(markdown_table([{"system": n, **r} for n, r in rows.items()], columns))
    for g, e in size_groups.items():
        s, m = e["steps_vs_greedy"], e["makespan_vs_greedy"]
        print(
            f"L={size} {g} over {len(e['seeds'])} seeds: steps {s['mean']:.3f} ± {s['sd']:.3f}, "
            f"makespan {m['mean']:.3f} ± {m['sd']:.3f} of greedy-{k}; "
            f"bar {'met' if e['meets_bar'] else 'not met'}"
        )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from mars_jax.evaluate import evaluation

    sizes, loaded, alone, sharing = load_models(args)
    k = args.agents
    result = {"machine": machine(), "args": vars(args), "sharing": sharing, "sizes": {}}
    for size in sizes:
        key = jax.random.fold_in(jax.random.key(args.seed), size)
        params = evaluation.eval_params(alone[0], max_rounds=40 * size)
        systems = size_systems(loaded, alone, sharing, size, k)
        rows = score_systems(systems, key, args.episodes, params, size, k)
        coord = rows[f"coord-greedy-{k}"]
        result["sizes"][str(size)] = {"systems": rows, "groups": groups(rows, list(loaded), coord)}
        print_size(rows, result["sizes"][str(size)]["groups"], size, k)
        write_json(Path(args.out), result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
