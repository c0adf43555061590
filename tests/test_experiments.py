"""The studies in ``experiments/``: their tables, statistics and checks by hand, their command lines'
errors, and the ones cheap enough end to end on tiny inputs."""

import json
from pathlib import Path

import numpy as np
import pytest
from cli_checks import refuses

pytestmark = pytest.mark.slow  # whole programs, subprocesses or learning runs: `-m "not slow"` skips them
ROOT = Path(__file__).resolve().parent.parent


def _fake_run(run_dir, vals, test, own):
    run_dir.mkdir(parents=True)
    rows = [{"iteration": i, "env_steps": 512 * i, "agree": 0.9, "val_ratio": v} for i, v in vals]
    (run_dir / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    report = {
        "rl-1/greedy reward": test,
        "own-cluster-1/greedy reward": own,
        "untrained-1/greedy reward": -6.0,
    }
    (run_dir / "eval.json").write_text(json.dumps(report))
    (run_dir / "model").mkdir()
    (run_dir / "model" / "model.json").write_text(json.dumps({"run": {"wall_s": 600.0}}))


def test_ablation_summary_and_commands(tmp_path, capsys):
    from experiments import ablation

    _fake_run(tmp_path / "a", [(10, 0.8), (20, 0.95), (30, 0.93)], 0.96, 0.75)
    _fake_run(tmp_path / "b", [(10, 0.7), (20, 0.9), (30, 0.92)], 0.94, 0.73)
    out = tmp_path / "out"
    assert ablation.main(["seeds", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(out)]) == 0
    runs = json.loads((out / "seeds.json").read_text())["default"]
    assert [r["best_val"] for r in runs] == [0.95, 0.92] and [r["last_val"] for r in runs] == [0.93, 0.92]
    table = (out / "seeds.md").read_text()
    # mean, sample standard deviation and range of the test ratio; last - best averaged: -0.010
    assert "| 2 | 0.950 ± 0.014 (0.940-0.960) |" in table and "| -0.010 |" in table
    assert (out / "seeds_curves.png").stat().st_size > 0
    # A run's command: the default config, the budget, schedules scaled to it, the variant's keys.
    cmd = ablation.train_command(tmp_path / "c", 3, 240_000, {"n_step": 1, "action_mask": False})
    assert cmd[cmd.index("--seed") + 1] == "3" and cmd[cmd.index("--total-steps") + 1] == "240000"
    assert "epsilon_decay_steps=80000" in cmd and "n_step=1" in cmd and "action_mask=false" in cmd
    assert "--overwrite" in cmd
    # Another config: its own file, its own schedules scaled to the budget.
    map_yaml = ablation.ROOT / "configs" / "map.yaml"
    base = ablation.load_config(map_yaml)
    cmd = ablation.train_command(tmp_path / "c", 0, base["total_steps"] // 2, {}, map_yaml)
    assert cmd[cmd.index("--config") + 1] == str(map_yaml)
    assert f"epsilon_decay_steps={base['epsilon_decay_steps'] // 2}" in cmd
    assert f"lr_decay_steps={base['lr_decay_steps'] // 2}" in cmd  # the default config sets none
    assert not any(a.startswith("lr_decay_steps=") for a in ablation.train_command(tmp_path, 0, 1000, {}))
    # At the config's own budget, its own schedules: only the variant's keys follow the flags.
    cmd = ablation.train_command(tmp_path / "c", 0, base["total_steps"], {"n_step": 1}, map_yaml)
    assert cmd[-1] == "n_step=1" and not any(a.startswith("eval_every=") for a in cmd)
    assert ablation.main(["run", "--config", str(tmp_path / "none.yaml"), "--out", str(out)]) == 2
    assert "--config " + str(tmp_path / "none.yaml") + ": no such file" in capsys.readouterr().err
    assert ablation.main(["run", "--only", "nope", "--out", str(out)]) == 2
    assert "unknown variant 'nope'" in capsys.readouterr().err
    assert ablation.main(["run", "--only", "default:0+x", "--out", str(out)]) == 2
    assert "bad seeds in --only item 'default:0+x'" in capsys.readouterr().err
    # Finished runs are reused (no training); a variant may name its own seeds.
    runs_dir = tmp_path / "runs"
    for name, (best, test) in {
        "default-s0": (0.95, 0.96),
        "default-s1": (0.92, 0.94),
        "map-s0": (0.8, 0.79),
    }.items():
        _fake_run(runs_dir / name, [(10, 0.7), (20, best)], test, 0.75)
    argv = ["run", "--only", "default:0+1,map", "--seeds", "0", "--runs", str(runs_dir), "--out", str(out)]
    assert ablation.main(argv) == 0
    summary = json.loads((out / "ablation.json").read_text())
    assert [r["test_ratio"] for r in summary["default"]] == [0.96, 0.94]
    assert [r["test_ratio"] for r in summary["map"]] == [0.79]


def test_readings_table_ratios_and_orderings_by_hand(tmp_path):
    """experiments/readings.py's table from a hand-made payload: ratios to greedy-1 and the two
    ordering checks (--table-only rewrites the table from the JSON)."""
    from experiments import readings

    total = {"greedy-1": 100.0, "greedy-2": 90.0, "MARS-1": 100.0, "MARS-2": 80.0}  # steps: every agent's
    makespan = {"greedy-1": 100.0, "greedy-2": 300.0, "MARS-1": 100.0, "MARS-2": 200.0}  # steps: makespan
    run = {}
    for name in total:
        row = {f"reward {sq}/total": total[name] for sq in ("swarm", "own")}
        row.update({f"reward {sq}/makespan": makespan[name] for sq in ("swarm", "own")})
        run.update({f"{name}@10.0": row, f"{name}@inf": row})
    out = tmp_path / "readings.json"
    out.write_text(json.dumps({"k": 2, "wall_s": 1.0, "runs": {"50/swarm": run, "50/own": run}}))
    assert readings.main(["--out", str(out), "--table-only"]) == 0
    rows = json.loads(out.read_text())["table"]
    assert len(rows) == 16
    for row in rows:
        cell = row["sizes"]["50"]
        if row["steps"] == "total":
            assert (cell["greedy-k/greedy-1"], cell["MARS-k/greedy-1"]) == (0.9, 0.8)
            assert cell["MARS sweep"] == [1.0, 0.8]
            assert not row["more agents, more reward"] and not row["paper ordering"]
        else:  # greedy-2 3.0 > MARS-2 2.0 > greedy-1, MARS grows with k
            assert (cell["greedy-k/greedy-1"], cell["MARS-k/greedy-1"], cell["MARS-k/greedy-k"]) == (
                3.0,
                2.0,
                2 / 3,
            )
            assert row["more agents, more reward"] and row["paper ordering"]
    table = (tmp_path / "readings.md").read_text()
    assert table.count("\n") == 18
    assert "| swarm | total | 10 | swarm | 0.90 | 0.80 | 0.89 | 1.00 0.80 | no | no |" in table
    assert "| own | makespan | inf | own | 3.00 | 2.00 | 0.67 | 1.00 2.00 | **yes** | **yes** |" in table


def test_teacher_benchmark_rows_and_bad_input(tmp_path):
    from experiments import teacher as teacher_benchmark

    out = tmp_path / "teacher.json"
    argv = ["--size", "15", "--mazes", "2", "--horizons", "0"]
    assert teacher_benchmark.main([*argv, "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["system"] for r in rows] == ["greedy-1", "rl-1", "oracle-0"]
    assert rows[0]["per_greedy"] == 1.0 and rows[2]["horizon"] == 0 and rows[2]["seconds"] > 0
    cases = [
        (["--horizons", "soon"], "--horizons takes rounds"),
        (["--size", "3"], "--size must be at least"),
        (["--model", str(tmp_path / "none")], "is not a model directory"),
    ]
    refuses(teacher_benchmark.main, cases, tmp_path)


def _probe_data(rng, n: int, signal: float):
    """Labelled states for the teacher probe's fits: 3 candidate clusters per state (greedy's
    is 0), advantages ``signal`` times feature 4's difference plus noise."""
    from mars_jax.envs.observations import NUM_FEATURES

    obs = rng.uniform(0, 1, (n, 25, NUM_FEATURES)).astype(np.float32)
    extra = rng.uniform(0, 1, (n, 25, 5)).astype(np.float32)
    values = np.full((n, 25), -np.inf, np.float32)
    for a in (0, 1, 6):
        values[:, a] = signal * (obs[:, a, 4] - obs[:, 0, 4]) + rng.normal(0, 1, n) * (a != 0)
    maze = np.arange(n) % 16
    return {"obs": obs, "extra": extra, "values": values, "greedy": np.zeros(n, int), "maze": maze}


def test_teacher_probe_linear_fit_finds_a_planted_signal_and_not_a_missing_one():
    """On held-out mazes the linear fit recovers advantages that follow a feature (high R^2,
    its predicted gains real) and finds nothing where they are noise."""
    from experiments import teacher_probe

    rng = np.random.default_rng(0)
    planted = teacher_probe.linear_fits(_probe_data(rng, 800, 40.0))
    assert [r["columns"] for r in planted] == ["12 features", "+ observable extras", "+ privileged extras"]
    assert all(r["held_r2"] > 0.9 and r["actually_better"] > 0.9 and r["mean_gain"] > 5 for r in planted)
    noise = teacher_probe.linear_fits(_probe_data(rng, 800, 0.0))
    assert all(r["held_r2"] < 0.05 for r in noise)


def test_teacher_probe_label_stats_by_hand():
    """Two states: greedy's cluster 12; the teacher prefers cluster 13 (a neighbour 1 step farther,
    +4) in the first and nothing in the second (cluster 0, far, -10)."""
    from experiments import teacher_probe

    obs = np.zeros((2, 25, 12), np.float32)
    obs[:, 13, 2] = 1 / 96  # goal_dist / path_bound: one step farther than greedy's
    obs[:, 0, 2] = 30 / 96
    values = np.full((2, 25), -np.inf, np.float32)
    values[0, [12, 13]] = [100.0, 104.0]
    values[1, [12, 0]] = [50.0, 40.0]
    stats = teacher_probe.label_stats({"obs": obs, "values": values, "greedy": np.array([12, 12])})
    assert stats["states"] == 2 and stats["teacher_differs"] == 0.5 and stats["mean_advantage"] == 2.0
    assert stats["twin_moves"] == 1 and stats["twin_mean"] == 4.0 and stats["twin_better"] == 1.0


def test_teacher_probe_refuses_bad_input(tmp_path):
    from experiments import teacher_probe

    cases = [
        (["--mazes", "4"], "--mazes must be at least 8"),
        (["--m", "1"], "--m must be at least 2"),
        (["--size", "3"], "--size must be at least"),
        (["--model", str(tmp_path / "none")], "is not a model directory"),
    ]
    refuses(teacher_probe.main, cases, tmp_path)


def test_coordination_sweep_rows_and_bad_input(tmp_path):
    """A one-setting sweep: greedy-k's row is the base (ratios 1), the coordinated row's ratios
    are its metrics over greedy's, and the pick is the one setting."""
    from experiments import coordination

    out = tmp_path / "coordination.json"
    argv = [
        "--size",
        "15",
        "--agents",
        "2",
        "--mazes",
        "2",
        "--sharing",
        "radio",
        "--weights",
        "1",
        "--radii",
        "5",
    ]
    assert coordination.main([*argv, "--out", str(out)]) == 0
    payload = json.loads(out.read_text())
    greedy, coord = payload["rows"]
    assert greedy["system"] == "greedy-2" and greedy["steps_vs_greedy"] == 1.0
    assert coord["sharing"] == "radio" and coord["weight"] == 1.0 and coord["radius"] == 5.0
    assert coord["steps_vs_greedy"] == coord["steps"] / greedy["steps"]
    assert payload["pick"] == coord
    # Weight 0 is greedy-k: at the default range exactly its walk; --comm-range sets the merges of the
    # coordinated rows only (here 0.5: agents merge only on one cell, so the walks change).
    zero = [*argv[:-4], "--weights", "0", "--radii", "5"]
    assert coordination.main([*zero, "--out", str(out)]) == 0
    greedy, coord = json.loads(out.read_text())["rows"]
    assert coord["steps"] == greedy["steps"] and coord["makespan"] == greedy["makespan"]
    assert coordination.main([*zero, "--comm-range", "0.5", "--out", str(tmp_path / "wide.json")]) == 0
    greedy, coord = json.loads((tmp_path / "wide.json").read_text())["rows"]
    assert greedy["comm_range"] == 10.0 and coord["comm_range"] == 0.5
    assert (coord["steps"], coord["overlap"]) != (greedy["steps"], greedy["overlap"])
    cases = [
        (["--comm-range", "0"], "--comm-range takes a positive range"),
        (["--sharing", "telepathy"], "--sharing takes maps, intents, radio"),
        (["--weights", "-1"], "--weights takes finite numbers of at least 0"),
        (["--agents", "1"], "--agents and --mazes 2"),
        (["--model", str(tmp_path / "none")], "is not a model directory"),
    ]
    refuses(coordination.main, cases, tmp_path)


def test_swarm_seeds_groups_seeds_and_checks_the_bar_by_hand(tmp_path):
    import pytest

    from experiments import swarm_seeds

    assert swarm_seeds.group_of("demo-s12") == "demo" and swarm_seeds.group_of("nodemo") == "nodemo"
    rows = {
        "demo-s0": {"steps_vs_greedy": 0.86, "makespan_vs_greedy": 0.85},
        "demo-s1": {"steps_vs_greedy": 0.88, "makespan_vs_greedy": 0.87},
        "nodemo-s0": {"steps_vs_greedy": 0.80, "makespan_vs_greedy": 0.95},
    }
    coord = {"steps_vs_greedy": 0.9, "makespan_vs_greedy": 0.9}
    g = swarm_seeds.groups(rows, list(rows), coord)
    assert g["demo"]["seeds"] == ["demo-s0", "demo-s1"] and g["demo"]["meets_bar"]
    assert g["demo"]["steps_vs_greedy"]["mean"] == pytest.approx(0.87)
    assert g["demo"]["steps_vs_greedy"]["sd"] == pytest.approx(np.std([0.86, 0.88], ddof=1))
    assert not g["nodemo"]["meets_bar"] and g["nodemo"]["makespan_vs_greedy"]["sd"] == 0.0  # makespan 0.95
    with pytest.raises(SystemExit, match="name=path pairs"):
        swarm_seeds.parse_models("runs/swarm-s0/model")
    with pytest.raises(SystemExit, match="not a swarm model"):
        swarm_seeds.main(
            ["--models", "a=checkpoints/default", "--sizes", "15", "--out", str(tmp_path / "x.json")]
        )
    assert not (tmp_path / "x.json").exists()


def test_swarm_teacher_benchmarks_refuse_bad_input(tmp_path):
    import pytest

    from experiments import swarm_teacher, swarm_teacher_probe

    out = tmp_path / "t.json"
    with pytest.raises(SystemExit, match="--objectives takes steps, makespan, both"):
        swarm_teacher.main(["--objectives", "reward", "--out", str(out)])
    with pytest.raises(SystemExit, match="--agents at least 2"):
        swarm_teacher.main(["--agents", "1", "--out", str(out)])
    with pytest.raises(SystemExit, match="model directory not found"):
        swarm_teacher.main(["--model", str(tmp_path / "none"), "--out", str(out)])
    with pytest.raises(SystemExit, match="--objective takes"):
        swarm_teacher_probe.main(["--objective", "x", "--out", str(out)])
    with pytest.raises(SystemExit, match="must be positive"):
        swarm_teacher_probe.main(["--mazes", "0", "--out", str(out)])
    assert not out.exists()


def test_information_probe_privileged_counts_by_hand():
    """One corridor row 1 of a 7x7 grid (FREE at columns 1..5). The agent knows columns 1..2,
    a teammate has seen column 3 (the swarm map), the agent's frontier goal is (1, 2): beyond it
    lie columns 3..5 (3 cells), 2 of them unseen by the swarm; within 2 steps only 2 and 1. A
    second cluster whose goal is not a frontier cell reads 0."""
    from types import SimpleNamespace

    import jax.numpy as jnp

    from experiments import swarm_information_probe as probe
    from mars_jax.world import maps

    truth = np.full((7, 7), maps.WALL, np.int8)
    truth[1, 1:6] = maps.FREE
    mine = np.zeros((7, 7), np.int8)
    mine[0:3, 0:3] = truth[0:3, 0:3]
    swarm = mine.copy()
    swarm[0:3, 3] = truth[0:3, 3]
    other = np.zeros((7, 7), np.int8)  # a second agent knows columns 0..4: 1 cell beyond (1, 4)
    other[0:3, 0:5] = truth[0:3, 0:5]
    state = SimpleNamespace(
        truth=jnp.asarray(truth),
        swarm_map=jnp.asarray(swarm),
        agents=SimpleNamespace(map=jnp.asarray(np.stack([mine, other]))),
        plan=SimpleNamespace(
            goal=jnp.asarray([[[1, 2], [1, 1]], [[1, 4], [1, 1]]], jnp.int32),
            frontier=jnp.asarray([[True, False], [True, False]]),
        ),
    )
    got = np.expm1(np.asarray(probe.privileged(state, 64)) * probe.LOG_SCALE)
    np.testing.assert_allclose(got[0, 0], [3.0, 2.0], rtol=1e-5)
    np.testing.assert_allclose(got[1, 0], [1.0, 1.0], rtol=1e-5)
    assert np.all(got[:, 1] == 0.0)
    near = np.expm1(np.asarray(probe.privileged(state, 2))[0, 0] * probe.LOG_SCALE)
    np.testing.assert_allclose(near, [2.0, 1.0], rtol=1e-5)


def test_information_probe_agreement_by_hand():
    """The teacher departs from greedy in 3 of 5 decisions; the chooser finds one of them and
    departs falsely in one of the other two."""
    from experiments import swarm_information_probe as probe

    data = {"teacher": np.array([3, 4, 5, 12, 12]), "greedy": np.array([12, 12, 12, 12, 12])}
    got = probe.agreement(np.array([3, 12, 6, 12, 7]), data)
    # the chooser departs 3 times (clusters 3, 6, 7): once to the teacher's cluster
    assert got == {
        "agreement": 0.4,
        "departures_found": 1 / 3,
        "departure_precision": 1 / 3,
        "false_departures": 0.5,
    }
    assert np.isnan(
        probe.agreement(np.array([12]), {"teacher": np.array([12]), "greedy": np.array([12])})[
            "departures_found"
        ]
    )


def test_information_probe_base_rate_and_beyond_stats_by_hand():
    """Training decisions keep greedy's cluster 3 times in 4; of two held-out decisions with 3
    frontier clusters one keeps it (-log 0.75) and one departs (-log(0.25 / 2)). The teacher's
    cluster has 7 cells beyond it where greedy's has 1."""
    from experiments import swarm_information_probe as probe

    mask = np.zeros((2, 25), bool)
    mask[:, :3] = True
    extra = np.zeros((2, 25, 2), np.float32)
    extra[1, 1, 0], extra[1, 0, 0] = np.log1p(7.0) / probe.LOG_SCALE, np.log1p(1.0) / probe.LOG_SCALE
    held = {"teacher": np.array([0, 1]), "greedy": np.array([0, 0]), "mask": mask, "extra": extra}
    got = probe.base_rate_nll(np.array([True, True, True, False]), held)
    assert abs(got - (-np.log(0.75) - np.log(0.125)) / 2) < 1e-9
    stats = probe.beyond_stats(held)
    assert abs(stats["teacher_mean"] - 7.0) < 1e-4 and abs(stats["greedy_mean"] - 1.0) < 1e-4
    assert stats["teacher_more"] == 1.0 and stats["teacher_fewer"] == 0.0


def test_information_probe_refuses_bad_input(tmp_path):
    import pytest

    from experiments import swarm_information_probe as probe

    out = tmp_path / "p.json"
    other = tmp_path / "other.npz"
    np.savez(other, made_by=np.asarray("15,2,4,4,both,64,0,/elsewhere"), teacher=np.zeros(1))
    for argv, match in (
        (["--objective", "x"], "--objective takes"),
        (["--mazes", "3"], "--mazes 4"),
        (["--reach", "0"], "must be positive"),
        (["--shares", "0"], "--shares takes positive integers"),
        (["--labels", str(other)], "holds other labels"),
        (["--model", str(tmp_path / "none")], "model directory not found"),
    ):
        with pytest.raises(SystemExit, match=match):
            probe.main([*argv, "--out", str(out)])
    assert not out.exists()


def test_world_headroom_rows_ratios_and_bad_input(tmp_path):
    from experiments import world_headroom

    # per-world ratios by hand: 2/1 and 3/3 (a world where greedy scores 0 is left out)
    stats = world_headroom.ratio_stats(np.array([2.0, 3.0, 5.0]), np.array([1.0, 3.0, 0.0]))
    assert stats["mean"] == 1.5 and stats["ci95"] == pytest.approx(
        1.96 * np.std([2.0, 1.0], ddof=1) / np.sqrt(2)
    )
    out = tmp_path / "headroom.json"
    argv = ["--worlds", "caves", "--sizes", "15", "--episodes", "2", "--agents", "2", "--teacher-sizes", "15"]
    argv += [
        "--teacher-episodes",
        "2",
        "--m",
        "2",
        "--no-swarm",
        "--out",
        str(out),
    ]  # the swarm's: as swarm_teacher.py
    assert world_headroom.main(argv) == 0
    (table,) = json.loads(out.read_text())["tables"]
    assert (table["world"], table["size"]) == ("caves", 15)
    rows = {r["system"]: r for r in table["rows"]}
    assert list(rows) == [
        "greedy-1",
        "own-cluster-1",
        "random-1",
        "rl-1",
        "greedy-1 (teachers' worlds)",
        "oracle-1",
    ]
    assert rows["greedy-1"]["reward_ratio"] == 1.0 and rows["greedy-1"]["steps"] > 0
    # looking to the end of the true world with greedy's cluster among the candidates: never below greedy
    assert rows["oracle-1"]["reward"] >= rows["greedy-1 (teachers' worlds)"]["reward"]
    assert "## caves, 15x15" in out.with_suffix(".md").read_text()
    cases = [
        (["--worlds", "mazes"], "--worlds takes maze, rooms, caves"),
        (["--episodes", "1"], "--episodes and --teacher-episodes must be at least 2"),
        (["--sizes", "3"], "--sizes"),
    ]
    refuses(world_headroom.main, cases, tmp_path)


def test_map_probe_streams_chunks_and_refuses_bad_input(tmp_path, capsys):
    from experiments import map_probe

    out = tmp_path / "map_probe.json"
    argv = ["--size", "15", "--states", "512", "--chunk", "256", "--heldout", "256", "--batch", "64"]
    argv += [
        "--nets",
        "wavefront,cnn",
        "--iterations",
        "4",
        "--hidden",
        "2",
        "--lr",
        "wavefront=0.1,cnn=0.003",
    ]
    assert map_probe.main([*argv, "--out", str(out)]) == 0
    payload = json.loads(out.read_text())
    # two chunks, each network after each: its states counted, its own rate
    assert [(r["network"], r["chunk"]) for r in payload["curve"]] == [
        ("wavefront", 1),
        ("cnn", 1),
        ("wavefront", 2),
        ("cnn", 2),
    ]
    final = {r["network"]: r for r in payload["final"]}
    assert final["wavefront"]["lr"] == 0.1 and final["cnn"]["lr"] == 0.003
    assert 0 < final["cnn"]["states"] <= 512 and final["cnn"]["states"] % 64 == 0
    assert all(0 <= r["heldout_agreement"] <= 1 for r in payload["curve"])
    assert 0 < payload["base_rate"] < 1
    within = [payload["goal_path_length"][f"within {n}"] for n in (16, 32, 48, 64, 96)]
    assert within == sorted(within) and 0 < within[0] and within[-1] == 1.0  # a 15x15 maze's paths
    # --reach-only: the path lengths of longer walks, no fitting
    reach_out = tmp_path / "reach.json"
    assert map_probe.main([*argv, "--reach-only", "--walk", "512", "--out", str(reach_out)]) == 0
    reach = json.loads(reach_out.read_text())
    assert reach["curve"] == [] and reach["goal_path_length"]["p50"] <= reach["goal_path_length"]["p99"]
    for bad, match in [
        (["--walk", "0"], "--walk must be at least 1"),
        (["--nets", "vin"], "--nets must name some of"),
        (["--lr", "cnn=0.1"], "--lr must give every network"),
        (["--lr", "fast"], "--lr must be a number"),
        (["--chunk", "100"], "--chunk must be at least"),
    ]:
        capsys.readouterr()
        assert map_probe.main([*argv, *bad, "--out", str(tmp_path / "bad.json")]) == 2
        assert match in capsys.readouterr().err
    assert not (tmp_path / "bad.json").exists()


def test_wavefront_inspect_reads_the_shipped_map_model_and_refuses_bad_input(tmp_path, capsys):
    """The shipped map model's gate shuts walls and opens FREE cells, and it agrees with greedy
    far above the own-cluster base rate; a missing model or a non-wavefront one is an error."""
    from experiments import wavefront_inspect

    out = tmp_path / "inspect.json"
    assert (
        wavefront_inspect.main([str(ROOT / "checkpoints" / "map"), "--states", "512", "--out", str(out)]) == 0
    )
    (row,) = json.loads(out.read_text())["rows"]
    assert row["gate_free"] > 0.8 and row["gate_wall"] < 0.2
    assert row["frontier_score_frontier"] > row["frontier_score_other_free"]
    assert row["agreement"] > 0.93 and 0 <= row["agreement_greedy_leaves"] <= 1
    assert wavefront_inspect.main([str(tmp_path / "nowhere")]) == 2
    assert "no model at" in capsys.readouterr().err
    assert (
        wavefront_inspect.main([str(ROOT / "checkpoints" / "default"), "--states", "64", "--out", str(out)])
        == 2
    )
    assert "not a wavefront one" in capsys.readouterr().err
