"""Two forced CPU devices (a fresh process: XLA_FLAGS must be set before JAX starts): training and
evaluation on a 2-device mesh equal the 1-device results, and the env batch is really split."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytestmark = pytest.mark.slow  # whole programs, subprocesses or learning runs: `-m "not slow"` skips them

ROOT = Path(__file__).resolve().parent.parent
TWO = {
    **os.environ,
    "XLA_FLAGS": os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2",
}


@pytest.fixture(scope="module")
def report() -> dict:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "tests" / "two_devices.py")],
        cwd=ROOT, capture_output=True, text=True, timeout=600, env=TWO,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_training_on_two_devices_equals_one(report):
    assert report["devices"] == 2
    # Env-side numbers are exact; the loss and parameters differ only by float summation order.
    exact = {k: v for k, v in report["metrics_equal"].items() if k not in ("loss", "q")}
    assert all(exact.values()), exact
    assert report["env_states_equal"]
    assert report["loss_max_rel"] < 1e-5 and report["params_max_abs"] < 1e-6


def test_the_env_batch_is_split_and_parameters_replicated(report):
    assert report["env_spec"] == "P('env',)"
    assert report["env_shard_rows"] == [2, 2] and report["shard_devices"] == 2  # 4 envs, 2 per device
    assert report["params_replicated"]


def test_evaluation_on_two_devices_equals_one(report):
    assert all(report["eval_k2_equal"].values()), report["eval_k2_equal"]  # greedy-2 on 4 mazes
    assert report["eval_shard_rows"] == [2, 2]


def test_train_cli_on_two_devices(report, tmp_path):
    # In the 2-device process: train.py --devices 2 ran and ended with the sharded run's parameters.
    assert report["cli_rc"] == 0 and report["cli_iterations"] == [2, 4, 6, 8]
    assert report["cli_params_equal"]
    # An env count the devices cannot split: one line, exit 2, nothing written.
    tiny = tmp_path / "tiny.yaml"
    tiny.write_text(yaml.safe_dump({"size": 15, "num_envs": 3, "maze_bank": 4}))
    cmd = [
        sys.executable,
        "train.py",
        "--config",
        str(tiny),
        "--run-dir",
        str(tmp_path / "bad"),
        "--devices",
        "2",
    ]
    bad = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300, env=TWO)
    assert bad.returncode == 2 and bad.stderr.strip().count("\n") == 0, bad.stderr
    assert "num_envs (3) must be divisible by the number of devices (2)" in bad.stderr
    assert not (tmp_path / "bad").exists()
