"""Run by tests/test_sharding.py in a fresh process with two forced CPU devices: training and
evaluation on a 2-device mesh against the same on one device; prints one JSON line."""

import os

os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"

import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
import train as train_cli  # noqa: E402
from mars_jax.envs import policies
from mars_jax.envs.swarm import SwarmEnv  # noqa: E402
from mars_jax.envs.types import EnvParams  # noqa: E402
from mars_jax.evaluate import evaluation
from mars_jax.infra import sharding  # noqa: E402
from mars_jax.learn import checkpoint, dqn


def main() -> None:
    out: dict = {"devices": len(jax.devices())}
    cfg = dqn.DQNConfig(
        size=15, num_envs=4, total_steps=4 * 8, maze_bank=4, buffer_size=64, learning_starts=8,
        batch_size=8, features=(2, 4), max_rounds=40,
    )  # fmt: skip
    mesh = sharding.make_mesh(2)

    def chunks(state, mesh=None):  # 4 chunks of 2 iterations, as train.py runs them (log_every 2)
        metrics = []
        for _ in range(4):
            state, m = dqn.jitted_run(cfg, 2, mesh)(state)
            metrics.append(m)
        return state, {k: np.concatenate([np.asarray(m[k]) for m in metrics]) for k in metrics[0]}

    one, m1 = chunks(dqn.jitted_init(cfg)(jax.random.key(0)))
    two, m2 = chunks(dqn.jitted_init(cfg, mesh)(jax.random.key(0)), mesh)
    out["metrics_equal"] = {k: bool(np.array_equal(m1[k], m2[k], equal_nan=True)) for k in m1}
    out["loss_max_rel"] = float(np.nanmax(np.abs(m1["loss"] - m2["loss"]) / np.abs(m1["loss"])))
    diffs = jax.tree_util.tree_map(
        lambda a, b: float(np.max(np.abs(np.asarray(a) - np.asarray(b)))), one.params, two.params
    )
    out["params_max_abs"] = max(jax.tree_util.tree_leaves(diffs))

    def raw(x):
        return jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x

    leaves = zip(
        jax.tree_util.tree_leaves(one.env_state), jax.tree_util.tree_leaves(two.env_state), strict=True
    )
    out["env_states_equal"] = all(bool(np.array_equal(raw(a), raw(b))) for a, b in leaves)
    truth = two.env_state.truth
    out["env_spec"] = str(truth.sharding.spec)
    out["env_shard_rows"] = sorted(s.data.shape[0] for s in truth.addressable_shards)
    out["shard_devices"] = len({s.device for s in truth.addressable_shards})
    out["params_replicated"] = all(
        x.sharding.is_fully_replicated for x in jax.tree_util.tree_leaves(two.params)
    )

    # train.py --devices 2 on the same config: the same program, so the same parameters.
    with tempfile.TemporaryDirectory() as tmp:
        tiny = {**{k: getattr(cfg, k) for k in ("size", "num_envs", "total_steps", "maze_bank", "buffer_size",
                "learning_starts", "batch_size", "max_rounds")}, "features": [2, 4], "log_every": 2,
                "checkpoint_every": 4, "eval_every": 0}  # fmt: skip
        (Path(tmp) / "tiny.yaml").write_text(yaml.safe_dump(tiny))
        argv = ["--config", f"{tmp}/tiny.yaml", "--run-dir", f"{tmp}/run", "--devices", "2"]
        out["cli_rc"] = train_cli.main([*argv, "--eval-episodes", "0", "--no-progress"])
        rows = [json.loads(ln) for ln in (Path(tmp) / "run" / "metrics.jsonl").read_text().splitlines()]
        out["cli_iterations"] = [r["iteration"] for r in rows]
        _, cli_params, _ = checkpoint.load_model(Path(tmp) / "run" / "model")
        same = jax.tree_util.tree_map(lambda a, b: bool(np.array_equal(a, b)), cli_params, two.params)
        out["cli_params_equal"] = all(jax.tree_util.tree_leaves(same))

    params = EnvParams(max_rounds=400)
    for k in (2,):
        env = SwarmEnv(size=15, num_agents=k)
        a, _ = evaluation.timed_rollout(env, policies.greedy_policy, jax.random.key(5), 4, params)
        b, _ = evaluation.timed_rollout(env, policies.greedy_policy, jax.random.key(5), 4, params, mesh)
        out[f"eval_k{k}_equal"] = {m: bool(np.array_equal(a[m], b[m])) for m in a}
    states = sharding.shard_batch(jax.numpy.zeros((4, 3)), mesh)
    out["eval_shard_rows"] = sorted(s.data.shape[0] for s in states.addressable_shards)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
