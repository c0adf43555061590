"""How the paper's swarm figures (Fig. 4a, 4c) depend on the reading of its rules (quality, not speed).

    python experiments/readings.py                                  # 50 and 100, k = 1,2,3,5,8
    python experiments/readings.py --sizes 50 --agents 1,2,5 --episodes 16

The paper leaves four things open that decide how a swarm's reward compares with one agent's
(``EnvConfig.new_squares`` / ``step_cost`` / ``stop``, ``EnvParams.comm_range``; the default reading
first): Eq. 1's new squares are new to the swarm map or to the mover's own map; its steps are
every agent's or the makespan; the rendez-vous range is 10 cells or unlimited; the maze ends
at the swarm map's coverage or when every agent's own map reaches it. The two reward readings
change what a move earns, not the play, so one rollout per (range, stop) gives all four
(``rewards.by_reading``); one-agent systems are the same in every reading.

For each of the 16 readings and each size: greedy-5 / greedy-1, MARS-5 / greedy-1,
MARS-5 / greedy-5 and the k-sweep (MARS-k and greedy-k reward over greedy-1), all on the same
mazes and starts as ``eval.py`` (``fold_in(seed, size)``). A reading "gives the paper's
ordering" when greedy-k > MARS-k > greedy-1 at every size (k = the largest swept k up to 5) and
MARS reward grows with k. JSON to ``experiments/results/readings.json`` (rewritten after every
rollout) and a Markdown table to ``experiments/results/readings.md``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import machine, write_json  # noqa: E402
from mars_jax.envs import rollout  # noqa: E402
from mars_jax.envs.rewards import by_reading  # noqa: E402
from mars_jax.evaluate import evaluation
from mars_jax.infra.cli import int_list  # noqa: E402
from mars_jax.learn import checkpoint
from mars_jax.world import maze

RANGES = (10.0, float("inf"))
STOPS = ("swarm", "own")
REWARDS = ("swarm/total", "swarm/makespan", "own/total", "own/makespan")  # new squares / steps
PAPER = {"MARS/greedy-1": 1.25, "MARS/greedy-k": 0.9}


def run_behaviour(cfg, net_params, size, ks, stop, ranges, key, episodes, log):
    """Per (system, k, range): mean of every reward reading and of the steps (one rollout each;
    ranges share a compilation: the range is a traced parameter)."""
    out = {}
    params0 = evaluation.eval_params(cfg, max_rounds=40 * size)
    for name, k in itertools.product(("greedy-k", "MARS-k"), ks):
        # MARS-k here is the paper's system: the single-agent model in k agents (MARS-k-alone)
        system = {s.name: s for s in evaluation.systems(k, baselines=False)}[
            name.replace("MARS-k", "MARS-k-alone")
        ]
        env, policy = system.build(cfg, net_params, size, {"stop": stop})
        states = rollout.new_mazes(env, key, episodes, params0)
        run = jax.jit(lambda s, p, env=env, policy=policy: rollout.rollout(env, s, p, policy))
        for comm in ranges if k > 1 else ranges[:1]:  # one agent: no rendez-vous
            start = time.perf_counter()
            m = {n: np.asarray(v) for n, v in run(states, params0.replace(comm_range=comm)).items()}
            rewards = by_reading(m)
            row = {f"reward {r}": float(rewards[r].mean()) for r in REWARDS}
            row.update(
                steps=float(m["steps"].mean()),
                makespan=float(m["makespan"].mean()),
                coverage=float(m["coverage"].mean()),
                terminated=float(m["terminated"].mean()),
                seconds=time.perf_counter() - start,
            )
            for c in ranges if k == 1 else (comm,):
                out[f"{system.label}@{c}"] = row
            reward, seconds = row["reward swarm/total"], row["seconds"]
            log(f"L={size} stop={stop} {system.label} range={comm}: {reward:.0f} ({seconds:.0f} s)")
    return out


def table(payload: dict, sizes: list[int], ks: list[int], k: int) -> tuple[str, list[dict]]:
    """The Markdown table (one row per reading) and its rows."""
    rows = []
    for reward, comm, stop in itertools.product(REWARDS, RANGES, STOPS):
        squares, cost = reward.split("/")
        row = {"new squares": squares, "steps": cost, "range": "inf" if comm == float("inf") else f"{comm:g}",
               "stop": stop, "sizes": {}}  # fmt: skip
        ordered = helps = True
        for size in sizes:
            res = payload["runs"].get(f"{size}/{stop}")
            if res is None:
                ordered = helps = False
                continue

            def value(name, res=res, comm=comm, reward=reward):
                return res[f"{name}@{comm}"][f"reward {reward}"]

            g1 = value("greedy-1")
            cell = {
                "greedy-k/greedy-1": value(f"greedy-{k}") / g1,
                "MARS-k/greedy-1": value(f"MARS-{k}") / g1,
                "MARS-k/greedy-k": value(f"MARS-{k}") / value(f"greedy-{k}"),
                "MARS sweep": [value(f"MARS-{j}") / g1 for j in ks],
                "greedy sweep": [value(f"greedy-{j}") / g1 for j in ks],
            }
            grows = all(b > a for a, b in itertools.pairwise(cell["MARS sweep"]))
            helps &= cell["MARS-k/greedy-1"] > 1.0 and grows
            ordered &= cell["greedy-k/greedy-1"] > cell["MARS-k/greedy-1"] > 1.0 and grows
            row["sizes"][size] = cell
        row["more agents, more reward"] = helps
        row["paper ordering"] = ordered
        rows.append(row)
    head = ["new squares", "steps", "range", "stop"]
    for size in sizes:
        head += [
            f"G{k}/G1 L{size}",
            f"M{k}/G1 L{size}",
            f"M{k}/G{k} L{size}",
            f"MARS-k/G1, k={','.join(map(str, ks))} L{size}",
        ]
    tail = ["swarm > greedy-1, grows with k", "paper's ordering"]
    lines = ["| " + " | ".join([*head, *tail]) + " |", "|" + "---|" * (len(head) + len(tail))]
    for row in rows:
        cells = [row["new squares"], row["steps"], row["range"], row["stop"]]
        for size in sizes:
            c = row["sizes"].get(size)
            if c is None:
                cells += ["-"] * 4
                continue
            cells += [
                f"{c['greedy-k/greedy-1']:.2f}",
                f"{c['MARS-k/greedy-1']:.2f}",
                f"{c['MARS-k/greedy-k']:.2f}",
            ]
            cells.append(" ".join(f"{v:.2f}" for v in c["MARS sweep"]))
        cells += ["**yes**" if row[name] else "no" for name in ("more agents, more reward", "paper ordering")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines), rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="experiments/readings.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="50,100")
    p.add_argument("--agents", default="1,2,3,5,8", help="k of the sweep (must include 1)")
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--checkpoint", default="checkpoints/default")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="experiments/results/readings.json")
    p.add_argument("--table-only", action="store_true", help="rewrite the table from --out's JSON")
    args = p.parse_args(argv)
    if args.table_only:
        payload = json.loads(Path(args.out).read_text())
        sizes = sorted({int(name.split("/")[0]) for name in payload["runs"]})
        ks = sorted({int(n.split("@")[0].split("-")[1]) for run in payload["runs"].values() for n in run})
        return finish(payload, sizes, ks, payload["k"], args.out)
    try:
        sizes = int_list(args.sizes, "--sizes", maze.MIN_SIZE)
        ks = sorted(set(int_list(args.agents, "--agents", 1)))
        if ks[0] != 1 or len(ks) < 2:
            raise ValueError(f"--agents must include 1 and another k, got {args.agents!r}")
        if args.episodes < 2:
            raise ValueError(f"--episodes must be at least 2, got {args.episodes}")
        cfg, net_params, meta = checkpoint.load_model(args.checkpoint)
    except (ValueError, checkpoint.CheckpointError) as e:
        print(f"readings.py: error: {e}", file=sys.stderr)
        return 2
    k = max(j for j in ks if j <= 5)
    payload = {"machine": machine(), "args": vars(args), "model": meta, "k": k, "runs": {}, "complete": False}
    start = time.perf_counter()
    for size, stop in itertools.product(sizes, STOPS):
        key = jax.random.fold_in(jax.random.key(args.seed), size)
        payload["runs"][f"{size}/{stop}"] = run_behaviour(
            cfg, net_params, size, ks, stop, RANGES, key, args.episodes, lambda s: print(s, flush=True)
        )
        write_json(args.out, payload)
    payload.update(complete=True, wall_s=time.perf_counter() - start)
    return finish(payload, sizes, ks, k, args.out)


def finish(payload: dict, sizes: list[int], ks: list[int], k: int, out: str) -> int:
    """Tabulate, write the JSON and the Markdown table, print them."""
    text, rows = table(payload, sizes, ks, k)
    payload["table"] = rows
    path = write_json(out, payload)
    Path(path).with_suffix(".md").write_text(text + "\n")
    print(text)
    named = [r for r in rows if r["paper ordering"]]
    names = [f"{r['new squares']}/{r['steps']}/range {r['range']}/stop {r['stop']}" for r in named]
    print("\nreadings with the paper's ordering:", ", ".join(names) or "none")
    print(f"wrote {path} ({payload['wall_s']:.0f} s of rollouts)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
