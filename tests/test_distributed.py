"""Multi-process runs for real, on loopback: ``train.py --distributed`` in two processes (one CPU
device each, gloo collectives, JAX's own coordinator) equals one process with two forced
devices; a killed process stops its peer with one line, ``--resume`` in both continues to the
uninterrupted result; bad settings exit 2 with nothing written; ``eval.py --distributed``
splits the mazes and equals one process."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import chex
import pytest
import yaml
from tiny import TINY

from mars_jax.infra import cli, distributed
from mars_jax.infra.cli import UsageError
from mars_jax.learn import checkpoint

pytestmark = pytest.mark.slow  # whole programs, subprocesses or learning runs: `-m "not slow"` skips them

ROOT = Path(__file__).resolve().parent.parent
CONFIG = {**TINY, "total_steps": 4 * 24, "checkpoint_every": 4, "eval_every": 0}
VOLATILE = ("wall_s", "env_steps_per_s")
TIMEOUT = 45  # --distributed-timeout of the runs here: start-up wait and heartbeat (CI is loaded)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def env_of(port: int | None = None, pid: int | None = None, n: int = 2, devices: int = 1) -> dict:
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith(("JAX_COORDINATOR", "JAX_NUM_PROC", "JAX_PROCESS"))
    }
    env.pop(distributed.WORKER_ENV, None)
    flags = env.get("XLA_FLAGS", "").replace("--xla_force_host_platform_device_count=2", "")
    env["XLA_FLAGS"] = flags + (f" --xla_force_host_platform_device_count={devices}" if devices > 1 else "")
    env["JAX_PLATFORMS"] = "cpu"
    if port is not None:
        env.update(
            JAX_COORDINATOR_ADDRESS=f"127.0.0.1:{port}", JAX_NUM_PROCESSES=str(n), JAX_PROCESS_ID=str(pid)
        )
    return env


def train_cmd(config: Path, run_dir: Path, *extra) -> list[str]:
    return [
        sys.executable, str(ROOT / "train.py"), "--config", str(config), "--run-dir", str(run_dir),
        "--no-progress", "--eval-episodes", "0", *map(str, extra),
    ]  # fmt: skip


def start_pair(cmd: list[str], tag: str, tmp: Path) -> list[subprocess.Popen]:
    """Both processes of a 2-process run of ``cmd`` (with --distributed), stderr to files."""
    port = free_port()
    return [
        subprocess.Popen(
            [*cmd, "--distributed", "--distributed-timeout", str(TIMEOUT)],
            cwd=ROOT,
            env=env_of(port, i),
            stdout=subprocess.DEVNULL,
            stderr=open(tmp / f"{tag}{i}.err", "w"),  # noqa: SIM115
        )
        for i in range(2)
    ]


def wait_all(procs: list[subprocess.Popen], timeout: float = 600) -> list[int]:
    return [p.wait(timeout=timeout) for p in procs]


def rows_of(run_dir: Path) -> list[dict]:
    return [json.loads(ln) for ln in (run_dir / "metrics.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The tiny run in 2 processes (1 device each) and in 1 process with 2 forced devices,
    started together: (two-process run dir, one-process run dir, tmp)."""
    tmp = tmp_path_factory.mktemp("distributed")
    config = tmp / "tiny.yaml"
    config.write_text(yaml.safe_dump(CONFIG))
    pair = start_pair(train_cmd(config, tmp / "two"), "two", tmp)
    one = subprocess.Popen(
        train_cmd(config, tmp / "one", "--devices", "2"),
        cwd=ROOT,
        env=env_of(devices=2),
        stdout=subprocess.DEVNULL,
        stderr=open(tmp / "one.err", "w"),  # noqa: SIM115
    )
    codes = wait_all([*pair, one])
    assert codes == [0, 0, 0], [(tmp / f).read_text()[-2000:] for f in ("two0.err", "two1.err", "one.err")]
    return tmp / "two", tmp / "one", tmp


def test_two_processes_equal_one_process_with_two_devices(runs):
    two, one, _ = runs
    a, b = rows_of(two), rows_of(one)
    assert [r["iteration"] for r in a] == list(range(2, 25, 2))  # process 0's rows, once
    for x, y in zip(a, b, strict=True):
        for k in x:
            if k in VOLATILE or k == "loss" or k == "q" or k == "demo_loss":
                continue
            assert x[k] == y[k] or (x[k] != x[k] and y[k] != y[k]), k  # the same env draws
        if y["loss"] == y["loss"]:
            assert abs(x["loss"] - y["loss"]) <= 1e-3 * abs(y["loss"]), (x["loss"], y["loss"])
    assert a[-1]["grad_steps"] > 0 and a[-1]["loss"] == a[-1]["loss"]
    p2, p1 = checkpoint.load_model(two / "model")[1], checkpoint.load_model(one / "model")[1]
    chex.assert_trees_all_close(p2, p1, rtol=1e-5, atol=1e-6)
    assert (two / "learning_curve.png").is_file() and (two / "config.yaml").is_file()


def test_a_killed_process_stops_its_peer_and_resume_continues(runs):
    two, _, tmp = runs
    run_dir = tmp / "killed"
    cmd = train_cmd(tmp / "tiny.yaml", run_dir)
    pair = start_pair(cmd, "kill", tmp)
    deadline = time.time() + 300
    while time.time() < deadline and not checkpoint.saved_steps(run_dir / "checkpoints"):
        assert all(p.poll() is None for p in pair), (tmp / "kill0.err").read_text()[-2000:]
        time.sleep(0.05)
    pair[1].send_signal(signal.SIGKILL)  # process 1's supervisor; its worker dies with it
    start = time.time()
    code = pair[0].wait(timeout=TIMEOUT + 60)
    took = time.time() - start
    pair[1].wait(timeout=30)
    if code == 0:
        pytest.skip("the run finished before the kill")
    err = (tmp / "kill0.err").read_text().strip().splitlines()
    assert code == distributed.EXIT_PEER_LOST, err[-20:]
    assert err[-1].startswith("train.py: error: process 0 of 2 lost the run"), err[-20:]
    assert all(not ln.startswith(("F1", "E1", "*** ", "    @")) for ln in err), err[-20:]  # no C++ log
    assert took < TIMEOUT + 30
    saved = checkpoint.saved_steps(run_dir / "checkpoints")
    assert saved and max(saved) < 24
    assert wait_all(start_pair([*cmd, "--resume"], "resume", tmp)) == [0, 0]
    assert [r["iteration"] for r in rows_of(run_dir)] == list(range(2, 25, 2))  # no gap, no repeat
    for x, y in zip(rows_of(run_dir), rows_of(two), strict=True):
        assert {k: v for k, v in x.items() if k not in VOLATILE} == pytest.approx(
            {k: v for k, v in y.items() if k not in VOLATILE}, nan_ok=True
        )
    chex.assert_trees_all_close(
        checkpoint.load_model(run_dir / "model")[1], checkpoint.load_model(two / "model")[1], rtol=1e-6
    )


def test_bad_settings_exit_2_with_nothing_written(tmp_path):
    config = tmp_path / "tiny.yaml"
    config.write_text(yaml.safe_dump(CONFIG))
    run_dir = tmp_path / "run"
    cmd = [*train_cmd(config, run_dir), "--distributed", "--distributed-timeout", "3"]
    port = free_port()
    out_of_range = subprocess.run(
        cmd, cwd=ROOT, env=env_of(port, 2), capture_output=True, text=True, timeout=60
    )
    assert out_of_range.returncode == cli.EXIT_USAGE
    assert out_of_range.stderr.strip() == (
        "train.py: error: --distributed: process id 2 is out of range for 2 processes "
        "(0 to 1; JAX_* variables)"
    )
    start = time.time()  # process 1 of 2 and nobody at the coordinator's port
    lonely = subprocess.run(cmd, cwd=ROOT, env=env_of(port, 1), capture_output=True, text=True, timeout=120)
    assert lonely.returncode == cli.EXIT_USAGE, lonely.stderr[-2000:]
    lines = lonely.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f"train.py: error: --distributed: process 1 of 2 could not join the coordinator at 127.0.0.1:{port}"
    ), lines[-20:]
    assert time.time() - start < 60
    assert not run_dir.exists()
    ev = subprocess.run(
        [sys.executable, str(ROOT / "eval.py"), "--distributed", "--out", str(tmp_path / "ev")],
        cwd=ROOT,
        env={**env_of(port, 0), "JAX_NUM_PROCESSES": "zero"},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert ev.returncode == cli.EXIT_USAGE
    assert (
        ev.stderr.strip() == "eval.py: error: --distributed: JAX_NUM_PROCESSES must be an integer, got 'zero'"
    )
    assert not (tmp_path / "ev").exists()


def test_cluster_from_env_reads_jax_variables_and_slurm():
    c = distributed.cluster_from_env(
        {"JAX_COORDINATOR_ADDRESS": "10.0.0.1:1234", "JAX_NUM_PROCESSES": "4", "JAX_PROCESS_ID": "3"}
    )
    assert (c.coordinator, c.num_processes, c.process_id) == ("10.0.0.1:1234", 4, 3)
    s = distributed.cluster_from_env({"SLURM_NTASKS": "8", "SLURM_PROCID": "5", "SLURM_JOB_ID": "1"})
    assert (s.coordinator, s.num_processes, s.process_id, s.source) == (None, 8, 5, "SLURM")
    bad = [
        ({}, "needs JAX_COORDINATOR_ADDRESS"),
        ({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "2"}, "JAX_PROCESS_ID not set"),
        ({"JAX_COORDINATOR_ADDRESS": "nohost", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "0"}, "host:port"),
        ({"JAX_COORDINATOR_ADDRESS": "h:1", "JAX_NUM_PROCESSES": "0", "JAX_PROCESS_ID": "0"}, "at least 1"),
        ({"SLURM_NTASKS": "2", "SLURM_PROCID": "-1"}, "process id -1 is out of range"),
    ]
    for environ, message in bad:
        with pytest.raises(UsageError, match=message):
            distributed.cluster_from_env(environ)


def test_importing_mars_jax_does_not_start_the_jax_backend():
    """jax.distributed.initialize must come before the backend starts: importing train.py,
    eval.py and every module of mars_jax (but the JaxMARL adapter, whose jaxmarl import starts
    it), and checking a config as train.py does before it joins, must not start it."""
    code = """
import importlib, pkgutil, sys
sys.path.insert(0, ".")
from jax._src import xla_bridge
import mars_jax
for m in pkgutil.iter_modules(mars_jax.__path__):
    if m.name != "jaxmarl_adapter":
        importlib.import_module("mars_jax." + m.name)
        assert not xla_bridge.backends_are_initialized(), m.name
import eval, train
args = train.build_parser().parse_args(["--size", "15", "--num-envs", "4", "--run-dir", "/nonexistent/x"])
cfg, run_dir = train.resolve_config(args)
train.check_run_dir(cfg, run_dir, args)
assert not xla_bridge.backends_are_initialized(), "train.py's checks"
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env_of(), capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-3000:]


def test_eval_in_two_processes_equals_one(tmp_path):
    """eval.py --distributed: each process plays half of the mazes, process 0 writes; the
    per-system results equal one process's."""
    args = [
        "--sizes", "15", "--episodes", "4", "--agents", "2", "--k-sweep", "", "--no-baselines",
        "--no-progress", "--systems", "MARS-k",  # and greedy-1: a rule and a network, 1 and 2 agents
    ]  # fmt: skip
    port = free_port()
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                str(ROOT / "eval.py"),
                *args,
                "--out",
                str(tmp_path / "two"),
                "--distributed",
                "--distributed-timeout",
                str(TIMEOUT),
            ],
            cwd=ROOT,
            env=env_of(port, i),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )  # fmt: skip
        for i in range(2)
    ]
    one = subprocess.run(
        [sys.executable, str(ROOT / "eval.py"), *args, "--out", str(tmp_path / "one")],
        cwd=ROOT,
        env=env_of(),
        capture_output=True,
        timeout=900,
    )
    errs = [p.communicate(timeout=900)[1].decode()[-2000:] for p in procs]
    assert [p.returncode for p in procs] == [0, 0] and one.returncode == 0, errs
    a = json.loads((tmp_path / "two" / "results.json").read_text())
    b = json.loads((tmp_path / "one" / "results.json").read_text())
    assert "in 2 processes" in a["device"]
    assert a["results"]["15"].keys() == b["results"]["15"].keys() == {"greedy-1", "MARS-k"}
    for name, res in b["results"]["15"].items():
        for metric, s in res["metrics"].items():
            if not metric.startswith("time"):
                assert a["results"]["15"][name]["metrics"][metric] == s, (name, metric)
