"""Trainer throughput: the config's whole training iteration, its collect and its gradient steps
at several batch sizes; the Q-network's FLOP rate beside a matrix-multiply peak measured in the
same run, and the CNN implementations.

    python benchmarks/train_throughput.py                      # envs 64, 512, 2048 at 50x50
    python benchmarks/train_throughput.py --num-envs 512 --skip-network --baseline main
    python benchmarks/train_throughput.py --num-envs 512 --config configs/paper.yaml

Timed (median of repeats after warm-up calls, compilation excluded), with the trainer's own
jitted programs and the state donated as in training:
- "iteration": the config's whole iteration: ``env_steps_per_iter`` batched env steps
  (epsilon-greedy acting: the network's forward pass on num_envs observations, then
  ``ExplorationEnv.step``) into the replay buffer, then ``grad_steps_per_iter`` gradient steps
  (Double DQN loss: forward on s, on s' with the online and target nets, backward, Adam);
- "collect": the same iteration without its gradient steps;
- "learn": one gradient step, (iteration - collect) / grad_steps_per_iter;
- the Q-networks side by side (the paper's CNN at two widths, the cluster-aligned network on a
  map and on features, the wavefront network on a map): forward at num_envs, gradient at the
  batch size;
- the paper's CNN alone, for each implementation (im2col + matmul vs XLA's convolution) and
  dtype, with FLOP rates from XLA's cost analysis.
``--baseline REV`` also builds the trainer of git revision REV's ``mars_jax`` (exported by
``git archive`` and imported beside this tree's, with REV's version of the config file where it
has one) and times both in alternation, call by call, in this one process; the ratios
this / REV are the medians of the per-pair ratios (below 1: this tree is faster). Time any change
to the trainer's path, the env or the networks this way against the previous main before it is
committed. JSON to benchmarks/results/train_throughput.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import (  # noqa: E402
    ROOT,
    check_revision,
    file_at,
    load_library,
    machine,
    markdown_table,
    paired_ratio,
    time_jax,
    write_json,
)
from mars_jax.infra.cli import int_list  # noqa: E402
from mars_jax.learn import config as config_lib  # noqa: E402
from mars_jax.learn import dqn, networks  # noqa: E402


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
            net = dataclasses.replace(networks.from_config(dataclasses.replace(cfg, conv=impl)), dtype=dtype)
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
    ("wavefront (32 iterations), map", {"q_network": "wavefront", "observation": "map"}),
)


def network_comparison(cfg: dqn.DQNConfig, num_envs: int, repeats: int) -> list[dict]:
    """The Q-networks side by side (float32): forward at ``num_envs`` observations of their kind
    and one gradient at the config's batch size."""
    rows = []
    for label, overrides in NETWORKS:
        c = dataclasses.replace(cfg, **overrides)
        net = networks.from_config(c)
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


TRAINER_MODULES = {"config": "learn.config", "dqn": "learn.dqn"}


def trainer_programs(lib: dict, values: dict, num_envs: int) -> dict:
    """The two programs of one library's trainer at ``num_envs`` and the state they share:
    ``collect`` (an iteration without gradient steps: ``env_steps_per_iter`` batched env steps
    into the buffer) and ``iteration`` (the config's whole iteration: those env steps, then
    ``grad_steps_per_iter`` gradient steps, learning from the first call on). Both are jitted as
    the trainer runs them, the state donated (else every call would copy the replay buffer)."""
    config_lib, dqn_lib = lib["config"], lib["dqn"]
    base = config_lib.build(values)
    cfg = dataclasses.replace(base, num_envs=num_envs, buffer_size=max(base.buffer_size, num_envs))
    collect_cfg = dataclasses.replace(cfg, grad_steps_per_iter=0)
    learn_cfg = dataclasses.replace(cfg, learning_starts=0)
    state = jax.jit(dqn_lib.make_init(collect_cfg))(jax.random.key(0))
    collect = jax.jit(dqn_lib.make_iteration(collect_cfg), donate_argnums=0)
    iteration = jax.jit(dqn_lib.make_iteration(learn_cfg), donate_argnums=0)
    for _ in range(3):  # a few steps into the mazes, and both programs compiled
        state = collect(state)[0]
    state = jax.block_until_ready(iteration(state)[0])
    return {"config": cfg, "state": state, "collect": collect, "iteration": iteration}


def time_trainers(libs: dict, values: dict, num_envs: int, repeats: int) -> dict:
    """Median ms of each library's ``collect`` and ``iteration`` (``trainer_programs``), timed
    call by call in alternation, so that the machine's drift falls on every library alike. In a
    repeat both programs start from copies of the same state (the env's work varies from step
    to step: a dead end's global walk, a new maze), so their difference is the gradient steps;
    between repeats the state moves on by an untimed collect.
    Returns {name: {"collect": [s, ...], "iteration": [s, ...], "config": its DQNConfig}}."""
    import time

    copy = jax.jit(lambda tree: jax.tree_util.tree_map(jnp.copy, tree))
    built = {name: trainer_programs(lib, values[name], num_envs) for name, lib in libs.items()}
    times = {name: {"collect": [], "iteration": []} for name in built}
    for _ in range(repeats):
        for program in ("collect", "iteration"):
            for name, b in built.items():
                state = jax.block_until_ready(copy(b["state"]))
                start = time.perf_counter()
                jax.block_until_ready(b[program](state)[0])
                times[name][program].append(time.perf_counter() - start)
        for b in built.values():
            b["state"] = b["collect"](b["state"])[0]
    for name, b in built.items():
        times[name]["config"] = b["config"]
    return times


def trainer_row(times: dict) -> dict:
    """One library's figures from ``time_trainers``: collect and iteration ms (medians), a
    gradient step's ms (the iteration less the collect, over its gradient steps), env steps/s."""
    import statistics

    cfg = times["config"]
    collect, iteration = (statistics.median(times[p]) for p in ("collect", "iteration"))
    learn = max(iteration - collect, 1e-9) / max(cfg.grad_steps_per_iter, 1)
    steps = cfg.env_steps_per_iter * cfg.num_envs * getattr(cfg, "num_agents", 1)
    return dict(
        num_envs=cfg.num_envs,
        size=cfg.size,
        batch_size=cfg.batch_size,
        grad_steps_per_iter=cfg.grad_steps_per_iter,
        collect_ms=collect * 1e3,
        env_steps_per_s=steps / collect,
        learn_ms=learn * 1e3,
        grad_steps_per_s=1.0 / learn,
        config_iteration_ms=iteration * 1e3,
        iterations_per_s=1.0 / iteration,
    )


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default="configs/default.yaml")
    parser.add_argument("--num-envs", default="64,512,2048")
    parser.add_argument("--size", type=int, default=None, help="maze side (default: the config's)")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--skip-network", action="store_true", help="only the trainer rows")
    parser.add_argument("--out", default="benchmarks/results/train_throughput.json")
    parser.add_argument(
        "--baseline", metavar="REV", help="also time git revision REV's trainer, interleaved with this tree's"
    )
    return parser


def check_args(args: argparse.Namespace) -> tuple[list[int], dict, dqn.DQNConfig] | None:
    """(num_envs, the config's values with ``--size``, its DQNConfig); None once the first problem
    is printed as a usage error."""
    try:
        nums = int_list(args.num_envs, "--num-envs")
        if args.repeats < 1:
            raise ValueError("--repeats must be at least 1")
        base_values = config_lib.load_yaml(args.config)
        if args.size is not None:
            base_values["size"] = args.size
        base = config_lib.build(base_values)
        if args.baseline and not check_revision(args.baseline):
            raise ValueError(f"--baseline {args.baseline} is not a git revision")
    except ValueError as err:
        print(f"train_throughput.py: error: {err}", file=sys.stderr)
        return None
    return nums, base_values, base


def trainer_libraries(args: argparse.Namespace, base_values: dict) -> tuple[dict, dict]:
    """({name: library}, {name: config values}) of this tree and, with ``--baseline``, of REV
    (with REV's version of the config file where it has one)."""
    libs = {"this": load_library(None, TRAINER_MODULES)}
    values = {"this": base_values}
    if args.baseline:
        libs[args.baseline] = load_library(args.baseline, TRAINER_MODULES)
        config_path = Path(args.config).resolve()
        inside = config_path.is_relative_to(ROOT)
        # the config as that revision had it (this tree's where it had none)
        theirs = file_at(args.baseline, config_path.relative_to(ROOT).as_posix()) if inside else None
        values[args.baseline] = dict(base_values) if theirs is None else yaml.safe_load(theirs)
        if args.size is not None:
            values[args.baseline]["size"] = args.size
    return libs, values


def trainer_line(n: int, row: dict, baseline: str | None) -> str:
    """The progress line(s) of the trainer row at ``n`` envs."""
    line = (
        f"  envs={n:<5} collect {row['collect_ms']:7.1f} ms ({row['env_steps_per_s']:8.0f} env steps/s)  "
        f"learn {row['learn_ms']:7.1f} ms ({row['grad_steps_per_s']:5.1f} grad steps/s)  "
        f"iteration {row['config_iteration_ms']:7.1f} ms"
    )
    if baseline:
        line += (
            f"\n  {baseline:>10s}: collect {row['baseline_collect_ms']:7.1f} ms, learn "
            f"{row['baseline_learn_ms']:7.1f} ms, "
            f"iteration {row['baseline_config_iteration_ms']:7.1f} ms; "
            f"this / {baseline}: iteration {row['iteration_vs_baseline']:.3f}, "
            f"collect {row['collect_vs_baseline']:.3f}"
        )
    return line


def trainer_rows(
    args: argparse.Namespace, libs: dict, values: dict, nums: list[int], payload: dict
) -> list[dict]:
    """The trainer row at each of ``nums`` envs, ``payload`` written after each."""
    rows = []
    for n in nums:
        times = time_trainers(libs, values, n, args.repeats)
        row = trainer_row(times["this"])
        if args.baseline:
            old = trainer_row(times[args.baseline])
            row.update({f"baseline_{k}": v for k, v in old.items() if k.endswith(("_ms", "_per_s"))})
            ours, theirs = times["this"], times[args.baseline]
            row["iteration_vs_baseline"] = paired_ratio(ours["iteration"], theirs["iteration"])
            row["collect_vs_baseline"] = paired_ratio(ours["collect"], theirs["collect"])
        rows.append(row)
        payload["trainer"] = rows
        write_json(args.out, payload)
        print(trainer_line(n, row, args.baseline), flush=True)
    return rows


def measure_networks(
    args: argparse.Namespace, base: dqn.DQNConfig, nums: list[int], peak: float, payload: dict
) -> None:
    """The network comparison and the CNN implementations into ``payload`` (written after each)."""
    n_fwd = 512 if 512 in nums else nums[0]
    payload["networks"] = network_comparison(base, n_fwd, args.repeats)
    write_json(args.out, payload)
    payload["network"] = network_rows(
        dataclasses.replace(base, q_network="cnn", observation="map"), n_fwd, peak, args.repeats
    )
    write_json(args.out, payload)


def print_trainer_table(rows: list[dict], base: dqn.DQNConfig, baseline: str | None) -> None:
    """The trainer rows as a Markdown table, after a blank line."""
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
                    ("baseline_config_iteration_ms", f"ms per iteration at {baseline}"),
                    ("iteration_vs_baseline", "iteration this / baseline"),
                    ("baseline_env_steps_per_s", f"env steps/s at {baseline}"),
                    ("collect_vs_baseline", "collect this / baseline"),
                ]
                if baseline
                else []
            ),
        )
    )


def print_network_tables(payload: dict) -> None:
    """The network comparison and the CNN implementations as Markdown tables."""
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


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    checked = check_args(args)
    if checked is None:
        return 2
    nums, base_values, base = checked
    info = machine()
    print(f"train throughput on {info['cpu']} ({info['cores']} cores, {info['backend']}), {info['date']}")
    peak = matmul_peak()
    print(f"  matmul peak (2048^2 float32): {peak / 1e9:.0f} GFLOP/s", flush=True)
    payload = {"benchmark": "train_throughput", "machine": info, "args": vars(args)}
    payload["matmul_gflops"] = peak / 1e9
    libs, values = trainer_libraries(args, base_values)
    rows = trainer_rows(args, libs, values, nums, payload)
    if not args.skip_network:
        measure_networks(args, base, nums, peak, payload)
    print_trainer_table(rows, base, args.baseline)
    if not args.skip_network:
        print_network_tables(payload)
    path = write_json(args.out, payload)
    print(f"\nwrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
