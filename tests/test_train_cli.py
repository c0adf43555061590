"""train.py end to end on tiny runs: outputs, resume, Ctrl-C, checkpoints and bad input."""

from __future__ import annotations

import json
import os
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
from tiny import TINY

import train as train_cli
from mars_jax.infra import cli
from mars_jax.learn import checkpoint, dqn, networks

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def tiny_config(tmp_path) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(TINY))
    return path


def run_main(*argv) -> int:
    return train_cli.main([str(a) for a in argv])


@pytest.mark.slow
def test_run_writes_everything_and_resume_continues(tiny_config, tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert run_main("--config", tiny_config, "--run-dir", run_dir, "--eval-episodes", 2, "--no-progress") == 0
    for name in ("config.yaml", "metrics.csv", "metrics.jsonl", "learning_curve.png", "eval.json", "tb"):
        assert (run_dir / name).exists(), name
    rows = [json.loads(ln) for ln in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [2, 4, 6]
    assert checkpoint.manager(run_dir / "checkpoints").latest_step() == 6
    cfg, params, meta = checkpoint.load_model(run_dir / "model")
    assert cfg.size == 15 and meta["env_steps"] == 24 and meta["command"].startswith("python train.py")

    # --resume with a longer run continues at iteration 6 and ends at 10.
    capsys.readouterr()
    argv = ["--run-dir", run_dir, "--resume", "--total-steps", 40, "--eval-episodes", 0, "--no-progress"]
    assert run_main(*argv) == 0
    out = capsys.readouterr().out
    assert "resuming" in out and "from iteration 6" in out
    rows = [json.loads(ln) for ln in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [2, 4, 6, 8, 10]
    assert checkpoint.manager(run_dir / "checkpoints").latest_step() == 10
    resumed = checkpoint.load_model(run_dir / "model")[1]

    # The same run without the interruption ends with the same parameters.
    straight = tmp_path / "straight"
    argv = ["--config", tiny_config, "--run-dir", straight, "--total-steps", 40, "--eval-episodes", 0]
    assert run_main(*argv) == 0
    chex.assert_trees_all_equal(checkpoint.load_model(straight / "model")[1], resumed)


@pytest.mark.slow
def test_checkpoint_round_trip_is_exact(tmp_path):
    cfg = dqn.DQNConfig(**{**TINY, "features": tuple(TINY["features"])})
    run = dqn.jitted_run(cfg, 2)  # shared with the train.py runs above (same traced config)
    state, _ = run(dqn.jitted_init(cfg)(jax.random.key(3)))
    mngr = checkpoint.manager(tmp_path / "ckpt")
    assert checkpoint.save_run(mngr, state) == 2
    fresh = dqn.jitted_init(cfg)(jax.random.key(99))
    restored = checkpoint.restore_run(mngr, fresh)
    same = jax.tree_util.tree_map(
        lambda a, b: (
            bool(np.array_equal(jax.random.key_data(a), jax.random.key_data(b)))
            if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key)
            else bool(np.array_equal(a, b))
        ),
        state,
        restored,
    )
    assert all(jax.tree_util.tree_leaves(same))
    # The restored state keeps training exactly like the original (run donates its input).
    chex.assert_trees_all_equal(run(state)[0].params, run(restored)[0].params)


def test_model_export_and_load_errors(tmp_path):
    cfg = dqn.DQNConfig(**{**TINY, "features": tuple(TINY["features"])})
    params = networks.init_params(cfg, jax.random.key(0))
    path = checkpoint.export_model(tmp_path / "model", cfg, params, {"note": "x"})
    cfg2, params2, meta = checkpoint.load_model(path)
    assert cfg2 == cfg and meta["note"] == "x"
    chex.assert_trees_all_equal(params2, params)
    with pytest.raises(checkpoint.CheckpointError, match="not found"):
        checkpoint.load_model(tmp_path / "nope")
    (path / "model.json").write_text("{not json")
    with pytest.raises(checkpoint.CheckpointError, match="corrupt"):
        checkpoint.load_model(path)


def _bad(tmp_path, tiny_config):
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "keep.txt").write_text("precious")
    malformed = tmp_path / "bad.yaml"
    malformed.write_text("size: [15\nnum_envs: 4\n")
    unknown = tmp_path / "unknown.yaml"
    unknown.write_text("lerning_rate: 0.1\n")
    return existing, malformed, unknown


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("unknown_override", "unknown config key 'lerning_rate' in the overrides (did you mean"),
        ("unknown_yaml_key", "did you mean 'learning_rate'?"),
        ("small_size", "size must be an integer >= 15"),
        ("bad_num_envs", "argument --num-envs: invalid int value: 'abc'"),
        ("zero_num_envs", "num_envs must be a positive integer"),
        ("bad_override_type", "gamma must be a number"),
        ("override_form", "is not of the form key=value"),
        ("malformed_yaml", "malformed YAML"),
        ("missing_config", "config file not found"),
        ("existing_run_dir", "exists; pass --resume"),
        ("resume_nothing", "no run to continue"),
        ("too_many_devices", "--devices: devices must be between 1 and"),
        ("corrupt_checkpoint", "is unreadable"),
        ("swarm_of_one", "sharing 'intents' is a swarm's: num_agents must be at least 2, got 1"),
        (
            "unknown_world",
            "world must be one of maze, rooms, caves, bank, got 'room' (did you mean 'rooms'?)",
        ),
        ("bank_without_maps", "world 'bank' explores the user's maps: set maps"),
        ("missing_map", "gone.yaml: no such file or folder"),
    ],
)
def test_bad_input_one_line_exit_2(case, message, tmp_path, tiny_config, capsys):
    existing, malformed, unknown = _bad(tmp_path, tiny_config)
    run = ["--config", tiny_config, "--run-dir", tmp_path / "new"]
    argv = {
        "unknown_override": [*run, "lerning_rate=0.1"],
        "unknown_yaml_key": ["--config", unknown, "--run-dir", tmp_path / "new"],
        "small_size": [*run, "--size", 10],
        "bad_num_envs": [*run, "--num-envs", "abc"],
        "zero_num_envs": [*run, "--num-envs", 0],
        "bad_override_type": [*run, "gamma=high"],
        "override_form": [*run, "gamma"],
        "malformed_yaml": ["--config", malformed, "--run-dir", tmp_path / "new"],
        "missing_config": ["--config", tmp_path / "missing.yaml", "--run-dir", tmp_path / "new"],
        "existing_run_dir": ["--config", tiny_config, "--run-dir", existing],
        "resume_nothing": ["--config", tiny_config, "--run-dir", tmp_path / "empty", "--resume"],
        "too_many_devices": [*run, "--devices", 64],
        "corrupt_checkpoint": ["--run-dir", _corrupt_run(tmp_path, tiny_config), "--resume"],
        "unknown_world": [*run, "world=room"],
        "bank_without_maps": [*run, "world=bank"],
        "missing_map": [*run, "world=bank", f"maps={tmp_path / 'gone.yaml'}"],
        "swarm_of_one": [
            "--config",
            ROOT / "configs" / "swarm.yaml",
            "--run-dir",
            tmp_path / "new",
            "num_agents=1",
        ],
    }[case]
    before = _snapshot(tmp_path / "corrupt")
    capsys.readouterr()
    assert run_main(*argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("train.py: error: ") and message in err, err
    assert not (tmp_path / "new").exists()
    assert (existing / "keep.txt").read_text() == "precious" and sorted(os.listdir(existing)) == ["keep.txt"]
    assert _snapshot(tmp_path / "corrupt") == before


def _corrupt_run(tmp_path: Path, tiny_config: Path) -> Path:
    """A run directory whose only checkpoint is damaged."""
    run_dir = tmp_path / "corrupt"
    (run_dir / "checkpoints" / "4" / "default").mkdir(parents=True)
    (run_dir / "checkpoints" / "4" / "default" / "junk").write_bytes(b"\x00garbage")
    (run_dir / "config.yaml").write_text(tiny_config.read_text())
    (run_dir / "metrics.jsonl").write_text('{"iteration": 2}\n')
    return run_dir


def _snapshot(directory: Path) -> dict:
    if not directory.exists():
        return {}
    return {
        str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()
    }


@pytest.mark.slow
def test_ctrl_c_saves_and_resume_finishes(tmp_path, tiny_config, capsys):
    run_dir = tmp_path / "run"
    cfg = yaml.safe_load(tiny_config.read_text())
    cfg.update(total_steps=4 * 4000, log_every=2, checkpoint_every=10_000)
    long_config = tmp_path / "long.yaml"
    long_config.write_text(yaml.safe_dump(cfg))
    cmd = [sys.executable, str(ROOT / "train.py"), "--config", str(long_config), "--run-dir", str(run_dir)]
    pipe = subprocess.PIPE
    proc = subprocess.Popen([*cmd, "--no-progress"], cwd=ROOT, stdout=pipe, stderr=pipe, text=True)
    metrics = run_dir / "metrics.jsonl"
    deadline = time.time() + 300
    while time.time() < deadline and not (metrics.is_file() and metrics.read_text().count("\n") >= 1):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == cli.EXIT_INTERRUPTED, err
    assert "checkpoint saved" in out and "--resume" in out
    assert err.count(train_cli.Interrupt.MESSAGE) == 1, err  # said once, when it came
    saved = checkpoint.manager(run_dir / "checkpoints").latest_step()
    assert saved is not None and saved >= 2
    rows = [json.loads(ln) for ln in metrics.read_text().splitlines()]
    assert rows[-1]["iteration"] == saved  # nothing after the checkpoint is lost or orphaned
    # Resume in this process (a shorter total so the test ends quickly; the compiled functions
    # are shared with the other tiny runs here).
    argv = [
        "--run-dir",
        run_dir,
        "--resume",
        "--total-steps",
        4 * (saved + 4),
        "--eval-episodes",
        0,
        "--no-progress",
    ]
    assert run_main(*argv) == 0
    assert f"from iteration {saved}" in capsys.readouterr().out
    assert checkpoint.manager(run_dir / "checkpoints").latest_step() == saved + 4


@pytest.mark.slow
def test_model_selection_keeps_the_best_validated_parameters(tiny_config, tmp_path):
    run_dir = tmp_path / "run"
    argv = ["--config", tiny_config, "--run-dir", run_dir, "--eval-episodes", 0]
    argv += ["eval_every=2", "eval_episodes=2"]
    assert run_main(*argv) == 0
    rows = [json.loads(ln) for ln in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert all("val_ratio" in r and "val_infeasible" in r for r in rows)  # every 2 iterations
    best = json.loads((run_dir / "best.json").read_text())
    scores = [r["val_ratio"] - (0.0 if r["val_infeasible"] < 0.05 else 10.0) for r in rows]
    assert best["iteration"] == rows[int(np.argmax(scores))]["iteration"]
    meta = json.loads((run_dir / "model" / "model.json").read_text())
    assert meta["iteration"] == best["iteration"] and meta["validation"]["val_ratio"] == best["val_ratio"]
    assert meta["run"]["iteration"] == 6  # the whole run's cost is recorded beside the selection


def _assert_forward_pass(cfg, params) -> None:
    """A shipped model's network gives 25 finite Q-values on its env's observations."""
    from mars_jax.envs.exploration import ExplorationEnv

    space = ExplorationEnv(cfg.env_config()).observation_space()
    q = networks.from_config(cfg).apply(params, np.zeros((2, *space.shape), space.dtype))
    assert q.shape == (2, 25) and np.isfinite(np.asarray(q)).all()


def test_shipped_configs_and_model_load():
    from mars_jax.learn import config as config_lib

    default = config_lib.build(config_lib.load_yaml(ROOT / "configs" / "default.yaml"))
    paper = config_lib.build(config_lib.load_yaml(ROOT / "configs" / "paper.yaml"))
    assert default.num_envs == 512 and default.size == 50
    table_i = (paper.size, paper.learning_rate, paper.gamma, paper.tau, paper.env_steps_per_iter)
    assert table_i == (200, 1e-4, 1.0, 1.0, 5)
    assert paper.features == (64, 64) and paper.strides == (1, 2)
    cfg, params, meta = checkpoint.load_model(ROOT / "checkpoints" / "default")
    # The README's first command (display-only flags aside) on configs/default.yaml as it is now.
    display_only = {"--no-progress"}
    assert [
        w for w in meta["command"].split() if w not in display_only
    ] == "python train.py --num-envs 512".split()
    assert cfg == default
    _assert_forward_pass(cfg, params)


def test_shipped_map_model_is_map_yaml_as_it_stands():
    """checkpoints/map/: ``train.py --config configs/map.yaml`` (where it was written, and how it
    was shown, aside), a wavefront network that sees the map window only."""
    from mars_jax.learn import config as config_lib

    cfg, params, meta = checkpoint.load_model(ROOT / "checkpoints" / "map")
    words = meta["command"].split()
    for flag in ("--run-dir", "--seed"):  # the seed is the config's own (0)
        i = words.index(flag)
        del words[i : i + 2]
    assert [w for w in words if w not in {"--no-progress", "--overwrite"}] == (
        "python train.py --config configs/map.yaml".split()
    )
    assert cfg == config_lib.build(config_lib.load_yaml(ROOT / "configs" / "map.yaml"))
    assert (cfg.observation, cfg.q_network, cfg.seed) == ("map", "wavefront", 0)
    assert meta["run"]["wall_s"] < 3600  # the budget: within 60 minutes on 2 cores
    _assert_forward_pass(cfg, params)


@pytest.mark.slow
def test_ctrl_c_is_announced_from_its_own_thread():
    """The first SIGINT sets ``requested`` and prints the message from the wakeup-socket thread
    (so it comes while the main thread sits in XLA too); the second raises KeyboardInterrupt;
    the old handler is back afterwards. (By hand, during the default run's first chunk: the
    message 0.0 s after the signal, the chunk's end 143 s later.)"""
    import io

    stream = io.StringIO()
    before = signal.getsignal(signal.SIGINT)
    with train_cli.Interrupt(stream) as interrupt:
        os.kill(os.getpid(), signal.SIGINT)
        deadline = time.time() + 10
        while train_cli.Interrupt.MESSAGE not in stream.getvalue() and time.time() < deadline:
            time.sleep(0.01)
        assert interrupt.requested
        assert stream.getvalue().count(train_cli.Interrupt.MESSAGE) == 1
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1)
    assert signal.getsignal(signal.SIGINT) is before


def test_ctrl_c_before_the_loop_is_one_line(monkeypatch, capsys, tiny_config, tmp_path):
    """A Ctrl-C while the run is being set up (or a second one in the loop) ends with exit code
    130 and one line, no traceback."""

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_cli, "restore_or_start", interrupted)
    assert run_main("--config", tiny_config, "--run-dir", tmp_path / "run") == cli.EXIT_INTERRUPTED
    err = capsys.readouterr().err
    assert "stopped by Ctrl-C" in err and "Traceback" not in err


@pytest.mark.slow
def test_train_in_another_world(tiny_config, tmp_path):
    """``train.py world=rooms room_depth=2`` trains on floor plans: the run's config and the
    saved model's say so (the model's env draws floor plans; the user's maps, world=bank, take
    the same path with their maps as the bank: tests/test_worlds.py)."""
    run_dir = tmp_path / "rooms"
    argv = [
        "--config",
        tiny_config,
        "--run-dir",
        run_dir,
        "--eval-episodes",
        0,
        "world=rooms",
        "room_depth=2",
    ]
    assert run_main(*argv) == 0
    cfg, _, meta = checkpoint.load_model(run_dir / "model")
    assert yaml.safe_load((run_dir / "config.yaml").read_text())["world"] == "rooms"
    assert (cfg.world, cfg.room_depth) == ("rooms", 2) and meta["env_steps"] == 24
    env = dqn.make_env(cfg)
    assert env.cfg.world == "rooms" and not env.cfg.lattice_maze
