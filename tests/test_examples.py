"""examples/ppo.py: two PPO updates at 15x15 through the gymnax adapter, outputs and errors."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "examples"))
import ippo  # noqa: E402
import ppo  # noqa: E402


@pytest.mark.slow
def test_ppo_runs_two_updates_and_writes_its_outputs(tmp_path, capsys):
    pytest.importorskip("gymnax")
    out = tmp_path / "ppo"
    argv = ["--num-envs", "8", "--num-steps", "8", "--total-steps", "128", "--log-every", "1"]
    assert ppo.main([*argv, "--eval-episodes", "2", "--gymnax", "--out", str(out)]) == 0
    rows = json.loads((out / "metrics.json").read_text())
    assert [r["update"] for r in rows] == [1, 2] and [r["env_steps"] for r in rows] == [64, 128]
    assert all(np.isfinite(r["loss"]) and 0.0 < r["entropy"] <= np.log(25) for r in rows)
    report = json.loads((out / "eval.json").read_text())
    assert np.isfinite(report["ppo-1/greedy reward"]) and report["config"]["gymnax"] is True
    assert (out / "learning_curve.png").stat().st_size > 0
    assert "update     2" in capsys.readouterr().out
    # An output directory that holds results is refused, with a one-line error.
    assert ppo.main([*argv, "--out", str(out)]) == 2
    assert "holds results" in capsys.readouterr().err


def test_masked_logits_keep_only_the_frontier_clusters():
    import jax.numpy as jnp

    logits = jnp.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    mask = jnp.array([[True, False, False], [False, False, False]])
    out = np.asarray(ppo.masked_logits(logits, mask))
    assert out[0, 0] == 1.0 and (out[0, 1:] < -1e8).all()
    np.testing.assert_array_equal(out[1], [1.0, 2.0, 3.0])  # empty mask: every cluster


def _trajectory(**fields):
    """A ``ppo.Transition`` of [T, 1] arrays from per-step lists (unused fields zero)."""
    t = len(next(iter(fields.values())))
    zeros = np.zeros((t, 1), np.float32)
    out = {name: zeros for name in ppo.Transition._fields}
    for name, values in fields.items():
        out[name] = np.asarray(values, np.float32).reshape(t, 1)
    return ppo.Transition(**out)


def test_gae_bootstraps_a_truncation_but_not_a_termination():
    """Four steps (gamma = lambda = 0.5): a termination at t1, a truncation at t2, the rollout
    cut at t3. By hand, backwards:
    t3: delta = -1 + .5 x .2 - .4 = -1.3 (the rollout's end bootstraps from V(s'_3));
    t2: delta = 0 + .5 x .8 - .3 = 0.1, the truncation bootstraps from V(s'_2) (the old maze's
        last state) and A_2 does not reach into t3: 0.1;
    t1: delta = 2 + 0 - .6 = 1.4 (terminal: no bootstrap);
    t0: delta = 1 + .5 x .6 - .5 = 0.8, A_0 = 0.8 + .25 x 1.4 = 1.15.
    The bug it catches: cutting the truncation's bootstrap (t2 would read -0.3)."""
    import jax.numpy as jnp

    traj = _trajectory(
        reward=[1.0, 2.0, 0.0, -1.0],
        value=[0.5, 0.6, 0.3, 0.4],
        next_value=[0.6, 0.9, 0.8, 0.2],
        terminated=[0, 1, 0, 0],
        done=[0, 1, 1, 0],
    )
    traj = traj._replace(terminated=jnp.asarray(traj.terminated, bool), done=jnp.asarray(traj.done, bool))
    advantages, targets = ppo.gae(traj, 0.5, 0.5)
    np.testing.assert_allclose(np.asarray(advantages)[:, 0], [1.15, 1.4, 0.1, -1.3], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(targets)[:, 0], [1.65, 2.0, 0.4, -0.9], rtol=1e-6)
    scaled, _ = ppo.gae(traj._replace(reward=traj.reward * 10), 0.5, 0.5, reward_scale=0.1)
    np.testing.assert_allclose(np.asarray(scaled), np.asarray(advantages), rtol=1e-6)


def test_clipped_ppo_loss_by_hand():
    """Two samples whose masks keep clusters {0, 1} under equal logits (new probability 0.5):
    row 0 had 0.25 (ratio 2, advantage +1 after normalising: clipped to 1.2), row 1 had 0.8
    (ratio 0.625, advantage -1: clipped to 0.8, the smaller of -0.625 and -0.8). Actor
    -(1.2 - 0.8) / 2 = -0.2; values 1 and 0.1 from 0 toward targets 1 and 0: the clipped
    value 0.2 makes row 0's (0.2 - 1)^2 = 0.64, row 1's 0.01, critic 0.5 x 0.325; entropy ln 2."""
    import jax.numpy as jnp

    mask = np.zeros((2, 25), bool)
    mask[:, :2] = True
    batch = ppo.Transition(
        obs=jnp.zeros((2, 1)), mask=jnp.asarray(mask), action=jnp.array([0, 1]),
        log_prob=jnp.log(jnp.array([0.25, 0.8])), value=jnp.zeros(2), reward=jnp.zeros(2),
        next_value=jnp.zeros(2), terminated=jnp.zeros(2, bool), done=jnp.zeros(2, bool),
        maze_done=jnp.zeros(2, bool), maze_return=jnp.zeros(2),
    )  # fmt: skip
    params = {"logits": jnp.zeros((2, 25)), "value": jnp.array([1.0, 0.1])}
    apply_fn = lambda p, obs: (p["logits"], p["value"])  # noqa: E731
    loss, (actor, critic, entropy) = ppo.ppo_loss(
        apply_fn, params, batch, jnp.array([1.0, -1.0]), jnp.array([1.0, 0.0]), 0.2, 0.5, 0.01
    )
    assert float(actor) == pytest.approx(-0.2, rel=1e-5)
    assert float(critic) == pytest.approx(0.5 * (0.64 + 0.01) / 2, rel=1e-5)
    assert float(entropy) == pytest.approx(np.log(2), rel=1e-5)
    assert float(loss) == pytest.approx(-0.2 + 0.5 * 0.1625 - 0.01 * np.log(2), rel=1e-5)


@pytest.mark.slow
def test_ippo_updates_change_the_shared_policy_with_finite_losses():
    """examples/ippo.py: three IPPO updates at 15x15 (k = 3, 4 envs) through JaxMARLSwarm."""
    pytest.importorskip("jaxmarl")
    import jax

    config = ippo.IPPOConfig(num_agents=3, num_envs=4, num_steps=8, total_steps=3 * 96, update_epochs=2)
    init, update, _ = ippo.make_train(config)
    runner = jax.jit(init)(jax.random.key(0))
    obs = ippo.batchify(runner.obs, [f"agent_{i}" for i in range(3)], config.num_actors)
    before, _ = ippo.ActorCritic(config.hidden).apply(runner.train_state[0], obs)
    runner, m = jax.jit(lambda r: jax.lax.scan(update, r, None, 3))(runner)
    after, _ = ippo.ActorCritic(config.hidden).apply(runner.train_state[0], obs)
    assert int(runner.update) == 3 and list(np.asarray(m["env_steps"])) == [96, 192, 288]
    for name in ("loss", "entropy", "reward_per_step", "episode_return"):
        assert np.isfinite(np.asarray(m[name])).all(), name
    assert float(np.abs(np.asarray(after - before)).max()) > 1e-4  # the shared policy moved
    assert float(np.asarray(m["episodes"]).sum()) > 0  # mazes ended (and were reset)


def test_ippo_batchify_is_agent_major_and_unbatchify_inverts_it():
    import jax.numpy as jnp

    agents = ["agent_0", "agent_1"]
    x = {"agent_0": jnp.array([[0, 1], [2, 3], [4, 5]]), "agent_1": jnp.array([[6, 7], [8, 9], [10, 11]])}
    rows = ippo.batchify(x, agents, 6)
    np.testing.assert_array_equal(rows, np.arange(12).reshape(6, 2))  # agent_0's envs first
    back = ippo.unbatchify(rows, agents, 3)
    for a in agents:
        np.testing.assert_array_equal(back[a], x[a])


def test_ippo_refuses_bad_flags(tmp_path, capsys):
    assert ippo.main(["--num-agents", "1", "--out", str(tmp_path / "a")]) == 2
    assert "--num-agents must be >= 2" in capsys.readouterr().err
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "eval.json").write_text("{}")
    assert ippo.main(["--out", str(tmp_path / "b")]) == 2
    assert "holds results" in capsys.readouterr().err
    assert (tmp_path / "b" / "eval.json").read_text() == "{}"
