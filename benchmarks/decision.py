"""The learnt decision's compute: one round of greedy-k and of the trained planner, and its parts.

    python benchmarks/decision.py                                 # 100x100, 16 and 512 envs, k = 1 and 5
    python benchmarks/decision.py --baseline 1639f66 --repeats 15 # against another revision, interleaved

Each row times ``jit(vmap(...))`` over a batch of mid-maze states (fresh mazes played
``--warm-rounds`` greedy rounds, so maps are half known), compilation excluded (a warm-up call),
the median over ``--repeats`` calls:

- ``greedy``: one round of greedy-k (``rollout``'s round with the greedy policy);
- ``rl``: one round of the trained model (checkpoints/default unless ``--model``);
- its parts as cumulative prefixes, so that every revision can be timed alike: ``plans`` (every
  agent's local plan), ``+observe`` (the observations from them), ``+network`` (the policy's
  actions: forward pass and masked argmax); the walk is ``rl`` less ``+network``;
- ``forward``: the network's forward pass alone, on the same observations (computed ahead).
  ``floor`` = (greedy + forward) / greedy: what rl / greedy would be if everything but the
  forward pass cost what greedy's round does, a bound no cheaper observation can get below.

With ``--baseline REV`` the same functions of git revision REV's ``mars_jax`` (exported by
``git archive`` and imported beside this tree's in the same process) are timed in alternation
with this tree's, call by call, so that the machine's drift falls on both alike; the ratio is the
median of the per-pair ratios. Both must end in the same states (checked, bit for bit). JSON to
``benchmarks/results/decision.json``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks import common  # noqa: E402
from benchmarks.common import ROOT, check_revision, machine, markdown_table, write_json  # noqa: E402

MODULES = {
    "checkpoint": "learn.checkpoint",
    "evaluation": "evaluate.evaluation",
    "networks": "learn.networks",
    "policies": "envs.policies",
    "rollout": "envs.rollout",
    "swarm": "envs.swarm",
}
PARTS = ("plans", "+observe", "+network", "rl", "greedy", "forward")


def load_library(rev: str | None) -> dict:
    """This tree's modules of ``MODULES`` (``rev`` None), or git revision ``rev``'s beside them
    (``common.load_library``)."""
    return common.load_library(rev, MODULES)


def round_functions(lib: dict, model: str, size: int, k: int, num_envs: int, warm_rounds: int, seed: int):
    """({part: its input}, {part: jitted fn of it}) of one library at (size, k, num_envs): the
    input is the batch of mid-maze states, for ``forward`` their observations."""
    config, net_params, _ = lib["checkpoint"].load_model(model)
    ev = lib["evaluation"]
    env = ev.swarm_env(config, size, k)
    params = ev.eval_params(config)
    policy = common.trained_policy_of(lib, config, net_params, env)
    network = common.network_of(lib, config)
    greedy = lib["policies"].greedy_policy
    with_plans = getattr(env, "with_plans", lambda s: s)

    def plans(s):
        return env.local_plans(with_plans(s))

    def observe(s):
        return env.observe(with_plans(s))

    def act(s):
        planned = with_plans(s)
        return policy(env.observe(planned), planned)

    def play(pol):
        share = k == 1 or getattr(pol, "uses_plans", True)  # as ``rollout`` plays it

        def one_round(s):
            planned = with_plans(s) if share else s
            return env.play_round(planned, pol(env.observe(planned), planned), params)[0]

        return one_round

    def forward(obs):
        return network.apply(net_params, obs)

    fns = {"plans": plans, "+observe": observe, "+network": act, "rl": play(policy), "greedy": play(greedy)}
    fns["forward"] = forward
    fns = {name: jax.jit(jax.vmap(fn)) for name, fn in fns.items()}
    states = lib["rollout"].new_mazes(env, jax.random.key(seed), num_envs, params)
    warm = fns["greedy"]
    for _ in range(warm_rounds):
        states = warm(states)
    inputs = {part: states for part in PARTS}
    inputs["forward"] = fns["+observe"](states)
    return jax.block_until_ready(inputs), fns


def same_leaves(a, b) -> bool:
    """Whether two pytrees hold the same arrays (keys compared by their data)."""

    def data(x):
        return jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x

    la, lb = (jax.tree_util.tree_leaves(jax.tree_util.tree_map(data, t)) for t in (a, b))
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def time_case(libs: dict, args, size: int, k: int, n: int) -> dict:
    """Median seconds per part of each library, timed in alternation."""
    case = (size, k, n, args.warm_rounds, args.seed)
    built = {name: round_functions(lib, args.model, *case) for name, lib in libs.items()}
    for _name, (inputs, fns) in built.items():  # compile and warm up
        for part, fn in fns.items():
            jax.block_until_ready(fn(inputs[part]))
    if len(built) == 2:  # the same rounds: same states after an rl round and after a greedy one
        (ia, fa), (ib, fb) = built.values()
        for part in ("rl", "greedy"):
            if not same_leaves(fa[part](ia[part]), fb[part](ib[part])):
                case = f"size {size}, k={k}, {n} envs"
                raise SystemExit(f"decision.py: error: {part} rounds differ between the revisions ({case})")
    times = {name: {part: [] for part in PARTS} for name in built}
    for _ in range(args.repeats):
        for part in PARTS:
            for name, (inputs, fns) in built.items():
                start = time.perf_counter()
                jax.block_until_ready(fns[part](inputs[part]))
                times[name][part].append(time.perf_counter() - start)
    row = {"size": size, "agents": k, "envs": n}
    for name, per in times.items():
        for part, ts in per.items():
            row[f"{name}:{part}_ms"] = 1e3 * statistics.median(ts)
        pairs = zip(per["rl"], per["greedy"], strict=True)
        row[f"{name}:rl_per_greedy"] = statistics.median(r / g for r, g in pairs)
        pairs = zip(per["forward"], per["greedy"], strict=True)
        row[f"{name}:floor_per_greedy"] = statistics.median((g + f) / g for f, g in pairs)
    if len(times) == 2:
        (a, pa), (b, pb) = times.items()
        for part in ("rl", "greedy", "+network"):
            row[f"{a}/{b}:{part}"] = statistics.median(x / y for x, y in zip(pa[part], pb[part], strict=True))
    return row


def parse_ints(text: str, flag: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values or min(values) < 1:
        raise SystemExit(f"decision.py: error: {flag} takes positive integers, comma-separated, got {text!r}")
    return values


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="benchmarks/decision.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=100)
    p.add_argument("--num-envs", default="16,512")
    p.add_argument("--agents", default="1,5")
    p.add_argument("--repeats", type=int, default=9)
    p.add_argument("--warm-rounds", type=int, default=30, help="greedy rounds played before timing")
    p.add_argument("--model", default=str(ROOT / "checkpoints" / "default"))
    p.add_argument("--baseline", metavar="REV", help="also time git revision REV's mars_jax, interleaved")
    p.add_argument("--seed", type=int, default=7919)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "decision.json"))
    args = p.parse_args(argv)
    envs, agents = parse_ints(args.num_envs, "--num-envs"), parse_ints(args.agents, "--agents")
    if args.repeats < 1:
        raise SystemExit("decision.py: error: --repeats must be at least 1")
    if not Path(args.model).is_dir():
        raise SystemExit(f"decision.py: error: --model {args.model} is not a model directory")
    if args.baseline and not check_revision(args.baseline):
        raise SystemExit(f"decision.py: error: --baseline {args.baseline} is not a git revision")
    libs = {"this": load_library(None)}
    if args.baseline:
        libs[args.baseline] = load_library(args.baseline)
    info = machine()
    print(f"decision compute at {args.size}x{args.size} on {info['cpu']}, {info['date']}", flush=True)
    rows = []
    for k in agents:
        for n in envs:
            row = time_case(libs, args, args.size, k, n)
            rows.append(row)
            parts = ", ".join(f"{part} {row[f'this:{part}_ms']:.2f}" for part in PARTS)
            extra = ""
            if args.baseline:
                b = args.baseline
                extra = f"; {b}: rl {row[f'{b}:rl_ms']:.2f} greedy {row[f'{b}:greedy_ms']:.2f}"
                extra += f"; rl this/{b} {row[f'this/{b}:rl']:.3f}"
            ratios = f"rl/greedy {row['this:rl_per_greedy']:.2f} (floor {row['this:floor_per_greedy']:.2f})"
            print(f"k={k} envs={n}: ms {parts}; {ratios}{extra}", flush=True)
    cols = [("agents", "k"), ("envs", "envs")]
    for name in libs:
        tag = "" if name == "this" else f" ({name})"
        cols += [(f"{name}:{part}_ms", f"{part} ms{tag}") for part in PARTS]
        cols += [(f"{name}:rl_per_greedy", f"rl / greedy{tag}"), (f"{name}:floor_per_greedy", f"floor{tag}")]
    print(markdown_table(rows, cols))
    path = write_json(args.out, {"machine": info, "args": vars(args), "rows": rows})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
