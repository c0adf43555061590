"""Nothing lost: SIGKILL at a random moment then --resume gives the uninterrupted run's
parameters; an unfinished save is ignored; NaN stops the run; same seed, same metrics."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import chex
import jax
import numpy as np
import pytest
import yaml
from tiny import TINY as TINY_BASE

import train as train_cli
from mars_jax.infra import cli
from mars_jax.learn import checkpoint

pytestmark = pytest.mark.slow  # whole programs, subprocesses or learning runs: `-m "not slow"` skips them

ROOT = Path(__file__).resolve().parent.parent

TINY = {**TINY_BASE, "total_steps": 4 * 30, "eval_every": 0}
VOLATILE = ("wall_s", "env_steps_per_s")  # the only metrics allowed to differ run to run


def write_config(path: Path, **overrides) -> Path:
    path.write_text(yaml.safe_dump({**TINY, **overrides}))
    return path


def rows_of(run_dir: Path) -> list[dict]:
    return [json.loads(ln) for ln in (run_dir / "metrics.jsonl").read_text().splitlines()]


def run(*argv) -> int:
    return train_cli.main([str(a) for a in argv] + ["--eval-episodes", "0", "--no-progress"])


@pytest.fixture(scope="module")
def straight(tmp_path_factory) -> Path:
    """The uninterrupted tiny run."""
    tmp = tmp_path_factory.mktemp("straight")
    run_dir = tmp / "run"
    assert run("--config", write_config(tmp / "tiny.yaml"), "--run-dir", run_dir) == 0
    return run_dir


def test_same_seed_same_metrics(straight, tmp_path):
    again = tmp_path / "again"
    assert run("--config", write_config(tmp_path / "tiny.yaml"), "--run-dir", again) == 0
    a, b = rows_of(straight), rows_of(again)
    assert len(a) == len(b) == 15
    for x, y in zip(a, b, strict=True):
        for k in x:
            if k not in VOLATILE:
                assert x[k] == y[k] or (x[k] != x[k] and y[k] != y[k]), k  # equal, or both NaN
    chex.assert_trees_all_equal(
        checkpoint.load_model(straight / "model")[1], checkpoint.load_model(again / "model")[1]
    )


def test_sigkill_then_resume_equals_the_uninterrupted_run(straight, tmp_path):
    run_dir = tmp_path / "run"
    config = write_config(tmp_path / "tiny.yaml")
    cmd = [sys.executable, str(ROOT / "train.py"), "--config", str(config), "--run-dir", str(run_dir)]
    proc = subprocess.Popen(
        [*cmd, "--no-progress", "--eval-episodes", "0"],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.time() + 300
    while (
        time.time() < deadline and not checkpoint.saved_steps(run_dir / "checkpoints") and proc.poll() is None
    ):
        time.sleep(0.1)
    assert proc.poll() is None, proc.stderr.read().decode()
    time.sleep(random.Random(os.getpid()).uniform(0.0, 1.0))  # a random moment, maybe mid-save
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    if proc.returncode == 0:
        pytest.skip("the run finished before the kill")
    saved = checkpoint.manager(run_dir / "checkpoints").latest_step()
    assert saved is not None and saved < 30
    assert run("--run-dir", run_dir, "--resume") == 0
    assert [r["iteration"] for r in rows_of(run_dir)] == list(range(2, 31, 2))  # no gap, no repeat
    chex.assert_trees_all_equal(
        checkpoint.load_model(run_dir / "model")[1], checkpoint.load_model(straight / "model")[1]
    )
    # The metrics after the resume are those of the uninterrupted run too.
    for x, y in zip(rows_of(run_dir), rows_of(straight), strict=True):
        assert {k: v for k, v in x.items() if k not in VOLATILE} == pytest.approx(
            {k: v for k, v in y.items() if k not in VOLATILE}, nan_ok=True
        )


def test_an_unfinished_save_is_ignored(straight, tmp_path):
    import shutil

    run_dir = tmp_path / "run"
    shutil.copytree(straight, run_dir)
    ckpt = run_dir / "checkpoints"
    latest = checkpoint.manager(ckpt).latest_step()
    # What a kill in the middle of saving step latest + 2 leaves behind: a temporary directory.
    partial = ckpt / f"{latest + 2}.orbax-checkpoint-tmp-1765600000"
    (partial / "default").mkdir(parents=True)
    (partial / "default" / "junk").write_bytes(b"\x00" * 100)
    assert checkpoint.manager(ckpt).latest_step() == latest
    template = checkpoint.restore_run(checkpoint.manager(ckpt), _template(run_dir))
    assert int(template.iteration) == latest


def _template(run_dir: Path):
    from mars_jax.learn import config as config_lib
    from mars_jax.learn import dqn

    cfg = config_lib.build(config_lib.load_yaml(run_dir / "config.yaml"))
    return dqn.jitted_init(cfg)(jax.random.key(cfg.seed))


def test_nan_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path, capsys):
    run_dir = tmp_path / "run"
    # An absurd learning rate: the parameters overflow within a few gradient steps.
    config = write_config(tmp_path / "nan.yaml", learning_rate=1e30, learning_starts=16, total_steps=4 * 40)
    assert run("--config", config, "--run-dir", run_dir) == cli.EXIT_DIVERGED
    err = capsys.readouterr().err.strip()
    assert err.startswith("train.py: error: ") and "NaN or infinite at iteration" in err and "\n" not in err
    mngr = checkpoint.manager(run_dir / "checkpoints")
    last = mngr.latest_step()
    assert last is not None and last < 40
    state = checkpoint.restore_run(mngr, _template(run_dir))
    assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree_util.tree_leaves(state.params))
    bad = int(err.split("at iteration ")[1].split(";")[0])
    assert last < bad  # nothing at or after the bad iteration was saved
