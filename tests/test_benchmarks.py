"""The benchmark scripts run end to end on tiny inputs (speed is never asserted here)."""

import json
from pathlib import Path

import pytest
from cli_checks import refuses

from benchmarks import world

pytestmark = pytest.mark.slow  # whole programs, subprocesses or learning runs: `-m "not slow"` skips them


def test_world_benchmark_writes_json(tmp_path):
    out = tmp_path / "world.json"
    assert (
        world.main(["--sizes", "15", "--num", "4", "--plain", "2", "--repeats", "1", "--out", str(out)]) == 0
    )
    payload = json.loads(out.read_text())
    items = {r["item"] for r in payload["rows"]}
    assert {"maze generation", "lidar scan (patch)", "bfs nearest frontier, lattice"} <= items
    assert all(r["jax_us"] > 0 and r["plain_us"] > 0 for r in payload["rows"])
    assert payload["machine"]["cores"] >= 1


def test_world_benchmark_rejects_bad_sizes(tmp_path, capsys):
    out = tmp_path / "world.json"
    assert world.main(["--sizes", "3", "--out", str(out)]) == 2
    assert "size" in capsys.readouterr().err
    assert not out.exists()


def test_env_throughput_benchmark_writes_json(tmp_path):
    from benchmarks import env_throughput

    out = tmp_path / "env.json"
    argv = ["--sizes", "15", "--num-envs", "2", "--agents", "1", "--rounds", "2", "--repeats", "1"]
    argv += ["--reference-mazes", "1", "--out", str(out)]
    # --baseline: another revision's rounds on the same mazes, timed in alternation with this tree's
    assert env_throughput.main([*argv, "--baseline", "HEAD"]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert len(rows) == 1 and rows[0]["jax_dps"] > 0 and rows[0]["reference_dps"] > 0
    assert rows[0]["baseline"] == "HEAD" and rows[0]["baseline_dps"] > 0 and rows[0]["vs_baseline"] > 0
    # --worlds: each world family's rate beside the maze's, and beside the revision's
    worlds = ["--sizes", "31", "--num-envs", "2", "--agents", "1", "--rounds", "2", "--repeats", "1"]
    worlds += ["--reference-mazes", "1", "--worlds", "maze,caves", "--baseline", "HEAD"]
    worlds += ["--profile", "--profile-size", "31", "--profile-envs", "2"]  # the parts, per world
    assert env_throughput.main([*worlds, "--out", str(out)]) == 0
    payload = json.loads(out.read_text())
    rows = payload["rows"]
    assert [r["world"] for r in rows] == ["maze", "caves"] and rows[1]["vs_maze"] > 0
    # per cell made known: the per-decision ratio scaled by the cells each decision explored
    per_cell = rows[1]["vs_maze"] * rows[1]["cells_per_decision"] / rows[0]["cells_per_decision"]
    assert rows[0]["cells_per_decision"] > 0 and rows[1]["vs_maze_per_cell"] == pytest.approx(per_cell)
    assert rows[1]["baseline_dps"] > 0 and rows[1]["vs_baseline"] > 0
    parts = {(r["world"], r["part"]): r for r in payload["profile"]}
    assert parts[("caves", "whole round (greedy-1)")]["ms"] > 0
    assert parts[("maze", "walk + scans (greedy local move)")]["ms"] > 0
    assert env_throughput.main(["--sizes", "abc", "--out", str(tmp_path / "x.json")]) == 2
    assert env_throughput.main(["--worlds", "bank", "--out", str(tmp_path / "x.json")]) == 2
    bad = env_throughput.main(["--baseline", "no-such-revision", "--out", str(tmp_path / "y.json")])
    assert bad == 2 and not (tmp_path / "y.json").exists()


def test_train_throughput_benchmark_writes_json(tmp_path, capsys):
    import yaml

    from benchmarks import train_throughput

    config = tmp_path / "tiny.yaml"
    tiny = dict(size=15, num_envs=4, maze_bank=4, buffer_size=64, batch_size=8, features=[2, 4])
    config.write_text(yaml.safe_dump(tiny))
    out = tmp_path / "train.json"
    argv = ["--config", str(config), "--num-envs", "4", "--repeats", "2", "--skip-network", "--out", str(out)]
    # --baseline: the whole iteration of another revision's trainer, timed beside this tree's
    assert train_throughput.main([*argv, "--baseline", "HEAD"]) == 0
    payload = json.loads(out.read_text())
    (row,) = payload["trainer"]
    assert row["num_envs"] == 4 and row["env_steps_per_s"] > 0 and row["grad_steps_per_s"] > 0
    assert row["config_iteration_ms"] > row["collect_ms"] > 0 and row["grad_steps_per_iter"] == 2
    assert row["baseline_config_iteration_ms"] > row["baseline_collect_ms"] > 0
    assert row["iteration_vs_baseline"] > 0 and row["collect_vs_baseline"] > 0
    assert payload["matmul_gflops"] > 0
    assert train_throughput.main(["--num-envs", "0", "--out", str(tmp_path / "x.json")]) == 2
    assert "--num-envs" in capsys.readouterr().err and not (tmp_path / "x.json").exists()
    bad = train_throughput.main(["--baseline", "no-such-revision", "--out", str(tmp_path / "y.json")])
    assert bad == 2 and "--baseline" in capsys.readouterr().err and not (tmp_path / "y.json").exists()


def test_sharding_benchmark_writes_json(tmp_path, capsys):
    # In this process JAX has one device: the 1-device row (the 2-device path is tests/test_sharding.py).
    from benchmarks import sharding as sharding_bench

    out = tmp_path / "sharding.json"
    argv = ["--devices", "1", "--num-envs", "4", "--size", "15", "--steps", "1", "--repeats", "1"]
    assert sharding_bench.main([*argv, "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["devices"] for r in rows] == [1] and rows[0]["train_env_steps_per_s"] > 0
    assert rows[0]["greedy5_decisions_per_s"] > 0 and rows[0]["speedup_vs_first"] == 1.0
    assert sharding_bench.main(["--devices", "1,64", "--out", str(tmp_path / "x.json")]) == 2
    assert "JAX sees" in capsys.readouterr().err and not (tmp_path / "x.json").exists()


def test_memory_benchmark_writes_json(tmp_path, capsys):
    from benchmarks import memory

    out = tmp_path / "memory.json"
    assert memory.main(["--cases", "train:4:15,eval:4:15", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["case"] for r in rows] == ["train", "eval (MARS-5)"]
    # The state's size is exact arithmetic: at 15x15 one env holds truth, swarm map, agent map and
    # scanned mask (4 x 225 bytes), the next decision's local plan (its 63x63 int16 distance
    # field and 25 clusters' goals) plus small counters.
    plan = 63 * 63 * 2 + 25 * (2 * 4 + 4 + 2)
    assert 4 * 225 + plan <= rows[0]["env_state_kb_per_env"] * 1024 < 4 * 225 + plan + 512
    assert all(r["peak_mb"] >= r["arguments_mb"] > 0 for r in rows)
    assert memory.main(["--cases", "train:4:3", "--out", str(tmp_path / "x.json")]) == 2


def test_decision_benchmark_times_the_round_and_its_parts(tmp_path, capsys):
    from benchmarks import decision

    out = tmp_path / "decision.json"
    argv = ["--size", "15", "--num-envs", "2", "--agents", "2", "--repeats", "1", "--warm-rounds", "1"]
    assert decision.main([*argv, "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert (row["size"], row["agents"], row["envs"]) == (15, 2, 2)
    assert all(row[f"this:{part}_ms"] > 0 for part in decision.PARTS) and row["this:rl_per_greedy"] > 0
    assert row["this:floor_per_greedy"] > 1  # greedy's round plus a forward pass
    cases = [
        (["--num-envs", "x"], "--num-envs takes positive integers"),
        (["--model", str(tmp_path / "none")], "is not a model directory"),
        (["--baseline", "no-such-revision"], "is not a git revision"),
    ]
    refuses(decision.main, cases, tmp_path)


def test_decision_benchmark_imports_another_revision_beside_this_one():
    """``load_library``: a revision's modules are its own objects, and this tree's stay in
    ``sys.modules``."""
    import sys

    from benchmarks import decision
    from mars_jax.envs import swarm

    theirs = decision.load_library("HEAD")
    assert theirs["swarm"] is not swarm and theirs["swarm"].SwarmEnv is not swarm.SwarmEnv
    assert sys.modules["mars_jax.envs.swarm"] is swarm and theirs["swarm"].__name__ == "mars_jax.envs.swarm"
    assert Path(swarm.__file__).parent not in Path(theirs["swarm"].__file__).parents  # the export's own
    # f47a558, the last revision of the flat layout: its modules of the same code (FLAT_LAYOUT), from
    # its export, not this tree's subpackages (which an editable install would otherwise lend it).
    flat = decision.load_library("f47a558")
    assert flat["swarm"].__name__ == "mars_jax.env" and flat["checkpoint"].__name__ == "mars_jax.checkpoint"
    assert hasattr(flat["swarm"], "SwarmEnv") and not hasattr(flat["networks"], "from_config")


def test_compile_time_benchmark_writes_json(tmp_path, capsys):
    import jax

    from benchmarks import compile_time

    out = tmp_path / "compile.json"
    assert compile_time.main(["--configs", "tiny", "--repeats", "1", "--out", str(out)]) == 0
    (row,) = json.loads(out.read_text())["rows"]
    assert row["config"] == "tiny" and row["num_envs"] == 4
    assert row["trace_lower_s"] > 0 and row["compile_s"] > 0 and row["stablehlo_lines"] > 1000
    assert jax.config.jax_enable_compilation_cache  # the tests' persistent cache is back on
    assert compile_time.main(["--configs", "tiny,huge", "--out", str(tmp_path / "x.json")]) == 2
    assert "--configs" in capsys.readouterr().err and not (tmp_path / "x.json").exists()
