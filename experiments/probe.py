"""Supervised probe: can a Q-network represent the greedy planner's choice from what it sees?

    python experiments/probe.py                       # 50x50, every observation kind and network
    python experiments/probe.py --steps 500 --states 4096

States come from walks of the training MDP on 50x50 mazes (the greedy planner's cluster, a
random frontier cluster with probability 0.2, so the maps vary), training states from one set
of mazes, held-out states from another. Each (observation kind, network) pair is fitted by
cross-entropy to the greedy planner's cluster, its logits masked to the frontier clusters (the
same mask the default trainer uses), with Adam; reported: agreement with greedy (masked argmax)
on the training and held-out states, and the base rate (how often greedy picks the agent's own
cluster, what a constant choice scores). A kind that fits the training states but stays at the
base rate on held-out ones memorises mazes instead of learning the rule. JSON to
``experiments/results/probe.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import machine, markdown_table, write_json  # noqa: E402
from mars_jax.envs import observations  # noqa: E402
from mars_jax.envs.exploration import ExplorationEnv  # noqa: E402
from mars_jax.envs.types import EnvConfig  # noqa: E402
from mars_jax.learn import dqn, networks
from mars_jax.testing.walks import frontier_walks  # noqa: E402

PAIRS = (
    ("map", "cnn"),
    ("map", "cluster"),
    ("distance", "cnn"),
    ("distance", "cluster"),
    ("features", "cluster"),
)


def collect(size: int, num_states: int, key: jax.Array):
    """States along greedy-ish walks: every kind's observation, the greedy cluster, the mask.
    Walks of 256 decisions (about a whole 50x50 maze), as many envs as the count needs."""
    num_envs = max(1, num_states // 256)
    env = ExplorationEnv(EnvConfig(size=size, observation="features"))
    views = {k: ExplorationEnv(EnvConfig(size=size, observation=k)) for k in observations.KINDS}
    params = env.params_with_maze_bank(jax.random.fold_in(key, 1), num_envs, env.default_params)
    steps = -(-num_states // num_envs)

    def record(state):
        plan = jax.tree_util.tree_map(lambda x: x[:, 0], state.plan)
        obs = {k: jax.vmap(v.observe)(state)[:, 0] for k, v in views.items()}
        return obs, plan.greedy_action, plan.frontier, ~plan.dead_end

    walk = jax.jit(lambda key: frontier_walks(env, params, key, num_envs, steps, record, random_share=0.2))
    obs, label, mask, valid = walk(key)
    flat = lambda x: np.asarray(x).reshape(-1, *x.shape[2:])  # noqa: E731
    keep = flat(valid)
    return {k: flat(v)[keep] for k, v in obs.items()}, flat(label)[keep], flat(mask)[keep]


def masked_fit_steps(net, tx):
    """Jitted (update, hits) of a supervised fit to greedy's cluster: ``update(params, opt,
    obs, labels, masks) -> (params, opt, loss)``, one Adam step of cross-entropy with the
    logits masked to ``masks``; ``hits(params, obs, labels, masks)``, how many masked argmaxes
    are the label."""

    def loss_fn(p, xb, yb, mb):
        logits = jnp.where(mb, net.apply(p, xb), -1e9)
        return optax.softmax_cross_entropy_with_integer_labels(logits, yb).mean()

    @jax.jit
    def update(p, o, xb, yb, mb):
        loss, g = jax.value_and_grad(loss_fn)(p, xb, yb, mb)
        u, o = tx.update(g, o, p)
        return optax.apply_updates(p, u), o, loss

    @jax.jit
    def hits(p, xs, ys, ms):
        q = jnp.where(ms, net.apply(p, xs), -jnp.inf)
        return jnp.sum(jnp.argmax(q, -1) == ys)

    return update, hits


def fit(kind: str, q_network: str, train, test, steps: int, batch: int, lr: float, key) -> dict:
    cfg = dataclasses.replace(dqn.DQNConfig(), observation=kind, q_network=q_network)
    net = networks.from_config(cfg)
    x, y, m = train
    params = net.init(key, jnp.asarray(x[kind][:1]))
    tx = optax.adam(lr)
    opt = tx.init(params)

    update, hits = masked_fit_steps(net, tx)
    agree = lambda p, xs, ys, ms: hits(p, xs, ys, ms) / len(ys)  # noqa: E731

    def score(p, data):
        xs, ys, ms = data
        parts = [
            agree(p, xs[kind][i : i + 1024], ys[i : i + 1024], ms[i : i + 1024])
            for i in range(0, len(ys), 1024)
        ]
        sizes = [len(ys[i : i + 1024]) for i in range(0, len(ys), 1024)]
        return float(np.average(np.asarray(parts), weights=sizes))

    start = time.perf_counter()
    loss = jnp.nan
    rng = np.random.default_rng(0)
    for _ in range(steps):
        idx = rng.integers(0, len(y), batch)
        params, opt, loss = update(params, opt, x[kind][idx], y[idx], m[idx])
    jax.block_until_ready(loss)
    return {
        "observation": kind,
        "q_network": q_network,
        "train_agreement": score(params, train),
        "heldout_agreement": score(params, test),
        "final_loss": float(loss),
        "fit_s": time.perf_counter() - start,
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="experiments/probe.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=50)
    p.add_argument("--states", type=int, default=16384, help="training states (held-out: a quarter)")
    p.add_argument("--steps", type=int, default=2000, help="Adam steps per fit")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--pairs", default=",".join(f"{k}:{n}" for k, n in PAIRS), help="kind:network,...")
    p.add_argument("--out", default="experiments/results/probe.json")
    args = p.parse_args(argv)
    try:
        pairs = [tuple(x.split(":")) for x in args.pairs.split(",") if x]
        for kind, net in pairs:
            observations.check_kind(kind)
            if net not in dqn.Q_NETWORKS or (net == "cnn" and kind == "features"):
                raise ValueError(f"bad pair {kind}:{net}")
        if args.states < 256 or args.steps < 1:
            raise ValueError("--states must be at least 256 and --steps at least 1")
    except ValueError as e:
        print(f"probe.py: error: {e}", file=sys.stderr)
        return 2
    info = machine()
    print(f"supervised probe at {args.size}x{args.size} on {info['cpu']}, {info['date']}", flush=True)
    train = collect(args.size, args.states, jax.random.key(0))
    test = collect(args.size, args.states // 4, jax.random.key(1))
    base = float(np.mean(test[1] == 12))
    print(f"  {len(train[1])} training states, {len(test[1])} held-out; own-cluster base rate {base:.3f}")
    rows = []
    payload = {"benchmark": "probe", "machine": info, "args": vars(args), "base_rate": base, "rows": rows}
    for kind, net in pairs:
        rows.append(fit(kind, net, train, test, args.steps, args.batch, args.lr, jax.random.key(2)))
        r = rows[-1]
        print(
            f"  {kind:9s} {net:8s} train {r['train_agreement']:.3f}  held-out {r['heldout_agreement']:.3f} "
            f"({r['fit_s']:.0f} s)",
            flush=True,
        )
        write_json(args.out, payload)
    print()
    print(
        markdown_table(
            rows,
            [
                ("observation", "observation"),
                ("q_network", "network"),
                ("train_agreement", "agreement (training states)"),
                ("heldout_agreement", "agreement (held-out mazes)"),
            ],
        )
    )
    print(f"\nown-cluster base rate (held-out): {base:.3f}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
