"""Memory of training and evaluation at scale, from shapes and XLA's buffer assignment (nothing
is allocated: states are abstract, programs are compiled, not run).

    python benchmarks/memory.py                                  # 4096 envs at 100x100, 512 at 200x200
    python benchmarks/memory.py --cases train:4096:100,eval:512:200

For each case: the bytes of the state by part (what a checkpoint and the device hold between
calls) and, from ``compiled.memory_analysis()``, the arguments, outputs and temporaries of one
call; peak = arguments + temporaries + outputs not aliased to donated arguments. "train" is
one iteration of ``configs/default.yaml`` (network, buffer and env states) at that env count and
size; "eval" is one round of MARS-5 (the default network) over that many mazes.
JSON to benchmarks/results/memory.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import machine, markdown_table, write_json  # noqa: E402
from mars_jax.envs import policies, rollout  # noqa: E402
from mars_jax.evaluate import evaluation
from mars_jax.learn import config as config_lib  # noqa: E402
from mars_jax.learn import dqn, networks

MB = 2**20


def nbytes(tree) -> int:
    def size(x):
        if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
            return int(np.prod(x.shape)) * 8
        return int(np.prod(x.shape)) * x.dtype.itemsize

    return sum(size(x) for x in jax.tree_util.tree_leaves(tree))


def analysis(compiled) -> dict:
    m = compiled.memory_analysis()
    arg, out, tmp = m.argument_size_in_bytes, m.output_size_in_bytes, m.temp_size_in_bytes
    alias = getattr(m, "alias_size_in_bytes", 0)
    return {
        "arguments_mb": arg / MB,
        "outputs_mb": out / MB,
        "temporaries_mb": tmp / MB,
        "peak_mb": (arg + tmp + out - alias) / MB,
    }


def train_case(num_envs: int, size: int) -> dict:
    values = config_lib.load_yaml("configs/default.yaml")
    cfg = config_lib.build({**values, "num_envs": num_envs, "size": size})
    cfg = dataclasses.replace(cfg, buffer_size=max(cfg.buffer_size, num_envs))
    state = jax.eval_shape(dqn.make_init(cfg), jax.random.key(0))
    compiled = jax.jit(dqn.make_run(cfg, 1), donate_argnums=0).lower(state).compile()
    parts = {
        "env_states_mb": nbytes(state.env_state) / MB,
        "replay_buffer_mb": nbytes(state.buffer) / MB,
        "networks_and_optimiser_mb": nbytes((state.params, state.target_params, state.opt_state)) / MB,
        "maze_bank_mb": nbytes(state.env_params) / MB,
    }
    per_env = nbytes(state.env_state) / num_envs
    row = {"case": "train", "num_envs": num_envs, "size": size, **parts}
    return {**row, "env_state_kb_per_env": per_env / 1024, **analysis(compiled)}


def eval_case(num_envs: int, size: int) -> dict:
    cfg = config_lib.build(config_lib.load_yaml("configs/default.yaml"))
    net = networks.from_config(cfg)
    params = jax.eval_shape(lambda: networks.init_params(cfg, jax.random.key(0)))
    env = evaluation.swarm_env(cfg, size, 5)  # observing what the model reads
    ep = env.default_params
    states = jax.eval_shape(lambda k: rollout.new_mazes(env, k, num_envs, ep), jax.random.key(0))

    def one_round(states, net_params):
        policy = policies.q_argmax(net, net_params)
        return jax.vmap(lambda s: env.play_round(s, policy(env.observe(s), s), ep)[0])(states)

    compiled = jax.jit(one_round, donate_argnums=0).lower(states, params).compile()
    return {"case": "eval (MARS-5)", "num_envs": num_envs, "size": size, "env_states_mb": nbytes(states) / MB,
            "env_state_kb_per_env": nbytes(states) / num_envs / 1024, **analysis(compiled)}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", default="train:4096:100,train:512:200,eval:4096:100,eval:512:200")
    p.add_argument("--out", default="benchmarks/results/memory.json")
    args = p.parse_args(argv)
    try:
        cases = []
        for item in args.cases.split(","):
            kind, n, size = item.split(":")
            if kind not in ("train", "eval") or int(n) < 1 or int(size) < 15:
                raise ValueError
            cases.append((kind, int(n), int(size)))
    except ValueError:
        print(f"memory.py: error: --cases must be kind:num_envs:size items (kind train or eval, size >= 15), "
              f"got {args.cases!r}", file=sys.stderr)  # fmt: skip
        return 2
    rows = []
    for kind, n, size in cases:
        rows.append((train_case if kind == "train" else eval_case)(n, size))
        print(rows[-1], flush=True)
    write_json(args.out, {"machine": machine(), "args": vars(args), "rows": rows})
    columns = [
        ("case", "case"), ("num_envs", "envs"), ("size", "L"), ("env_states_mb", "env states (MB)"),
        ("env_state_kb_per_env", "KB per env"), ("replay_buffer_mb", "replay buffer (MB)"),
        ("arguments_mb", "arguments (MB)"), ("temporaries_mb", "temporaries (MB)"), ("peak_mb", "peak (MB)"),
    ]  # fmt: skip
    print(markdown_table(rows, columns))
    return 0


if __name__ == "__main__":
    sys.exit(main())
