"""The benchmark scripts run end to end on tiny inputs (speed is never asserted here)."""

import json

from benchmarks import world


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
    assert env_throughput.main(argv) == 0
    rows = json.loads(out.read_text())["rows"]
    assert len(rows) == 1 and rows[0]["jax_dps"] > 0 and rows[0]["reference_dps"] > 0
    assert env_throughput.main(["--sizes", "abc", "--out", str(tmp_path / "x.json")]) == 2
