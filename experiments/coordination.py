"""Tune coord-greedy-k (the coordinated baseline, ``policies.coordinated``) on training mazes.

    python experiments/coordination.py                              # k = 5 at 50x50, 32 mazes
    python experiments/coordination.py --size 100 --mazes 16 --weights 0.5,1 --radii 10

Every (sharing option, weight, radius) plays the same ``--mazes`` training mazes (drawn from
``--seed``, not eval.py's test mazes) beside greedy-k: total steps, makespan, the makespan to 50%
and 80% of the FREE cells, overlap and the paper's reward, each over greedy-k's. The weight and
radius are traced arguments, so each sharing option compiles once. JSON to
``experiments/results/coordination.json``; the pick (least total steps with makespan no worse than
greedy-k's) is eval.py's default (``evaluation.Coordination``). ``--comm-range R`` merges the
coordinated rows' maps within R (greedy-k keeps the default range): what the rule gains when every
agent knows what the swarm knows; its JSON goes to ``coordination_wide.json`` unless ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import ROOT, machine, markdown_table, write_json  # noqa: E402

METRICS = ("steps", "makespan", "makespan_50", "makespan_80", "overlap", "reward")


def floats(text: str, flag: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values or any(not 0 <= v < float("inf") for v in values):
        raise SystemExit(f"coordination.py: error: {flag} takes finite numbers of at least 0, got {text!r}")
    return values


def summary(out: dict) -> dict[str, float]:
    from mars_jax.envs import swarm_metrics

    at = np.asarray(out["coverage_makespan"])
    row = {m: float(np.mean(out[m])) for m in ("steps", "makespan", "overlap", "reward")}
    for level in (0.5, 0.8):
        got = np.asarray(swarm_metrics.makespan_at(at, level))
        row[f"makespan_{round(level * 100)}"] = (
            float(got[got >= 0].mean()) if (got >= 0).any() else float("nan")
        )
    return row


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``."""
    p = argparse.ArgumentParser(prog="experiments/coordination.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=50)
    p.add_argument("--agents", type=int, default=5)
    p.add_argument("--mazes", type=int, default=32)
    p.add_argument("--sharing", default="intents,radio", help="sharing options to try")
    p.add_argument("--weights", default="0.25,0.5,1,2")
    p.add_argument("--radii", default="5,10,15")
    p.add_argument(
        "--test", action="store_true", help="eval.py's test mazes (fold_in(key(0), size)), not --seed's"
    )
    p.add_argument(
        "--comm-range",
        type=float,
        default=None,
        help="the coordinated rows' rendez-vous range (greedy-k keeps the default; default 10)",
    )
    p.add_argument("--model", default=str(ROOT / "checkpoints" / "default"), help="its world (maze kind)")
    p.add_argument(
        "--seed", type=int, default=4242, help="training mazes (eval.py's test mazes use --seed 0)"
    )
    p.add_argument(
        "--out",
        default=None,
        help="JSON (default: coordination.json, or coordination_wide.json with --comm-range)",
    )
    return p


def check_args(args: argparse.Namespace) -> tuple[list[str], list[float], list[float]]:
    """(sharing options, weights, radii) of ``args``; a one-line ``SystemExit`` at the first
    problem."""
    from mars_jax.envs.rule_variants import SHARING
    from mars_jax.world import maze

    sharings = [s.strip() for s in args.sharing.split(",") if s.strip()]
    bad = [s for s in sharings if s not in SHARING]
    if bad or not sharings:
        raise SystemExit(
            f"coordination.py: error: --sharing takes {', '.join(SHARING)}, got {args.sharing!r}"
        )
    weights, radii = floats(args.weights, "--weights"), floats(args.radii, "--radii")
    if args.comm_range is not None and not args.comm_range > 0:
        raise SystemExit(
            f"coordination.py: error: --comm-range takes a positive range, got {args.comm_range:g}"
        )
    if args.size < maze.MIN_SIZE or args.agents < 2 or args.mazes < 2:
        raise SystemExit(
            f"coordination.py: error: --size must be at least {maze.MIN_SIZE}, --agents and --mazes 2"
        )
    if not Path(args.model).is_dir():
        raise SystemExit(f"coordination.py: error: --model {args.model} is not a model directory")
    return sharings, weights, radii


def greedy_row(args: argparse.Namespace, config, params, key: jax.Array) -> dict:
    """greedy-k's row (the default sharing and range) on the ``--mazes`` mazes of ``key``."""
    from mars_jax.envs import rollout
    from mars_jax.evaluate import evaluation

    greedy_env = evaluation.swarm_env(config, args.size, args.agents)
    states = rollout.new_mazes(greedy_env, key, args.mazes, params)
    base = summary(jax.jit(lambda s: rollout.rollout(greedy_env, s, params))(states))
    row = {"system": f"greedy-{args.agents}", "sharing": "maps", "weight": 0.0, "radius": 0.0, **base}
    row["comm_range"] = float(params.comm_range)
    return row


def coordinated_rows(
    args: argparse.Namespace,
    config,
    coord_params,
    key: jax.Array,
    grid: tuple[list[str], list[float], list[float]],
    base: dict,
) -> list[dict]:
    """coord-greedy-k's row at every (sharing option, weight, radius) of ``grid`` on the same
    mazes and starts as greedy-k's (``base``, its row), each printed beside greedy-k's."""
    from mars_jax.envs import policies, rollout
    from mars_jax.evaluate import evaluation

    sharings, weights, radii = grid
    rows = []
    for sharing in sharings:
        env = evaluation.swarm_env(config, args.size, args.agents, {"sharing": sharing})
        states = rollout.new_mazes(env, key, args.mazes, coord_params)  # the same mazes and starts
        run = jax.jit(
            lambda s, w, r, e=env: rollout.rollout(e, s, coord_params, policies.coordinated(e, w, r))
        )
        for weight in weights:
            for radius in radii:
                got = summary(run(states, jnp.float32(weight), jnp.float32(radius)))
                row = {"system": f"coord-greedy-{args.agents}", "sharing": sharing, "weight": weight}
                row["comm_range"] = float(coord_params.comm_range)
                rows.append({**row, "radius": radius, **got})
                print(
                    f"  {sharing} w {weight:g} r {radius:g}: steps {got['steps'] / base['steps']:.3f}, "
                    f"makespan {got['makespan'] / base['makespan']:.3f} of greedy's",
                    flush=True,
                )
    return rows


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.out is None:
        name = "coordination.json" if args.comm_range is None else "coordination_wide.json"
        args.out = str(ROOT / "experiments" / "results" / name)
    grid = check_args(args)
    from mars_jax.evaluate import evaluation
    from mars_jax.learn import checkpoint

    config, _, _ = checkpoint.load_model(args.model)
    params = evaluation.eval_params(config, max_rounds=40 * args.size)
    key = jax.random.fold_in(jax.random.key(0), args.size) if args.test else jax.random.key(args.seed)
    info = machine()
    print(
        f"coordination at {args.size}x{args.size}, k = {args.agents}, {args.mazes} mazes, {info['date']}",
        flush=True,
    )

    rows = [greedy_row(args, config, params, key)]
    base = {m: rows[0][m] for m in METRICS}
    coord_params = params if args.comm_range is None else params.replace(comm_range=args.comm_range)
    rows += coordinated_rows(args, config, coord_params, key, grid, base)
    for row in rows:
        for m in METRICS:
            row[f"{m}_vs_greedy"] = row[m] / base[m] if base[m] else float("nan")
    fair = [r for r in rows[1:] if r["makespan_vs_greedy"] <= 1.0]
    pick = min(fair or rows[1:], key=lambda r: r["steps"])
    cols = [("system", "system"), ("sharing", "sharing"), ("weight", "weight"), ("radius", "radius")]
    cols += [(f"{m}_vs_greedy", f"{m} / greedy") for m in METRICS]
    print(markdown_table(rows, cols))
    print(f"pick: {pick['sharing']}, weight {pick['weight']:g}, radius {pick['radius']:g}")
    path = write_json(args.out, {"machine": info, "args": vars(args), "rows": rows, "pick": pick})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
