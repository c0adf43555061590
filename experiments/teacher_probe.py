"""Can a student learn the privileged teacher's choice from what it sees? (a probe)

    python experiments/teacher_probe.py                          # 96 training mazes at 50x50
    python experiments/teacher_probe.py --mazes 16 --every 12 --states 64 --steps 300

Three measurements on greedy-1's states of ``--mazes`` training mazes (one state every
``--every`` rounds), each labelled by the full teacher on its ``--m`` nearest frontier clusters
(``oracle.nearest_values``: the reward of the round plus greedy-1's to the end of the maze):

1. **labels**: how often the teacher's pick differs from greedy's, the advantage it sees, and
   the advantage of nearly identical moves (a goal in a neighbouring cluster at most 2 steps
   farther than greedy's), which no map can tell apart;
2. **chaos**: from ``--states`` of those states, greedy-1's reward to the end of the maze beside
   the same nearest-frontier rule with other tie-breaks (first, last, random cluster among
   equals; ``beyond_greedy.rule``). If equally good continuations differ by as much as the
   teacher's advantages, its pick is largely hindsight;
3. **learnable**: on held-out mazes (every 8th), how well the advantage of a cluster over
   greedy's is predicted (a) by a linear fit on the difference of their per-cluster numbers
   (the 12 features, plus observable extras: the goal's distance to the grid's edge and the
   unknown share of 21x21 and 41x41 squares around it, plus privileged ones: the FREE cells of
   the truth the agent does not know within 15 and 30 steps of the goal) and (b) by the default
   network trained on the advantages. A predictor that deviates from greedy only where it
   predicts a gain above delta is scored by its held-out regret (the teacher's best value minus
   the chosen cluster's) beside greedy's, and the network's gated policy plays ``--test-mazes``
   unseen mazes.

JSON to ``experiments/results/teacher_probe.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import ROOT, machine, markdown_table, write_json  # noqa: E402
from mars_jax.learn import networks  # noqa: E402

HOLD_OUT = 8  # every 8th training maze is held out of the fits
DELTAS = (0.0, 5.0, 10.0, 20.0, 40.0)  # gates in rewards: deviate only for a larger predicted gain
SCALE = 0.1  # the network's targets: the advantage in rewards times this (the trainer's reward_scale)
OBSERVABLE = ("edge", "unknown_21", "unknown_41")
PRIVILEGED = ("truth_behind_15", "truth_behind_30")


def walk_states(env, params, key, mazes: int, every: int, rounds: int):
    """greedy-1's states (unplanned) of ``mazes`` fresh mazes every ``every`` rounds up to
    ``rounds``, stacked over (visit, maze); a mask of those whose maze had not ended yet; the
    mazes' truths."""
    from mars_jax.envs import rollout
    from mars_jax.envs.base import GREEDY

    states = rollout.new_mazes(env, key, mazes, params)
    greedy = jnp.full((1,), GREEDY, jnp.int32)

    def one_round(_, carry):
        s, done = carry
        new, _, term, trunc = jax.vmap(lambda x: env.play_round(env.with_plans(x), greedy, params))(s)
        return rollout.unless_done(done, new, s), done | term | trunc

    def visit(carry, _):
        return jax.lax.fori_loop(0, every, one_round, carry), carry

    init = (states, jnp.zeros(mazes, bool))
    _, (seen, done) = jax.lax.scan(visit, init, None, length=-(-rounds // every))
    seen = jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:]), seen)
    return seen, ~done.reshape(-1), states.truth


def extra_columns(grid, truth, pos, goal, size: int):
    """float32[A, 5]: the observable extras and the privileged ones (module docstring) of one
    state's clusters (agent map ``grid``, ``truth``, position ``pos``, goals ``goal`` [A, 2])."""
    from mars_jax.world import maps, paths

    r, c = goal[:, 0], goal[:, 1]
    edge = jnp.minimum(jnp.minimum(r, c), jnp.minimum(size - 1 - r, size - 1 - c)) / (size / 2)
    unknown = jnp.pad(grid == maps.UNKNOWN, 20)

    def share(g, half):
        return jax.lax.dynamic_slice(
            unknown, (g[0] + 20 - half, g[1] + 20 - half), (2 * half + 1,) * 2
        ).mean()

    free = truth == maps.FREE

    def behind(g, reach):
        return jnp.sum((paths.bfs_distances(free, g, reach) >= 0) & (grid == maps.UNKNOWN) & free)

    cols = [
        edge,
        jax.vmap(lambda g: share(g, 10))(goal),
        jax.vmap(lambda g: share(g, 20))(goal),
        jax.vmap(lambda g: behind(g, 15))(goal) / 100.0,
        jax.vmap(lambda g: behind(g, 30))(goal) / 300.0,
    ]
    return jnp.stack(cols, -1).astype(jnp.float32)


def label(env, params, walk, args) -> dict[str, np.ndarray]:
    """The labelled states of ``walk`` (``walk_states``; numpy, dead ends dropped): features,
    extras, frontier, greedy's cluster, the teacher's values [n, A] (-inf off the m nearest),
    round, maze."""
    from mars_jax.evaluate import oracle

    seen, alive, truths = walk
    alive = np.asarray(alive)
    maze_of = np.tile(np.arange(args.mazes), len(alive) // args.mazes)
    keep = np.flatnonzero(alive)
    values_of = jax.jit(lambda s: oracle.nearest_values(env, s, params, oracle.FULL, args.m))
    planned_of = jax.jit(jax.vmap(env.with_plans))
    extras_of = jax.jit(jax.vmap(lambda g, t, p, goal: extra_columns(g, t, p, goal, args.size)))
    parts, start = [], time.perf_counter()
    for i in range(0, len(keep), args.batch):
        sel = keep[i : i + args.batch]
        pad = np.concatenate([sel, np.repeat(sel[-1:], args.batch - len(sel))])  # one shape: one compile
        s = planned_of(jax.tree_util.tree_map(lambda x, rows=pad: x[rows], seen))
        plan = jax.tree_util.tree_map(lambda x: x[:, 0], s.plan)
        part = {
            "obs": jax.vmap(env.observe)(s)[:, 0],
            "extra": extras_of(s.agents.map[:, 0], truths[maze_of[pad]], s.agents.pos[:, 0], plan.goal),
            "values": values_of(s),
            "frontier": plan.frontier,
            "greedy": plan.greedy_action,
            "dead_end": plan.dead_end,
            "round": s.round,
            "maze": jnp.asarray(maze_of[pad]),
        }
        parts.append({k: np.asarray(v)[: len(sel)] for k, v in part.items()})
        print(
            f"  labelled {i + len(sel)}/{len(keep)} states, {time.perf_counter() - start:.0f} s", flush=True
        )
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    live = ~data.pop("dead_end")
    return {k: v[live] for k, v in data.items()}


def label_stats(d: dict) -> dict:
    v, g = d["values"], d["greedy"]
    n = len(g)
    vg = v[np.arange(n), g]
    adv = v.max(1) - vg
    rows = []
    dist = d["obs"][..., 2]  # goal_dist / path_bound
    for i in range(n):
        for a in np.flatnonzero(np.isfinite(v[i])):
            if a != g[i]:
                near = abs(a // 5 - g[i] // 5) <= 1 and abs(a % 5 - g[i] % 5) <= 1
                rows.append((near, dist[i, a] - dist[i, g[i]], v[i, a] - vg[i]))
    r = np.asarray(rows, np.float64).reshape(-1, 3)
    from mars_jax.envs.types import EnvConfig

    bound = float(EnvConfig.path_bound)  # the features' distance scale in the default world
    twin = (r[:, 0] == 1) & (r[:, 1] * bound <= 2.5)
    return {
        "states": n,
        "teacher_differs": float((adv > 0).mean()),
        "mean_advantage": float(adv.mean()),
        "twin_moves": int(twin.sum()),
        "twin_mean": float(r[twin, 2].mean()) if twin.any() else float("nan"),
        "twin_sd": float(r[twin, 2].std()) if twin.any() else float("nan"),
        "twin_better": float((r[twin, 2] > 0).mean()) if twin.any() else float("nan"),
    }


def continuation_values(env, params, states, policy):
    """float32[n]: the reward ``policy`` earns from ``states`` to the end of each maze."""
    from mars_jax.envs import rollout

    def one_round(s):
        planned = env.with_plans(s)
        s, r, term, trunc = env.play_round(planned, policy(env.observe(planned), planned), params)
        return s, r.sum(), term | trunc

    def body(c):
        s, total, done = c
        new, r, ended = jax.vmap(one_round)(s)
        return rollout.unless_done(done, new, s), total + jnp.where(done, 0.0, r), done | ended

    n = states.round.shape[0]
    init = (states, jnp.zeros(n, jnp.float32), jnp.zeros(n, bool))
    return jax.lax.while_loop(lambda c: ~jnp.all(c[2]), body, init)[1]


def chaos(env, params, walk, args) -> dict:
    from experiments.beyond_greedy import rule
    from mars_jax.envs.base import GREEDY

    seen, alive, _ = walk
    idx = np.flatnonzero(np.asarray(alive))
    pick = np.sort(np.random.default_rng(args.seed).choice(idx, min(args.states, len(idx)), replace=False))
    states = jax.tree_util.tree_map(lambda x: x[pick], seen)
    greedy = lambda obs, s: jnp.full((1,), GREEDY, jnp.int32)  # noqa: E731
    rules = {
        "greedy": greedy,
        "first": rule(env, "first"),
        "last": rule(env, "last"),
        "random": rule(env, "random"),
    }
    values = {}
    for name, policy in rules.items():
        values[name] = np.asarray(jax.jit(lambda s, p=policy: continuation_values(env, params, s, p))(states))
    rounds = np.asarray(states.round)
    out = {"states": len(pick), "mean": {k: float(v.mean()) for k, v in values.items()}, "pairs": []}
    for a, b in (("greedy", "first"), ("first", "last"), ("first", "random"), ("greedy", "random")):
        diff = values[a] - values[b]
        early = rounds < np.median(rounds)
        out["pairs"].append(
            {
                "pair": f"{a} - {b}",
                "mean": float(diff.mean()),
                "sd": float(diff.std()),
                "sd_early": float(diff[early].std()),
                "sd_late": float(diff[~early].std()),
                "identical": float((diff == 0).mean()),
                "over_10": float((np.abs(diff) > 10).mean()),
            }
        )
    return out


def _pairs(d: dict, columns: np.ndarray):
    """Every (state, candidate other than greedy's) pair: the column differences, the
    advantage, and the state's maze."""
    v, g = d["values"], d["greedy"]
    x, y, maze = [], [], []
    for i in range(len(g)):
        for a in np.flatnonzero(np.isfinite(v[i])):
            if a != g[i]:
                x.append(columns[i, a] - columns[i, g[i]])
                y.append(v[i, a] - v[i, g[i]])
                maze.append(d["maze"][i])
    return np.asarray(x), np.asarray(y), np.asarray(maze)


def linear_fits(d: dict) -> list[dict]:
    from mars_jax.envs.observations import NUM_FEATURES

    columns = np.concatenate([d["obs"], d["extra"]], -1)
    x, y, maze = _pairs(d, columns)
    test = maze % HOLD_OUT == 0
    rows = []
    sets = {
        "12 features": list(range(NUM_FEATURES)),
        "+ observable extras": list(range(NUM_FEATURES + len(OBSERVABLE))),
        "+ privileged extras": list(range(columns.shape[-1])),
    }
    for name, cols in sets.items():
        a = np.c_[x[:, cols], np.ones(len(x))]
        w, *_ = np.linalg.lstsq(a[~test], y[~test], rcond=None)
        p = a[test] @ w
        gain = p > 0
        rows.append(
            {
                "columns": name,
                "held_r2": float(1 - ((y[test] - p) ** 2).mean() / y[test].var()),
                "predicted_better": float(gain.mean()),
                "actually_better": float((y[test][gain] > 0).mean()) if gain.any() else None,
                "mean_gain": float(y[test][gain].mean()) if gain.any() else None,
            }
        )
    return rows


def student(config, d: dict, args):
    """The default network trained on the advantages over greedy's cluster (Huber, ``SCALE``),
    among the labelled clusters; returns its parameters and the held-out rows per gate."""
    import optax

    from mars_jax.envs import policies
    from mars_jax.envs.base import GREEDY

    net = networks.from_config(config)
    obs, values, g = jnp.asarray(d["obs"]), jnp.asarray(d["values"]), jnp.asarray(d["greedy"])
    n = g.shape[0]
    labelled = jnp.isfinite(values)
    vg = values[jnp.arange(n), g]
    best = jnp.max(values, axis=1)
    target = jnp.where(labelled, (values - vg[:, None]) * SCALE, 0.0)
    opt = optax.adamw(args.lr, weight_decay=args.weight_decay)
    params = networks.init_params(config, jax.random.key(args.seed))
    opt_state = opt.init(params)

    def loss(p, idx):
        q = net.apply(p, obs[idx])
        adv = q - q[jnp.arange(idx.shape[0]), g[idx]][:, None]
        err = jnp.where(labelled[idx], optax.huber_loss(adv, target[idx]), 0.0)
        return (err.sum(1) / labelled[idx].sum(1)).mean()

    @jax.jit
    def update(p, s, idx):
        value, grads = jax.value_and_grad(loss)(p, idx)
        updates, s = opt.update(grads, s, p)
        return optax.apply_updates(p, updates), s, value

    test = np.asarray(d["maze"]) % HOLD_OUT == 0
    train_idx = np.flatnonzero(~test)
    rng = np.random.default_rng(args.seed)
    for _ in range(args.steps):
        params, opt_state, _ = update(params, opt_state, jnp.asarray(rng.choice(train_idx, args.batch_size)))
    q = net.apply(params, obs)
    pick = policies.masked_argmax(q, labelled, GREEDY)
    gain = (q[jnp.arange(n), pick] - q[jnp.arange(n), g]) / SCALE
    teacher_pick = jnp.where(vg >= best, g, jnp.argmax(values, 1))  # greedy's on ties (oracle.choose)
    rows = []
    greedy_regret = float(np.asarray(best - vg)[test].mean())
    for delta in DELTAS:
        chosen = jnp.where(gain > delta, pick, g)
        regret = np.asarray(best - values[jnp.arange(n), chosen])
        rows.append(
            {
                "delta": delta,
                "held_regret": float(regret[test].mean()),
                "greedy_regret": greedy_regret,
                "train_regret": float(regret[~test].mean()),
                "deviates": float(np.asarray(chosen != g)[test].mean()),
                "agrees_teacher": float(np.asarray(chosen == teacher_pick)[test].mean()),
            }
        )
    return params, rows


def gated_policy(env, config, net_params, m: int, delta: float):
    """The student's policy: its best among the m nearest frontier clusters where it predicts a
    gain over greedy's cluster above ``delta`` (rewards), else greedy's."""
    from mars_jax.envs.base import GREEDY
    from mars_jax.evaluate import oracle

    net = networks.from_config(config)

    def policy(obs, state):
        plan = state.plan
        q = net.apply(net_params, obs)
        near = oracle.nearest_frontier(plan, m)
        qn = jnp.take_along_axis(q, near, axis=1)
        pick = jnp.take_along_axis(near, jnp.argmax(qn, axis=1)[:, None], axis=1)[:, 0]
        mine = plan.greedy_action
        gain = (qn.max(1) - jnp.take_along_axis(q, mine[:, None], axis=1)[:, 0]) / SCALE
        return jnp.where(plan.dead_end, GREEDY, jnp.where(gain > delta, pick, mine)).astype(jnp.int32)

    return policy


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``."""
    p = argparse.ArgumentParser(prog="experiments/teacher_probe.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=50)
    p.add_argument("--world", default="maze", help="the world family: maze, rooms or caves")
    p.add_argument("--mazes", type=int, default=96, help="training mazes whose greedy states are labelled")
    p.add_argument("--every", type=int, default=6, help="rounds between labelled states of a maze")
    p.add_argument(
        "--rounds", type=int, default=400, help="rounds of each walk (greedy-1 ends 50x50 in about 250)"
    )
    p.add_argument("--m", type=int, default=6, help="nearest frontier clusters the teacher scores")
    p.add_argument("--batch", type=int, default=512, help="states labelled together")
    p.add_argument("--states", type=int, default=512, help="states of the chaos measurement")
    p.add_argument("--steps", type=int, default=1000, help="the student's Adam steps")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--weight-decay", type=float, default=1e-2)
    p.add_argument("--test-mazes", type=int, default=32, help="unseen mazes the gated student plays")
    p.add_argument("--model", default=str(ROOT / "checkpoints" / "default"), help="its world and network")
    p.add_argument("--seed", type=int, default=12)
    p.add_argument("--out", default=str(ROOT / "experiments" / "results" / "teacher_probe.json"))
    return p


def load_checked_model(args: argparse.Namespace):
    """The config of ``--model`` once ``args`` are checked; a one-line ``SystemExit`` at the first
    problem (of the flags, then of the model: the probe reads features)."""
    from mars_jax.learn import checkpoint
    from mars_jax.world import maze

    small = [
        ("--mazes", args.mazes, HOLD_OUT),
        ("--every", args.every, 1),
        ("--m", args.m, 2),
        ("--rounds", args.rounds, 1),
    ]
    small += [("--batch", args.batch, 1), ("--states", args.states, 2), ("--steps", args.steps, 1)]
    small += [("--batch-size", args.batch_size, 1), ("--test-mazes", args.test_mazes, 1)]
    for flag, value, least in small:
        if value < least:
            raise SystemExit(f"teacher_probe.py: error: {flag} must be at least {least}, got {value}")
    if args.size < maze.MIN_SIZE:
        raise SystemExit(f"teacher_probe.py: error: --size must be at least {maze.MIN_SIZE}")
    if not Path(args.model).is_dir():
        raise SystemExit(f"teacher_probe.py: error: --model {args.model} is not a model directory")
    config, _, _ = checkpoint.load_model(args.model)
    if config.observation != "features":
        raise SystemExit(
            f"teacher_probe.py: error: the probe reads features; {args.model} observes {config.observation!r}"
        )
    return config


def labelled_walk(env, params, args: argparse.Namespace) -> tuple[tuple, dict, dict]:
    """(greedy-1's walk, its labelled states, their statistics with the seconds), the
    statistics printed."""
    start = time.perf_counter()
    walk = jax.jit(lambda k: walk_states(env, params, k, args.mazes, args.every, args.rounds))(
        jax.random.key(args.seed)
    )
    data = label(env, params, walk, args)
    label_s = time.perf_counter() - start
    labels = {**label_stats(data), "seconds": label_s}
    print(
        f"labels: {labels['states']} states in {label_s:.0f} s; the teacher differs from greedy in "
        f"{labels['teacher_differs']:.2f}, mean advantage {labels['mean_advantage']:.1f}; nearly identical "
        f"moves ({labels['twin_moves']}): advantage {labels['twin_mean']:.1f} +- {labels['twin_sd']:.1f}",
        flush=True,
    )
    return walk, data, labels


def play_gated(env, config, params, net_params, gates: list[dict], args: argparse.Namespace) -> list[dict]:
    """greedy-1 and the gated student (delta 0 and the best held-out gate) on ``--test-mazes``
    unseen mazes: reward per maze and over greedy-1's, printed as a table."""
    from mars_jax.envs import policies, rollout

    test = rollout.new_mazes(env, jax.random.key(args.seed + 1), args.test_mazes, params)
    best = min(gates, key=lambda r: r["held_regret"])["delta"]
    plays = [("greedy-1", policies.greedy_policy)]
    plays += [
        (f"student, delta {d:g}", gated_policy(env, config, net_params, args.m, d))
        for d in sorted({0.0, best})
    ]
    games = []
    for name, policy in plays:
        reward = np.asarray(jax.jit(lambda s, q=policy: rollout.rollout(env, s, params, q))(test)["reward"])
        games.append({"system": name, "reward": float(reward.mean())})
    for row in games:
        row["per_greedy"] = row["reward"] / games[0]["reward"]
    print(
        markdown_table(
            games, [("system", "system"), ("reward", "reward / maze"), ("per_greedy", "/ greedy-1")]
        )
    )
    return games


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from mars_jax.evaluate import evaluation

    config = load_checked_model(args)
    config = config.in_world(args.world)  # the model plays in --world
    env = evaluation.swarm_env(config, args.size, 1)
    params = evaluation.eval_params(config, max_rounds=40 * args.size)
    info = machine()
    print(
        f"teacher probe at {args.size}x{args.size}, {args.mazes} mazes, on {info['cpu']}, {info['date']}",
        flush=True,
    )

    walk, data, labels = labelled_walk(env, params, args)
    noise = chaos(env, params, walk, args)
    print(markdown_table(noise["pairs"], [(k, k) for k in noise["pairs"][0]]), flush=True)
    linear = linear_fits(data)
    print(markdown_table(linear, [(k, k) for k in linear[0]]), flush=True)
    net_params, gates = student(config, data, args)
    print(markdown_table(gates, [(k, k) for k in gates[0]]), flush=True)

    games = play_gated(env, config, params, net_params, gates, args)
    result = {"machine": info, "args": vars(args), "labels": labels, "chaos": noise, "linear": linear}
    result |= {"student": gates, "games": games}
    path = write_json(args.out, result)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
