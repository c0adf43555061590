"""Supervised probe at scale: which network can learn the greedy planner's choice from the map alone?

    python experiments/map_probe.py                                   # about 1M states per network
    python experiments/map_probe.py --states 262144 --nets wavefront,cnn
    python experiments/map_probe.py --size 200 --walk 2048 --reach-only   # greedy's path lengths only

The map-only learner (``configs/map.yaml``) sees the 45x45 window's cell codes and nothing the
planner computes. Before any RL run this asks whether a network can make greedy's choice from
that, with enough states to tell "hard to learn" from "not there": the earlier probe
(``experiments/probe.py``) fitted 8,192 states, which the paper's CNN memorised (0.9999 on
them) while agreeing with greedy on 0.927 of held-out states, against an own-cluster base rate
of 0.863.

States stream in chunks from fresh 50x50 mazes (walks of the training MDP: greedy's cluster,
a random frontier cluster with probability 0.2), so no state is seen twice unless ``--passes``
says so; every network trains on the same chunks, in turn. Each is fitted by cross-entropy to
greedy's cluster with its logits masked to the frontier clusters (the trainer's mask), with
Adam, each at its own learning rate (``LEARNING_RATES``). After each chunk: held-out
agreement with greedy on states of other mazes, and the time spent fitting. JSON to
``experiments/results/map_probe.json`` after every chunk (an interrupted run keeps what it
measured).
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
from experiments import probe  # noqa: E402
from mars_jax.envs.exploration import ExplorationEnv  # noqa: E402
from mars_jax.envs.types import EnvConfig  # noqa: E402
from mars_jax.learn import dqn, networks  # noqa: E402
from mars_jax.testing.walks import frontier_walks  # noqa: E402

NETS = ("wavefront", "cnn", "cluster")
# Each network's best rate on 65,536 states (held-out agreement on 4,096; AMD EPYC, 2026-12-21):
# wavefront 1e-3, 1e-2, 3e-2, 0.1, 0.3 -> 0.932, 0.947, 0.958, 0.976, 0.943 (its few weights need
# large steps); cnn 1e-3, 3e-3, 1e-2 -> 0.932, 0.940, 0.939; cluster 0.928, 0.935, 0.934.
LEARNING_RATES = {"wavefront": 0.1, "cnn": 3e-3, "cluster": 3e-3}
WALK = 256  # decisions a walk: about a whole 50x50 maze


def make_network(name: str, iterations: int, hidden: int):
    """The probed network of ``name`` on the ``map`` observation."""
    if name == "wavefront":
        return networks.WavefrontQNetwork(iterations=iterations, hidden=hidden)
    cfg = dataclasses.replace(dqn.DQNConfig(), observation="map", q_network=name)
    return networks.from_config(cfg)


def collector(size: int, num_states: int, walk: int = WALK):
    """A jitted ``key -> (maps int8[N, 45, 45], greedy int32[N], frontier bool[N, 25], valid
    bool[N], greedy's path length int32[N])`` of ``num_states`` states of fresh mazes, in walks
    of ``walk`` decisions (dead ends are not valid: greedy has no choice there)."""
    num_envs = max(1, num_states // walk)
    env = ExplorationEnv(EnvConfig(size=size, observation="map"))

    def record(state):
        plan = jax.tree_util.tree_map(lambda x: x[:, 0], state.plan)
        dist = jnp.take_along_axis(plan.goal_dist, plan.greedy_action[:, None], axis=1)[:, 0]
        return jax.vmap(env.observe)(state)[:, 0], plan.greedy_action, plan.frontier, ~plan.dead_end, dist

    @jax.jit
    def collect(key):
        k_maze, k_walk = jax.random.split(key)
        params = env.params_with_maze_bank(k_maze, num_envs, env.default_params)
        out = frontier_walks(env, params, k_walk, num_envs, walk, record, random_share=0.2)
        return jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:]), out)

    return collect


def reach(lengths: np.ndarray) -> dict[str, float]:
    """Greedy's path lengths to its goal: the share within n steps for a few n, and quantiles."""
    out = {f"within {n}": float(np.mean(lengths <= n)) for n in (16, 32, 48, 64, 96)}
    out.update({f"p{q}": float(np.percentile(lengths, q)) for q in (50, 90, 99)})
    return out


def take(data, keep: np.ndarray):
    return tuple(np.asarray(x)[keep] for x in data[:3])


class Fit:
    """One network's Adam fit to greedy's choices, step by step."""

    def __init__(self, name: str, net, lr: float, key: jax.Array, example: np.ndarray):
        self.name, self.net = name, net
        self.params = net.init(key, jnp.asarray(example[:1]))
        self.tx = optax.adam(lr)
        self.opt = self.tx.init(self.params)
        self.seconds, self.states, self.loss = 0.0, 0, float("nan")

        self.update, self.agree = probe.masked_fit_steps(net, self.tx)

    def train(self, chunk, batch: int, passes: int, rng: np.random.Generator) -> None:
        x, y, m = chunk
        start = time.perf_counter()
        for _ in range(passes):
            order = rng.permutation(len(y))
            for i in range(0, len(y) - batch + 1, batch):
                idx = order[i : i + batch]
                self.params, self.opt, loss = self.update(self.params, self.opt, x[idx], y[idx], m[idx])
                self.states += batch
        self.loss = float(loss)
        self.seconds += time.perf_counter() - start

    def agreement(self, data, batch: int = 1024) -> float:
        x, y, m = data
        hits = sum(
            int(self.agree(self.params, x[i : i + batch], y[i : i + batch], m[i : i + batch]))
            for i in range(0, len(y), batch)
        )
        return hits / len(y)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="experiments/map_probe.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=50)
    p.add_argument("--states", type=int, default=1 << 20, help="training states per network (streamed)")
    p.add_argument("--chunk", type=int, default=1 << 16, help="states generated at a time")
    p.add_argument("--heldout", type=int, default=1 << 14, help="held-out states (other mazes)")
    p.add_argument("--passes", type=int, default=1, help="passes over each chunk")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument(
        "--lr",
        default=",".join(f"{n}={lr}" for n, lr in LEARNING_RATES.items()),
        help="Adam's learning rate: one for all, or network=rate,... (default: each its best of a sweep)",
    )
    p.add_argument("--nets", default=",".join(NETS), help=f"networks to fit, of {', '.join(NETS)}")
    p.add_argument("--iterations", type=int, default=32, help="the wavefront network's iterations")
    p.add_argument("--hidden", type=int, default=8, help="the wavefront network's encoder width")
    p.add_argument("--walk", type=int, default=WALK, help="held-out decisions per walk")
    p.add_argument(
        "--reach-only",
        action="store_true",
        help="only the held-out states' path lengths to greedy's goal (what the iterations must reach)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="experiments/results/map_probe.json")
    return p


def learning_rates(spec: str, nets: list[str]) -> dict[str, float]:
    """``--lr``: one rate for every network, or ``network=rate,...`` (each network named)."""
    try:
        if "=" not in spec:
            rate = float(spec)
            rates = {n: rate for n in nets}
        else:
            rates = {n: float(r) for n, r in (item.split("=") for item in spec.split(",") if item)}
    except ValueError:
        raise ValueError(f"--lr must be a number or network=rate,..., got {spec!r}") from None
    missing = [n for n in nets if n not in rates]
    if missing or not all(r > 0 for r in rates.values()):
        raise ValueError(f"--lr must give every network ({', '.join(nets)}) a positive rate, got {spec!r}")
    return rates


def check(args: argparse.Namespace) -> list[str]:
    nets = [n for n in args.nets.split(",") if n]
    bad = [n for n in nets if n not in NETS]
    if bad or not nets:
        raise ValueError(f"--nets must name some of {', '.join(NETS)}, got {args.nets!r}")
    args.rates = learning_rates(args.lr, nets)
    for name in ("states", "chunk", "heldout", "passes", "batch", "iterations", "hidden", "walk"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} must be at least 1, got {getattr(args, name)}")
    if args.chunk < args.batch or args.chunk < WALK:
        raise ValueError(f"--chunk must be at least the batch ({args.batch}) and {WALK}, got {args.chunk}")
    if args.size < 15:
        raise ValueError(f"--size must be at least 15, got {args.size}")
    return nets


def stream(args: argparse.Namespace, fits: list[Fit], collect, test, key: jax.Array, payload: dict) -> None:
    """Fit every network on each chunk of fresh states in turn; a curve row per network and
    chunk in ``payload["curve"]``, the JSON written after every chunk."""
    rng = np.random.default_rng(args.seed)
    curve = payload["curve"]
    chunks = -(-args.states // args.chunk)
    for c in range(chunks):
        raw = collect(jax.random.fold_in(key, c))
        chunk = take(raw, np.asarray(raw[3]))
        for fit in fits:
            fit.train(chunk, args.batch, args.passes, rng)
            row = dict(
                network=fit.name,
                lr=args.rates[fit.name],
                chunk=c + 1,
                states=fit.states,
                loss=fit.loss,
                train_agreement=fit.agreement(tuple(x[:4096] for x in chunk)),
                heldout_agreement=fit.agreement(test),
                fit_s=fit.seconds,
            )
            curve.append(row)
            print(
                f"  chunk {c + 1}/{chunks} {fit.name:9s} {fit.states:8d} states  loss {fit.loss:.4f}  "
                f"agreement: chunk {row['train_agreement']:.3f}, held-out {row['heldout_agreement']:.3f}  "
                f"({fit.seconds:.0f} s)",
                flush=True,
            )
        write_json(args.out, payload)


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        names = check(args)
    except ValueError as e:
        print(f"map_probe.py: error: {e}", file=sys.stderr)
        return 2
    info = machine()
    print(f"map-only probe at {args.size}x{args.size} on {info['cpu']}, {info['date']}", flush=True)
    key = jax.random.key(args.seed)
    k_test, k_init, k_data = jax.random.split(key, 3)
    test_data = collector(args.size, args.heldout, args.walk)(k_test)
    test = take(test_data, np.asarray(test_data[3]))
    base = float(np.mean(test[1] == 12))
    # The wavefront sees paths of at most ``iterations`` steps: where greedy's goal lies farther
    # it can only guess (its ceiling).
    lengths = np.asarray(test_data[4])[np.asarray(test_data[3])]
    within = float(np.mean(lengths <= args.iterations))
    print(
        f"  {len(test[1])} held-out states; own-cluster base rate {base:.3f}; greedy's goal within "
        f"{args.iterations} steps in {within:.3f}",
        flush=True,
    )
    payload = {
        "benchmark": "map_probe",
        "machine": info,
        "args": vars(args),
        "base_rate": base,
        "goal_within_iterations": within,
        "goal_path_length": reach(lengths),
        "curve": [],
    }
    if args.reach_only:
        write_json(args.out, payload)
        print(markdown_table([payload["goal_path_length"]], [(k, k) for k in payload["goal_path_length"]]))
        print(f"\nwrote {args.out}")
        return 0
    fits = []
    for i, n in enumerate(names):
        net = make_network(n, args.iterations, args.hidden)
        fits.append(Fit(n, net, args.rates[n], jax.random.fold_in(k_init, i), test[0]))
    stream(args, fits, collector(args.size, args.chunk), test, k_data, payload)
    finish(payload, names, args.out)
    return 0


def finish(payload: dict, names: list[str], out: str) -> None:
    """Each network's last row as ``payload["final"]``, the JSON and the table."""
    final = [max((r for r in payload["curve"] if r["network"] == n), key=lambda r: r["chunk"]) for n in names]
    payload["final"] = final
    write_json(out, payload)
    print()
    cols = [
        ("network", "network"),
        ("lr", "learning rate"),
        ("states", "training states"),
        ("train_agreement", "agreement (last chunk)"),
        ("heldout_agreement", "agreement (held-out mazes)"),
        ("fit_s", "fit seconds"),
    ]
    print(markdown_table(final, cols))
    print(f"\nown-cluster base rate (held-out): {payload['base_rate']:.3f}; wrote {out}")


if __name__ == "__main__":
    raise SystemExit(main())
