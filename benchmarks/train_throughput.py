"""Trainer throughput: env steps/s and gradient steps/s at several batch sizes, the Q-network's
FLOP rate beside a matrix-multiply peak measured in the same run, and the CNN implementations.

    python benchmarks/train_throughput.py                      # envs 64, 512, 2048 at 50x50
    python benchmarks/train_throughput.py --num-envs 512 --config configs/paper.yaml

Timed (median of repeats after a warm-up call, compilation excluded):
- "collect": one batched env step with epsilon-greedy acting (network forward on num_envs
  observations + ``ExplorationEnv.step``), i.e. an iteration with no gradient step;
- "learn": one gradient step (Double DQN loss: forward on s, forward on s' with the online and
  target nets, backward), from the config's batch size (an iteration with 8 gradient steps
  less a collect-only one, over 8);
- the Q-networks side by side (the paper's CNN at two widths, the cluster-aligned network on a
  map and on features): forward at num_envs, gradient at the batch size;
- the paper's CNN alone, for each implementation (im2col + matmul vs XLA's convolution) and
  dtype, with FLOP rates from XLA's cost analysis.
``--baseline REV`` also times the trainer rows with git revision REV's ``mars_jax`` (this
script, REV's library, one after the other in the same run) and reports the ratio.
JSON to benchmarks/results/train_throughput.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import (  # noqa: E402
    check_revision,
    machine,
    markdown_table,
    run_with_library_of,
    time_jax,
    write_json,
)
from mars_jax import config as config_lib  # noqa: E402
from mars_jax import dqn, networks  # noqa: E402
from mars_jax.cli import int_list  # noqa: E402


def flops_of(fn, *args) -> float:
    """FLOPs of one call of the jitted ``fn`` by XLA's cost analysis (0 when unavailable)."""
    try:
        cost = jax.jit(fn).lower(*args).compile().cost_analysis()
        if isinstance(cost, list):
            cost = cost[0]
        return float(cost.get("flops", 0.0))
    except Exception:  # cost analysis is best effort across backends
        return 0.0


def matmul_peak(n: int = 2048, repeats: int = 5) -> float:
    """FLOP/s of an n x n float32 matmul (this machine's practical peak)."""
    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    f = jax.jit(lambda a: a @ a)
    return 2 * n**3 / time_jax(f, a, repeats=repeats)


def network_rows(cfg: dqn.DQNConfig, num_envs: int, peak: float, repeats: int) -> list[dict]:
    rows = []
    codes = jax.random.randint(jax.random.key(1), (max(num_envs, cfg.batch_size), 45, 45), 0, 3)
    codes = codes.astype(jnp.int8)  # the "map" observation
    for impl in networks.IMPLEMENTATIONS:
        for dtype in (jnp.float32, jnp.bfloat16):
            net = dataclasses.replace(dataclasses.replace(cfg, conv=impl).network(), dtype=dtype)
            params = net.init(jax.random.key(0), codes[:1])
            obs = codes[:num_envs]
            fwd = lambda p, o, net=net: net.apply(p, o)
            batch = obs[: cfg.batch_size] if num_envs >= cfg.batch_size else obs
            grad = lambda p, o, net=net: jax.grad(lambda p: net.apply(p, o).mean())(p)
            t_fwd = time_jax(jax.jit(fwd), params, obs, repeats=repeats)
            t_grad = time_jax(jax.jit(grad), params, batch, repeats=repeats)
            f_fwd, f_grad = flops_of(fwd, params, obs), flops_of(grad, params, batch)
            rows.append(
                dict(
                    conv=impl,
                    dtype=jnp.dtype(dtype).name,
                    forward_batch=int(obs.shape[0]),
                    forward_ms=t_fwd * 1e3,
                    forward_gflops=f_fwd / t_fwd / 1e9,
                    forward_of_peak=f_fwd / t_fwd / peak,
                    grad_batch=int(batch.shape[0]),
                    grad_ms=t_grad * 1e3,
                    grad_gflops=f_grad / t_grad / 1e9,
                    grad_of_peak=f_grad / t_grad / peak,
                )
            )
            print(
                f"  net {impl:7s} {rows[-1]['dtype']:8s} forward[{obs.shape[0]}] {t_fwd * 1e3:7.1f} ms "
                f"({rows[-1]['forward_of_peak']:.1%} of peak)  grad[{batch.shape[0]}] {t_grad * 1e3:7.1f} ms "
                f"({rows[-1]['grad_of_peak']:.1%})",
                flush=True,
            )
    return rows


NETWORKS = (
    ("paper CNN (16, 32), map", {"q_network": "cnn", "observation": "map", "features": (16, 32)}),
    ("paper CNN (64, 64), map", {"q_network": "cnn", "observation": "map", "features": (64, 64)}),
    ("cluster, map", {"q_network": "cluster", "observation": "map"}),
    ("cluster, features", {"q_network": "cluster", "observation": "features"}),
)


def network_comparison(cfg: dqn.DQNConfig, num_envs: int, repeats: int) -> list[dict]:
    """The Q-networks side by side (float32): forward at ``num_envs`` observations of their kind
    and one gradient at the config's batch size."""
    rows = []
    for label, overrides in NETWORKS:
        c = dataclasses.replace(cfg, **overrides)
        net = c.network()
        space = dqn.make_env(c).observation_space()
        obs = jax.vmap(space.sample)(jax.random.split(jax.random.key(1), max(num_envs, c.batch_size)))
        params = net.init(jax.random.key(0), obs[:1])
        fwd = jax.jit(lambda p, o, net=net: net.apply(p, o))
        grad = jax.jit(lambda p, o, net=net: jax.grad(lambda p: net.apply(p, o).mean())(p))
        t_fwd = time_jax(fwd, params, obs[:num_envs], repeats=repeats)
        t_grad = time_jax(grad, params, obs[: c.batch_size], repeats=repeats)
        rows.append(dict(network=label, forward_ms=t_fwd * 1e3, grad_ms=t_grad * 1e3))
        print(
            f"  {label:26s} forward[{num_envs}] {t_fwd * 1e3:7.1f} ms  "
            f"grad[{c.batch_size}] {t_grad * 1e3:7.1f} ms"
        )
    base = rows[0]
    for r in rows:
        r["forward_speedup"] = base["forward_ms"] / r["forward_ms"]
        r["grad_speedup"] = base["grad_ms"] / r["grad_ms"]
    return rows


def time_donated(fn, state, repeats: int):
    """Median wall time (s) of ``state = fn(state)[0]`` (``fn`` donates its argument) after a
    warm-up call; returns it and the last state."""
    import statistics
    import time

    state = jax.block_until_ready(fn(state)[0])
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        state = jax.block_until_ready(fn(state)[0])
        times.append(time.perf_counter() - start)
    return statistics.median(times), state


def trainer_row(cfg: dqn.DQNConfig, repeats: int) -> dict:
    """Time a collect-only iteration of the real trainer and one with 8 gradient steps; a
    gradient step costs an eighth of the difference (8 steps keep it above the timing noise)."""
    collect_cfg = dataclasses.replace(cfg, env_steps_per_iter=1, grad_steps_per_iter=0)
    learn_cfg = dataclasses.replace(cfg, env_steps_per_iter=1, grad_steps_per_iter=8, learning_starts=0)
    state = jax.jit(dqn.make_init(collect_cfg))(jax.random.key(0))
    # The state is donated, as in training (one ``lax.scan`` over iterations): without it every
    # call would copy the replay buffer (hundreds of MB) into a fresh output.
    collect = jax.jit(dqn.make_iteration(collect_cfg), donate_argnums=0)
    full = jax.jit(dqn.make_iteration(learn_cfg), donate_argnums=0)
    for _ in range(3):  # a few steps into the mazes
        state, _ = collect(state)
    t_collect, state = time_donated(collect, state, repeats)
    t_full, state = time_donated(full, state, repeats)
    t_learn = max(t_full - t_collect, 1e-9) / 8
    return dict(
        num_envs=cfg.num_envs,
        size=cfg.size,
        batch_size=cfg.batch_size,
        collect_ms=t_collect * 1e3,
        env_steps_per_s=cfg.num_envs / t_collect,
        learn_ms=t_learn * 1e3,
        grad_steps_per_s=1.0 / t_learn,
        config_iteration_ms=(cfg.env_steps_per_iter * t_collect + cfg.grad_steps_per_iter * t_learn) * 1e3,
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="configs/default.yaml")
    parser.add_argument("--num-envs", default="64,512,2048")
    parser.add_argument("--size", type=int, default=None, help="maze side (default: the config's)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip-network", action="store_true", help="only the trainer rows")
    parser.add_argument("--out", default="benchmarks/results/train_throughput.json")
    parser.add_argument(
        "--baseline", metavar="REV", help="also time the trainer rows with git revision REV's library"
    )
    args = parser.parse_args(argv)
    try:
        nums = int_list(args.num_envs, "--num-envs")
        if args.repeats < 1:
            raise ValueError("--repeats must be at least 1")
        values = config_lib.load_yaml(args.config)
        if args.size is not None:
            values["size"] = args.size
        base = config_lib.build(values)
        if args.baseline and not check_revision(args.baseline):
            raise ValueError(f"--baseline {args.baseline} is not a git revision")
    except ValueError as err:
        print(f"train_throughput.py: error: {err}", file=sys.stderr)
        return 2
    info = machine()
    print(f"train throughput on {info['cpu']} ({info['cores']} cores, {info['backend']}), {info['date']}")
    peak = matmul_peak()
    print(f"  matmul peak (2048^2 float32): {peak / 1e9:.0f} GFLOP/s", flush=True)
    payload = {"benchmark": "train_throughput", "machine": info, "args": vars(args)}
    payload["matmul_gflops"] = peak / 1e9
    baseline = {}
    if args.baseline:
        argv_base = ["--config", args.config, "--num-envs", args.num_envs, "--repeats", str(args.repeats)]
        argv_base += ["--skip-network"] + (["--size", str(args.size)] if args.size is not None else [])
        old = run_with_library_of(args.baseline, "benchmarks/train_throughput.py", argv_base)
        baseline = {r["num_envs"]: r["env_steps_per_s"] for r in old["trainer"]}
    rows = []
    for n in nums:
        cfg = dataclasses.replace(base, num_envs=n, buffer_size=max(base.buffer_size, n))
        row = trainer_row(cfg, args.repeats)
        if n in baseline:
            row["baseline_env_steps_per_s"] = baseline[n]
            row["speedup_vs_baseline"] = row["env_steps_per_s"] / baseline[n]
        rows.append(row)
        payload["trainer"] = rows
        write_json(args.out, payload)
        print(
            f"  envs={n:<5} collect {row['collect_ms']:7.1f} ms ({row['env_steps_per_s']:8.0f} env steps/s)  "
            f"learn {row['learn_ms']:7.1f} ms ({row['grad_steps_per_s']:5.1f} grad steps/s)",
            flush=True,
        )
    if not args.skip_network:
        n_fwd = 512 if 512 in nums else nums[0]
        payload["networks"] = network_comparison(base, n_fwd, args.repeats)
        write_json(args.out, payload)
        payload["network"] = network_rows(
            dataclasses.replace(base, q_network="cnn", observation="map"), n_fwd, peak, args.repeats
        )
        write_json(args.out, payload)
    print()
    print(
        markdown_table(
            rows,
            [
                ("num_envs", "envs"),
                ("env_steps_per_s", "env steps/s (collect)"),
                ("grad_steps_per_s", f"grad steps/s (batch {base.batch_size})"),
                ("config_iteration_ms", "ms per iteration of the config"),
            ]
            + (
                [
                    ("baseline_env_steps_per_s", f"env steps/s at {args.baseline}"),
                    ("speedup_vs_baseline", "x"),
                ]
                if args.baseline
                else []
            ),
        )
    )
    if not args.skip_network:
        print()
        print(
            markdown_table(
                payload["networks"],
                [
                    ("network", "network"),
                    ("forward_ms", "forward ms"),
                    ("forward_speedup", "x (16, 32) CNN"),
                    ("grad_ms", "grad ms"),
                    ("grad_speedup", "x (16, 32) CNN"),
                ],
            )
        )
        print()
        print(
            markdown_table(
                payload["network"],
                [
                    ("conv", "conv"),
                    ("dtype", "dtype"),
                    ("forward_ms", "forward ms"),
                    ("forward_of_peak", "of peak"),
                    ("grad_ms", "grad ms"),
                    ("grad_of_peak", "of peak"),
                ],
            )
        )
    path = write_json(args.out, payload)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
