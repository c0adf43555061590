"""eval.py: the paper's comparison end to end on tiny mazes, identical mazes and starts, hand
counts, the claims table, interruption and bad input."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

import eval as eval_cli
from mars_jax.envs import rewards, rollout, swarm_metrics
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvParams
from mars_jax.evaluate import evaluation
from mars_jax.infra import cli
from mars_jax.learn import networks
from mars_jax.testing import reference
from mars_jax.world import maps

ROOT = Path(__file__).resolve().parent.parent
MODEL = ROOT / "checkpoints" / "default"


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """One real run: size 15, 3 mazes, k = 1 (so greedy-k must equal greedy-1) and a sweep to
    k = 2, in two of the swarm rules' other readings (with one agent every reading coincides;
    MARS-2 shows that they reach the env). Renders are tested on the worlds' run below."""
    out = tmp_path_factory.mktemp("eval") / "out"
    argv = ["--sizes", "15", "--episodes", "3", "--agents", "1", "--k-sweep", "1,2"]
    argv += ["--new-squares", "own", "--comm-range", "2.5", "--time-repeats", "2", "--oracle", "2"]
    rc = eval_cli.main([*argv, "--checkpoint", str(MODEL), "--out", str(out), "--no-progress"])
    return rc, out


@pytest.mark.slow
def test_run_writes_results_figures_and_renders(small_run):
    rc, out = small_run
    assert rc == 0
    payload = json.loads((out / "results.json").read_text())
    assert payload["complete"] and list(payload["results"]) == ["15"]
    assert payload["args"]["time_repeats"] == 2
    systems = payload["results"]["15"]
    paper = ["greedy-1", "rl-1", "greedy-k", "MARS-k", "MARS-k-alone"]
    assert list(systems) == [*paper, "coord-greedy-k", *evaluation.BASELINES, "oracle-1"]
    assert payload["swarm_model"]["path"] == "checkpoints/swarm"  # MARS-k's model (the default)
    assert payload["args"]["sharing"] == "intents"  # the swarm model's option, which MARS-k plays
    for res in systems.values():
        for metric in (*evaluation.METRICS, "time_per_maze_s", "time_vs_greedy_1"):
            assert np.isfinite(res["metrics"][metric]["mean"]), metric
    assert systems["greedy-1"]["metrics"]["time_vs_greedy_1"]["mean"] == 1.0
    assert sorted(payload["k_sweep"]["15"]) == ["1", "2"]
    for name in ("fig4a_reward.png", "fig4b_time.png", "fig4c_agents.png", "coverage_makespan.png"):
        assert Image.open(out / name).format == "PNG"
    rows = (out / "results.csv").read_text().splitlines()
    assert rows[0] == "size,system,agents,metric,mean,ci95"
    levels = evaluation.coverage_levels(0.8)
    assert levels == (0.5, 0.8)
    assert len(rows) == 1 + len(systems) * (len(evaluation.METRICS) + 2 + len(levels))
    for name, res in systems.items():  # the swarm metrics: one agent reveals every cell once
        m = res["metrics"]
        assert m["overlap"]["mean"] == pytest.approx(1.0), name
        assert m["makespan_50"]["reached"] == m["makespan_80"]["reached"] == 1.0
        assert m["makespan_50"]["mean"] <= m["makespan_80"]["mean"] <= m["makespan"]["mean"]
        curve = res["coverage_curve"]
        assert curve["levels"] == sorted(curve["levels"]) and 0.8 in curve["levels"]
        assert np.all(np.diff(curve["makespan"]) >= 0)
    assert payload["k_sweep"]["15"]["2"]["metrics"]["overlap"]["mean"] >= 1.0
    claims = (out / "claims.md").read_text()
    assert "MARS-1 / greedy-1 reward" in claims
    assert claims.startswith(
        "Readings: new squares: own, steps: total, communication range: 2.5, stop: swarm"
    )
    assert payload["readings"] == {
        "new_squares": "own",
        "step_cost": "total",
        "comm_range": 2.5,
        "stop": "swarm",
    }
    mars2 = payload["k_sweep"]["15"]["2"]["metrics"]  # own-map new squares minus every step
    assert mars2["reward"]["mean"] == pytest.approx(mars2["new_own"]["mean"] - mars2["steps"]["mean"])
    assert (
        mars2["new_own"]["mean"] > mars2["new_squares"]["mean"]
    )  # unlimited range: equal (maps always merged)
    assert eval_cli.json_number(float("inf")) == "inf" and eval_cli.json_number(2.5) == 2.5  # strict JSON
    assert not (out / "render").exists()  # no --render


@pytest.mark.slow
def test_k1_systems_equal_the_single_agent_ones(small_run):
    _, out = small_run
    systems = json.loads((out / "results.json").read_text())["results"]["15"]
    for one, many in (("greedy-1", "greedy-k"), ("rl-1", "MARS-k-alone")):
        for metric in evaluation.METRICS:
            assert systems[one]["metrics"][metric] == systems[many]["metrics"][metric], (one, metric)


def test_every_system_sees_the_same_mazes_and_starts():
    params = EnvParams()
    key = jax.random.key(7)
    batches = {k: rollout.new_mazes(SwarmEnv(size=15, num_agents=k), key, 4, params) for k in (1, 2, 4)}
    for k, states in batches.items():
        np.testing.assert_array_equal(np.asarray(states.truth), np.asarray(batches[1].truth))
        # Agent i starts where agent i of every other system does.
        shared = min(k, 2)
        np.testing.assert_array_equal(
            np.asarray(states.agents.pos[:, :shared]), np.asarray(batches[2].agents.pos[:, :shared])
        )
    assert len({tuple(p) for p in np.asarray(batches[4].agents.pos[0])}) > 1  # agents do not all share a cell


def test_corridor_metrics_equal_the_hand_count():
    # A 15x15 grid of WALL with one corridor, row 7, columns 1..13; the agent starts at (7, 1).
    truth = np.full((15, 15), maps.WALL, np.int8)
    truth[7, 1:14] = maps.FREE
    env = SwarmEnv(size=15, num_agents=1)
    params = EnvParams(coverage=1.0)
    state = env.new_maze(jax.random.key(0), params, jnp.asarray(truth), jnp.asarray([[7, 1]], jnp.int32))
    start = reference.lidar_scan(truth, (7, 1))
    # From (7, 1) the LiDAR sees columns 1..11 of the corridor (range 10) and 9 walls; the nearest
    # frontier cell is (7, 5), 4 steps away; from (7, 3) on the whole corridor is seen, so one
    # decision ends the maze.
    assert (start == maps.FREE).sum() == 11 and (start == maps.WALL).sum() == 9
    known = np.maximum.reduce([reference.lidar_scan(truth, (7, c)) for c in range(1, 6)])
    batch = jax.tree_util.tree_map(lambda x: x[None], state)
    m = {k: np.asarray(v)[0] for k, v in jax.jit(lambda s: rollout.rollout(env, s, params))(batch).items()}
    assert m["decisions"] == 1 and m["steps"] == 4 and m["makespan"] == 4 and m["rounds"] == 1
    assert m["global_calls"] == 0 and m["fallbacks"] == 0 and m["coverage"] == 1.0 and m["terminated"]
    assert m["known_cells"] == (known != maps.UNKNOWN).sum()
    assert m["reward"] == (known != maps.UNKNOWN).sum() - (start != maps.UNKNOWN).sum() - 4


@pytest.mark.slow
def test_reward_readings_from_one_rollout_equal_each_readings_rollout():
    """``rewards.by_reading`` derives every reading of Eq. 1 from one rollout (they change
    what a move earns, not the play): equal to rolling out in the default and in the other extreme
    (own-map squares, makespan steps; the two switches act on separate terms of Eq. 1, and each
    alone is pinned by hand in test_readings.py)."""
    params = EnvParams(max_rounds=300)
    key = jax.random.key(3)
    run = lambda env: {  # noqa: E731
        k: np.asarray(v)
        for k, v in rollout.rollout(env, rollout.new_mazes(env, key, 3, params), params).items()
    }
    spec = run(SwarmEnv(size=21, num_agents=3))
    derived = rewards.by_reading(spec)
    np.testing.assert_array_equal(derived["swarm/total"], spec["reward"])
    other = run(SwarmEnv(size=21, num_agents=3, new_squares="own", step_cost="makespan"))
    np.testing.assert_array_equal(other["steps"], spec["steps"])  # the same play
    np.testing.assert_array_equal(other["reward"], derived["own/makespan"])
    np.testing.assert_array_equal(derived["own/total"], spec["new_own"] - spec["steps"])
    np.testing.assert_array_equal(derived["swarm/makespan"], spec["new_squares"] - spec["makespan"])
    assert (derived["own/makespan"] > derived["swarm/total"]).all()


def test_summary_and_claims_by_hand():
    s = evaluation.summarise(np.array([1.0, 2.0, 3.0, 4.0]))
    assert s["mean"] == 2.5 and s["ci95"] == pytest.approx(1.96 * np.std([1, 2, 3, 4], ddof=1) / 2)

    def entry(reward, makespan, seconds):
        values = {"reward": reward, "makespan": makespan, "time_per_maze_s": seconds}
        return {"agents": 1, "metrics": {k: {"mean": v, "ci95": 0.0} for k, v in values.items()}}

    results = {
        "50": {"greedy-1": entry(100, 400, 2.0), "rl-1": entry(80, 410, 3.0),
               "greedy-k": entry(140, 100, 4.0), "MARS-k": entry(125, 90, 1.0)},
        "100": {"greedy-1": entry(200, 900, 4.0), "rl-1": entry(150, 950, 5.0),
                "greedy-k": entry(250, 200, 8.0), "MARS-k": entry(250, 180, 4.0)},
    }  # fmt: skip
    sweep = {"50": {"1": entry(80, 0, 0), "5": entry(125, 0, 0)}}
    table = eval_cli.claims_table({"results": results, "k_sweep": sweep}, 5)
    lines = {ln.split(" | ")[0].lstrip("| "): ln for ln in table.splitlines() if ln.startswith("|")}
    assert lines["MARS-5 / greedy-1 reward"] == "| MARS-5 / greedy-1 reward | 1.25 | 1.25 | 1.25 | 2 of 2 |"
    assert lines["MARS-5 / greedy-5 time (compute)"].endswith("| 0.50 | 0.25 | 0.50 | 1 of 2 |")
    assert "rl-1 gets worse (against greedy-1) as mazes grow: holds (0.80 -> 0.75)" in table
    assert "L=50: more agents, more MARS reward: holds" in table


@pytest.mark.slow
def test_interrupt_keeps_the_finished_systems(tmp_path, monkeypatch, capsys):
    calls = []

    def fake(env, policy, key, episodes, params, mesh=None, repeats=1, part=None):
        calls.append(env.cfg.num_agents)
        if len(calls) == 3:
            raise KeyboardInterrupt
        n = episodes
        metrics = {m: np.arange(n, dtype=np.float32) + len(calls) for m in evaluation.METRICS}
        levels = np.tile(np.arange(swarm_metrics.STEPS, dtype=np.int32), (n, 1))  # the makespan at each level
        return {**metrics, "coverage_makespan": levels, "terminated": np.ones(n, bool)}, 0.5

    monkeypatch.setattr(evaluation, "timed_rollout", fake)
    out = tmp_path / "out"
    rc = eval_cli.main(["--sizes", "15", "--episodes", "2", "--out", str(out), "--no-progress"])
    assert rc == cli.EXIT_INTERRUPTED and "interrupted" in capsys.readouterr().err
    payload = json.loads((out / "results.json").read_text())
    assert not payload["complete"] and list(payload["results"]["15"]) == ["greedy-1", "rl-1"]
    assert payload["results"]["15"]["rl-1"]["metrics"]["reward"]["mean"] == 2.5


def _corrupt_model(tmp_path: Path) -> Path:
    bad = tmp_path / "bad_model"
    (bad / "params").mkdir(parents=True)
    (bad / "model.json").write_text("{not json")
    return bad


def _map_model_observing_features(tmp_path: Path) -> Path:
    """A map-only model (the wavefront network) whose config says it observes features."""
    from mars_jax.learn.config import DQNConfig

    config = DQNConfig().to_dict() | {"q_network": "wavefront", "observation": "features"}
    model = tmp_path / "map_model"
    (model / "params").mkdir(parents=True)
    (model / "model.json").write_text(json.dumps({"config": config}))
    return model


CASES = {
    "size below 15": (["--sizes", "3"], "--sizes values must be at least 15"),
    "sizes not numbers": (["--sizes", "abc"], "--sizes must be comma-separated integers"),
    "repeated size": (["--sizes", "50,50"], "repeated"),
    "no agents": (["--agents", "0"], "--agents must be at least 1"),
    "one episode": (["--episodes", "1"], "--episodes must be at least 2"),
    "no timing": (["--time-repeats", "0"], "--time-repeats must be at least 1"),
    "bad oracle": (["--oracle", "soon"], "--oracle takes a number of rounds (0 or more) or 'full'"),
    "bad sweep": (["--k-sweep", "0,2"], "--k-sweep values must be at least 1"),
    "bad coverage": (["--coverage", "1.5"], "--coverage must be in (0, 1]"),
    "negative range": (["--comm-range", "-1"], "--comm-range must be at least 0"),
    "nan range": (["--comm-range", "nan"], "--comm-range must be at least 0"),
    "unknown reading": (["--stop", "everyone"], "argument --stop: invalid choice: 'everyone'"),
    "unknown sharing": (
        ["--sharing", "radios"],
        "--sharing must be one of maps, intents, radio, got 'radios' (did you mean 'radio'?)",
    ),
    "negative weight": (
        ["--coord-weight", "-1"],
        "--coord-weight and --coord-radius must be finite and at least 0",
    ),
    "infinite radius": (["--coord-radius", "inf"], "--coord-weight and --coord-radius must be finite"),
    "too many renders": (["--episodes", "4", "--render", "5"], "--render must be between 0 and --episodes"),
    "unknown flag": (["--agentz", "3"], "unrecognized arguments: --agentz"),
    "not an int": (["--episodes", "many"], "invalid int value"),
    "missing checkpoint": (["--checkpoint", "{tmp}/nowhere"], "model directory not found"),
    "corrupt checkpoint": (["--checkpoint", "{bad}"], "is corrupt"),
    "a map model in a features env": (
        ["--checkpoint", "{mapfeat}"],
        "q_network wavefront needs a map observation; features need q_network: cluster",
    ),
    "missing swarm checkpoint": (
        ["--swarm-checkpoint", "{tmp}/nowhere"],
        "--swarm-checkpoint: model directory not found",
    ),
    "a single-agent model as the swarm's": (
        ["--swarm-checkpoint", str(MODEL)],
        "not a swarm model: it was trained with 1 agent",
    ),
    "a swarm model as the single-agent one": (
        ["--checkpoint", str(ROOT / "checkpoints" / "swarm")],
        "holds a swarm model (5 agents); it is the single-agent model's flag",
    ),
    "another sharing than the swarm model's": (
        ["--sharing", "radio"],
        "the swarm model was trained with sharing 'intents', not 'radio'",
    ),
    "unknown system": (["--systems", "greedy-5,rl1"], "--systems: no system 'rl1' in this run (did you mean"),
    "unknown world": (["--worlds", "maze,room"], "--worlds: unknown world 'room' (did you mean 'rooms'?)"),
    "a world twice": (["--worlds", "maze,caves,maze"], "--worlds names a world twice"),
    "bank without maps": (
        ["--worlds", "bank"],
        "--worlds bank explores your own maps: pass them with --maps",
    ),
    "maps outside the bank": (["--worlds", "maze", "--maps", "{file}"], "--maps are explored in world bank"),
    "a bad map file": (["--maps", "{file}"], "--maps: map {file}: unknown kind"),
    "a missing map": (["--maps", "{tmp}/gone.yaml"], "--maps: map {tmp}/gone.yaml: no such file or folder"),
    "output exists": (["--out", "{existing}"], "exists and is not empty; pass --overwrite"),
    "output is a file": (["--out", "{file}"], "is a file"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_one_line_exit_2(case, tmp_path, capsys):
    argv, message = CASES[case]
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "results.json").write_text("earlier results")
    (tmp_path / "file").write_text("a file")
    subs = {"tmp": tmp_path, "bad": _corrupt_model(tmp_path), "existing": existing, "file": tmp_path / "file"}
    subs["mapfeat"] = _map_model_observing_features(tmp_path)
    argv = [a.format(**subs) for a in argv]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "new")]
    assert eval_cli.main(argv) == cli.EXIT_USAGE
    err = capsys.readouterr().err.strip()
    message = message.format(**subs)
    assert err.startswith("eval.py: error: ") and message in err and "\n" not in err, err
    assert not (tmp_path / "new").exists()
    assert (existing / "results.json").read_text() == "earlier results"
    assert sorted(p.name for p in existing.iterdir()) == ["results.json"]


@pytest.mark.slow
def test_bad_input_from_the_shell_has_no_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "eval.py", "--sizes", "3", "--out", str(tmp_path / "o")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and proc.stderr.strip().count("\n") == 0
    assert "Traceback" not in proc.stderr and not (tmp_path / "o").exists()


def test_systems_evaluate_in_the_models_world():
    """Every system of the registry plays the model's mazes: a model trained on 2-wide
    corridors with loops is evaluated on 2-wide corridors with loops (the bug it catches: the
    systems' env rebuilt from the size alone, 1-wide and loop-free), observing its kind."""
    from mars_jax.learn import dqn

    cfg = dqn.DQNConfig(size=16, width=2, loop_fraction=0.3, observation="features", q_network="cluster")
    params = evaluation.eval_params(cfg, coverage=0.5)
    assert params.loop_fraction == 0.3 and params.coverage == 0.5
    registry = evaluation.systems(3, sweep=(2,))
    assert [s.name for s in registry] == [*evaluation.SYSTEMS, *evaluation.BASELINES, "MARS-2"]
    # --render draws every system but the teacher (its batched look-aheads have no one episode)
    with_oracle = evaluation.systems(3, oracle=2)
    assert [s.name for s in with_oracle if not s.render] == ["oracle-1"]
    assert [s.label for s in registry[:5]] == ["greedy-1", "rl-1", "greedy-3", "MARS-3", "MARS-3-alone"]
    assert [s.model for s in registry[:5]] == ["single", "single", "single", "swarm", "single"]
    net_params = networks.init_params(cfg, jax.random.key(0))
    for system in registry:
        env, policy = system.build(cfg, net_params, 16, {"stop": "own"})
        assert (env.cfg.width, env.cfg.thickness, env.cfg.observation) == (2, 1, "features")
        assert env.cfg.num_agents == system.agents and not env.cfg.train
        assert env.cfg.stop == ("swarm" if system.name in evaluation.BASELINES else "own")
        assert env.cfg.sharing == ("intents" if system.name == "coord-greedy-k" else "maps")
    truth = np.asarray(rollout.new_mazes(env, jax.random.key(1), 4, params).truth)
    free = truth == maps.FREE
    # 2-wide corridors: every FREE cell lies in a 2x2 block of FREE cells.
    blocks = free[:, :-1, :-1] & free[:, 1:, :-1] & free[:, :-1, 1:] & free[:, 1:, 1:]
    covered = np.zeros_like(free)
    for dr in (0, 1):
        for dc in (0, 1):
            covered[:, dr : dr + 15, dc : dc + 15] |= blocks
    assert (covered | ~free).all()
    # Loops: the same draws without them open fewer walls.
    no_loops = evaluation.eval_params(dataclasses.replace(cfg, loop_fraction=0.0), coverage=0.5)
    loopless = np.asarray(rollout.new_mazes(env, jax.random.key(1), 4, no_loops).truth)
    assert free.sum() > (loopless == maps.FREE).sum()


@pytest.mark.slow
def test_worlds_write_a_folder_each_and_a_table_of_all(tmp_path):
    """--worlds caves,bank with --maps: each world's results and renders in its folder, worlds.md
    with both tables, the bank's worlds the user's map resampled."""
    from mars_jax.world import bank

    pixels = np.full((30, 30), 254, np.uint8)
    pixels[:, 14] = 0
    pixels[3:6, 14] = 254  # a door
    (tmp_path / "m.pgm").write_bytes(b"P5\n30 30\n255\n" + pixels.tobytes())
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.05\nnegate: 0\n")
    out = tmp_path / "out"
    argv = ["--worlds", "caves,bank", "--maps", str(tmp_path / "m.yaml"), "--sizes", "15", "--episodes", "2"]
    argv += ["--agents", "2", "--k-sweep", "", "--systems", "MARS-2", "--render", "1"]
    assert eval_cli.main([*argv, "--no-progress", "--out", str(out)]) == 0
    for world in ("caves", "bank"):
        payload = json.loads((out / world / "results.json").read_text())
        assert payload["complete"] and payload["world"] == world
        assert set(payload["results"]["15"]) == {"greedy-1", "MARS-k"}  # --systems, and greedy-1
        for name in ("greedy-1", "MARS-2"):  # one rendered world per system, in the world's folder
            gif = Image.open(out / world / "render" / f"L15_{name}_0.gif")
            assert gif.format == "GIF" and gif.n_frames >= 1 and gif.size[1] == 15 * 3 + 14
            assert Image.open(out / world / "render" / f"L15_{name}_0.png").format == "PNG"
    table = (out / "worlds.md").read_text()
    assert "## caves" in table and "## bank" in table and table.count("| 15 | greedy-1 |") == 2
    # the bank's worlds are the map, resampled: the one the systems explore
    cfg = dataclasses.replace(eval_cli.load_checkpoint(str(MODEL))[0]).in_world(
        "bank", str(tmp_path / "m.yaml")
    )
    env = evaluation.swarm_env(cfg, 15, 1)
    params = evaluation.eval_params(cfg, 15)
    truth = np.asarray(rollout.new_mazes(env, jax.random.key(0), 2, params).truth)
    np.testing.assert_array_equal(truth[0], bank.load(tmp_path / "m.yaml", 15))
