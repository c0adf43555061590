"""What each lever of the learnt planner buys (quality, not speed): ablations and seed spreads.

    python experiments/ablation.py run --budget 500000 --seeds 0,1,2       # every variant below
    python experiments/ablation.py run --only default,no-demo --seeds 0     # some of them
    python experiments/ablation.py run --only default:0+1,map --seeds 0     # per-variant seeds
    python experiments/ablation.py run --config configs/map.yaml --only default,no-demo,map-cnn
    python experiments/ablation.py seeds runs/default-L50-s0 runs/default-L50-s1 runs/default-L50-s2

``run``: each variant departs from ``--config`` (``configs/default.yaml``) in one lever; every variant trains
``--budget`` env transitions on each of ``--seeds`` (the schedules, epsilon and demonstration
decay, are scaled to the budget) with ``train.py``, which validates rl-1 on 32 held-out mazes,
keeps the best parameters (model selection) and reports them on 32 unseen test mazes. Runs live
in ``--runs/<variant>-s<seed>``: a finished one (``eval.json``) is reused, an unfinished one
resumed, so the command can be interrupted and run again. ``seeds``: the same summary for
finished run directories (the default config's seeds).

Written to ``--out``: ``<name>.json`` (every run's numbers), ``<name>.md`` (mean and spread over
seeds: test rl-1 / greedy-1 of the selected model, best and last validation, the baselines on
the same test mazes) and ``<name>_curves.png`` (validation rl-1 / greedy-1 against env steps).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

# slug: (label, overrides of configs/default.yaml)
VARIANTS: dict[str, tuple[str, dict]] = {
    "default": ("default (features, mask, 5-step, gamma 0.99, charge, cluster net, demos)", {}),
    "map": ("map observation (the paper's), cluster net", {"observation": "map"}),
    "distance": ("distance observation, cluster net", {"observation": "distance"}),
    "cnn": ("distance observation, the paper's CNN", {"observation": "distance", "q_network": "cnn"}),
    # the paper's CNN on the map at its supervised probe's best learning rate (map_probe.py)
    "map-cnn": (
        "map observation, the paper's CNN (learning rate 3e-3)",
        {"observation": "map", "q_network": "cnn", "learning_rate": 3e-3},
    ),
    "no-mask": ("no action mask", {"action_mask": False, "explore_feasible": 0.5}),
    "one-step": ("one-step returns", {"n_step": 1}),
    "gamma-1": ("gamma 1", {"gamma": 1.0}),
    "no-charge": ("no relocation charge (the paper's local episodes)", {"charge_relocation": False}),
    "no-demo": ("no demonstrations (pure Double DQN)", {"demo_weight": 0.0, "demo_weight_end": 0.0}),
    "constant-lr": ("a constant learning rate (no decay)", {"lr_decay_steps": 0}),
    # the wavefront's start (configs/map.yaml): the code path with its gate prior, the soft max
    "plain-start": (
        "the wavefront's plain start (no code path or gate prior, a hard max)",
        {"wavefront_code_skip": False, "wavefront_gate_prior": 0.0, "wavefront_pool_temperature": 0.0},
    ),
    "hard-max": ("a cluster's best cell (no soft max)", {"wavefront_pool_temperature": 0.0}),
    "demo-only": (
        "demonstrations only (TD loss 1/100 of the margin)",
        {"demo_weight": 100.0, "demo_weight_end": 100.0},
    ),
}
SCALED = ("epsilon_decay_steps", "demo_decay_steps", "lr_decay_steps")  # those the config sets


DEFAULT_CONFIG = ROOT / "configs" / "default.yaml"


def load_config(path: Path = DEFAULT_CONFIG) -> dict:
    import yaml

    return yaml.safe_load(Path(path).read_text())


def train_command(
    run_dir: Path, seed: int, budget: int, overrides: dict, config: Path = DEFAULT_CONFIG
) -> list[str]:
    """train.py's command line for one run: ``config`` at ``budget`` transitions, its schedules
    scaled to the budget (at the config's own budget, its own), and the variant's ``overrides``."""
    base = load_config(config)
    values = {}
    if budget != base["total_steps"]:
        scale = budget / base["total_steps"]
        values = {k: int(base[k] * scale) for k in SCALED if k in base}
        iterations = budget // base["num_envs"]
        values["eval_every"] = max(1, iterations // 12)  # about a dozen validations per run
        values["checkpoint_every"] = max(1, iterations // 6)
    values.update(overrides)
    cmd = [sys.executable, str(ROOT / "train.py"), "--config", str(config)]
    cmd += ["--run-dir", str(run_dir), "--seed", str(seed), "--total-steps", str(budget), "--no-progress"]
    cmd += ["--resume"] if (run_dir / "config.yaml").is_file() else ["--overwrite"]
    return cmd + [f"{k}={json.dumps(v) if isinstance(v, bool) else v}" for k, v in values.items()]


def read_run(run_dir: Path) -> dict:
    """The numbers of a finished run directory."""
    rows = [json.loads(ln) for ln in (run_dir / "metrics.jsonl").read_text().splitlines() if ln.strip()]
    val = [(r["env_steps"], r["val_ratio"]) for r in rows if r.get("val_ratio") is not None]
    report = json.loads((run_dir / "eval.json").read_text())
    model = json.loads((run_dir / "model" / "model.json").read_text())
    best = max(v for _, v in val) if val else float("nan")
    return {
        "run_dir": str(run_dir),
        "test_ratio": report["rl-1/greedy reward"],
        "baselines": {k.split("/")[0]: v for k, v in report.items() if k.endswith("/greedy reward")},
        "best_val": best,
        "last_val": val[-1][1] if val else float("nan"),
        "curve": val,
        "agree_last": rows[-1].get("agree"),
        "wall_min": model.get("run", model).get("wall_s", float("nan")) / 60,
        "env_steps": rows[-1]["env_steps"],
    }


def _stats(values) -> str:
    v = np.asarray(values, float)
    if len(v) == 1:
        return f"{v[0]:.3f}"
    return f"{v.mean():.3f} ± {v.std(ddof=1):.3f} ({v.min():.3f}-{v.max():.3f})"


def table(results: dict[str, list[dict]], labels: dict[str, str]) -> str:
    lines = [
        "| variant | seeds | test rl-1 / greedy-1 (selected model) | best validation | last validation "
        "| last - best | own-cluster-1 | untrained-1 | wall min |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, runs in results.items():
        if not runs:
            continue
        col = {k: _stats([r[k] for r in runs]) for k in ("test_ratio", "best_val", "last_val")}
        drop = np.mean([r["last_val"] - r["best_val"] for r in runs])
        base = {
            b: _stats([r["baselines"].get(b, np.nan) for r in runs]) for b in ("own-cluster-1", "untrained-1")
        }
        wall = np.mean([r["wall_min"] for r in runs])
        lines.append(
            f"| {labels.get(name, name)} | {len(runs)} | {col['test_ratio']} | {col['best_val']} "
            f"| {col['last_val']} | {drop:+.3f} | {base['own-cluster-1']} | {base['untrained-1']} "
            f"| {wall:.1f} |"
        )
    return "\n".join(lines)


def write(out: Path, name: str, results: dict, labels: dict, title: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.json").write_text(json.dumps(results, indent=1) + "\n")
    (out / f"{name}.md").write_text(table(results, labels) + "\n")
    from mars_jax.evaluate import plots

    plots.seed_curves(results, labels, out / f"{name}_curves.png", title)
    print(table(results, labels))


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``: the ``run`` and ``seeds`` subcommands."""
    p = argparse.ArgumentParser(prog="experiments/ablation.py", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="train and summarise the variants")
    r.add_argument("--config", default=str(DEFAULT_CONFIG), help="the config the variants depart from")
    r.add_argument("--budget", type=int, default=500_000, help="env transitions per run")
    r.add_argument("--seeds", default="0,1,2")
    r.add_argument("--only", default="", help="comma-separated variants (default: all)")
    r.add_argument("--runs", default="runs/ablation", help="where the run directories go")
    r.add_argument("--out", default="docs/learning", help="where the summary goes")
    s = sub.add_parser("seeds", help="summarise finished runs of one config")
    s.add_argument("run_dirs", nargs="+")
    s.add_argument("--name", default="seeds")
    s.add_argument("--out", default="docs/learning")
    return p


def check_run_args(args: argparse.Namespace) -> tuple[list[str], list[int], dict[str, list[int]]] | None:
    """(variants, --seeds, {variant: its own seeds}) of ``run``'s arguments; None once the first
    problem is printed as a usage error."""
    try:
        seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    except ValueError:
        print(
            f"ablation.py: error: --seeds must be comma-separated integers, got {args.seeds!r}",
            file=sys.stderr,
        )
        return None
    # "name" takes --seeds; "name:0+1" its own seeds (e.g. more seeds of the default as a noise floor)
    names, variant_seeds = [], {}
    for item in (x for x in args.only.split(",") if x):
        name, _, own = item.partition(":")
        names.append(name)
        if own:
            try:
                variant_seeds[name] = [int(x) for x in own.split("+")]
            except ValueError:
                print(
                    f"ablation.py: error: bad seeds in --only item {item!r} (e.g. default:0+1)",
                    file=sys.stderr,
                )
                return None
    names = names or list(VARIANTS)
    unknown = [x for x in names if x not in VARIANTS]
    what = None
    if unknown:
        what = f"unknown variant {unknown[0]!r} (one of {', '.join(VARIANTS)})"
    elif not Path(args.config).is_file():
        what = f"--config {args.config}: no such file"
    elif not seeds or args.budget < 1:
        what = "bad --seeds/--budget"
    if what:
        print(f"ablation.py: error: {what}", file=sys.stderr)
        return None
    return names, seeds, variant_seeds


def ensure_run(run_dir: Path, name: str, seed: int, budget: int, config: Path = DEFAULT_CONFIG) -> int:
    """Train variant ``name`` at ``seed`` into ``run_dir`` unless it has finished (its log beside
    it); the training's exit code, 0 for a finished run."""
    if (run_dir / "eval.json").is_file():
        return 0
    print(f"== {name} seed {seed}: {run_dir}", flush=True)
    log = run_dir.with_suffix(".log")
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("a") as f:
        cmd = train_command(run_dir, seed, budget, VARIANTS[name][1], config)
        rc = subprocess.call(cmd, stdout=f, stderr=f)
    if rc != 0:
        print(f"ablation.py: {name} seed {seed} exited {rc} (see {log})", file=sys.stderr)
    return rc


def run_command(args: argparse.Namespace) -> int:
    """``run``: train what is missing of the variants' runs, then write the summary."""
    checked = check_run_args(args)
    if checked is None:
        return 2
    names, seeds, variant_seeds = checked
    results: dict[str, list[dict]] = {}
    for name in names:
        results[name] = []
        for seed in variant_seeds.get(name, seeds):
            run_dir = Path(args.runs) / f"{name}-s{seed}"
            rc = ensure_run(run_dir, name, seed, args.budget, Path(args.config))
            if rc != 0:
                return rc
            results[name].append(read_run(run_dir))
    labels = {k: v[0] for k, v in VARIANTS.items()}
    config = Path(args.config)
    if config.resolve() != DEFAULT_CONFIG.resolve():
        labels["default"] = f"{config.name} as it stands"
    n_default = len(results.get("default", []))
    title = f"ablation of {config.name}: {args.budget:,} env steps, seeds {args.seeds}"
    title += f" (default: {n_default}), 50x50"
    write(Path(args.out), "ablation", results, labels, title)
    return 0


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)

    if args.command == "seeds":
        runs = [read_run(Path(d)) for d in args.run_dirs]
        write(
            Path(args.out),
            args.name,
            {"default": runs},
            {"default": "default config"},
            "default config, seeds",
        )
        return 0
    return run_command(args)


if __name__ == "__main__":
    sys.exit(main())
