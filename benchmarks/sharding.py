"""Env throughput on 1 and 2 devices, side by side in one run.

    python benchmarks/sharding.py                        # 2 forced CPU devices unless JAX already has more
    python benchmarks/sharding.py --devices 1,2,4 --num-envs 512 --size 50

On a CPU, ``--xla_force_host_platform_device_count`` splits the host into N XLA devices (set here
before JAX starts, unless ``XLA_FLAGS`` already names a count); on GPUs the devices are real.
Timed (median over repeats after a warm-up, compilation excluded): ``steps`` batched steps of the
training MDP (``ExplorationEnv``, greedy-cluster actions) and one greedy-5 round of
``SwarmEnv``, the env batch split over the first N devices (``mars_jax.infra.sharding``).
JSON to benchmarks/results/sharding.json.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

if __name__ == "__main__" and "xla_force_host_platform_device_count" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import machine, markdown_table, time_jax, write_json  # noqa: E402
from mars_jax.envs import rollout
from mars_jax.envs.base import GREEDY  # noqa: E402
from mars_jax.envs.exploration import ExplorationEnv  # noqa: E402
from mars_jax.envs.swarm import SwarmEnv  # noqa: E402
from mars_jax.infra import sharding  # noqa: E402
from mars_jax.infra.cli import int_list  # noqa: E402


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--devices", default="1,2", help="device counts to compare, comma-separated")
    p.add_argument("--num-envs", type=int, default=512)
    p.add_argument("--size", type=int, default=50)
    p.add_argument("--steps", type=int, default=8, help="batched training-MDP steps per timed call")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default="benchmarks/results/sharding.json")
    return p


def measure(n_dev: int, num_envs: int, size: int, steps: int, repeats: int) -> dict:
    mesh = sharding.make_mesh(n_dev)
    split = sharding.batched(mesh)
    env = ExplorationEnv(size=size)
    params = env.default_params
    keys = jax.random.split(jax.random.key(0), num_envs)
    _, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    states = jax.device_put(states, split)

    @jax.jit
    def collect(states):
        def body(s, k):
            actions = jnp.full((num_envs,), 12, jnp.int32)
            _, s, r, _, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(k, num_envs), s, actions, params
            )
            return jax.lax.with_sharding_constraint(s, split), r.mean()

        return jax.lax.scan(body, states, jax.random.split(jax.random.key(1), steps))

    t_collect = time_jax(collect, states, repeats=repeats)
    swarm = SwarmEnv(size=size, num_agents=5)
    sp = swarm.default_params
    s5 = jax.device_put(rollout.new_mazes(swarm, jax.random.key(2), num_envs, sp), split)
    greedy = jnp.full((num_envs, 5), GREEDY, jnp.int32)
    round5 = jax.jit(lambda s: jax.vmap(swarm.play_round, in_axes=(0, 0, None))(s, greedy, sp)[0])
    t_round = time_jax(round5, s5, repeats=repeats)
    return {
        "devices": n_dev,
        "num_envs": num_envs,
        "size": size,
        "train_env_steps_per_s": num_envs * steps / t_collect,
        "greedy5_decisions_per_s": num_envs * 5 / t_round,
        "envs_per_device": num_envs // n_dev,
    }


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        counts = int_list(args.devices, "--devices")
        if max(counts) > len(jax.devices()):
            raise ValueError(f"--devices: JAX sees {len(jax.devices())} devices, asked for {max(counts)}")
        for n in counts:
            if args.num_envs % n:
                raise ValueError(
                    f"--num-envs ({args.num_envs}) must be divisible by every device count ({n})"
                )
    except ValueError as e:
        print(f"sharding.py: error: {e}", file=sys.stderr)
        return 2
    rows = [measure(n, args.num_envs, args.size, args.steps, args.repeats) for n in counts]
    base = rows[0]
    for r in rows:
        r["speedup_vs_first"] = r["train_env_steps_per_s"] / base["train_env_steps_per_s"]
    payload = {"machine": machine(), "args": vars(args), "rows": rows}
    write_json(args.out, payload)
    columns = [
        ("devices", "devices"),
        ("envs_per_device", "envs per device"),
        ("train_env_steps_per_s", "training-MDP env steps/s"),
        ("greedy5_decisions_per_s", "greedy-5 decisions/s"),
        ("speedup_vs_first", "speed-up"),
    ]
    print(markdown_table(rows, columns))
    return 0


if __name__ == "__main__":
    sys.exit(main())
