"""examples/ppo.py: two PPO updates at 15x15 through the gymnax adapter, outputs and errors."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "examples"))
import ppo  # noqa: E402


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
