"""How far is the greedy planner from better, and does a trained model know? (quality, not speed)

    python experiments/beyond_greedy.py                                   # the shipped model
    python experiments/beyond_greedy.py --checkpoint runs/default-L50-s1/model --episodes 128

On the same ``--episodes`` mazes at ``--size`` (rl-1's setting: one agent, Algorithm 1's
fallbacks), every policy's reward over greedy-1's:

- hand-made variants of the greedy rule: the nearest frontier cluster with other tie-breaks
  (first or last cluster index, random), and with a bonus for unknown cells near the goal
  (``d - beta * unknown``), the information-gain trade-off of the exploration literature;
- the trained model, gated: it takes its own argmax only where that beats the greedy planner's
  cluster by more than ``delta`` in its Q-values, else the greedy cluster (delta = 0 is rl-1,
  a large delta is greedy-1). If the model's Q-values ranked clusters better than greedy in the
  states where they disagree, some delta would beat greedy-1.

JSON to ``experiments/results/beyond_greedy.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import machine, markdown_table, write_json  # noqa: E402
from mars_jax.envs import observations, rollout  # noqa: E402
from mars_jax.envs.base import GREEDY  # noqa: E402
from mars_jax.envs.swarm import SwarmEnv  # noqa: E402
from mars_jax.envs.types import EnvConfig, EnvParams  # noqa: E402
from mars_jax.evaluate import evaluation
from mars_jax.learn import checkpoint, networks

UNKNOWN_NEAR_GOAL = observations.FEATURES.index("unknown_near_goal")


def rule(env: SwarmEnv, tie: str = "first", beta: float = 0.0):
    """The nearest frontier cluster (cluster-level), ties by ``tie``, minus ``beta`` per unknown
    cell within the LiDAR range of the goal."""
    radius = env.cfg.lidar_range

    def policy(obs, state):
        plan = env.local_plans(state)
        unknown = obs[..., UNKNOWN_NEAR_GOAL] * (2 * radius + 1) ** 2
        score = jnp.where(plan.frontier, plan.goal_dist - beta * unknown, jnp.inf)
        best = score.min(-1, keepdims=True)
        ties = plan.frontier & (score == best)
        if tie == "first":
            a = jnp.argmax(ties, -1)
        elif tie == "last":
            a = ties.shape[-1] - 1 - jnp.argmax(ties[..., ::-1], -1)
        else:
            key = jax.random.fold_in(state.key, state.round)
            a = jax.random.categorical(key, jnp.where(ties, 0.0, -jnp.inf))
        return jnp.where(plan.frontier.any(-1), a, GREEDY).astype(jnp.int32)

    return policy


def gated(env: SwarmEnv, network, params, delta: float):
    """The model's masked argmax where it beats the greedy cluster's Q by more than ``delta``."""

    def policy(obs, state):
        q = network.apply(params, obs)
        plan = env.local_plans(state)
        masked = jnp.where(plan.frontier, q, -jnp.inf)
        q_greedy = jnp.take_along_axis(q, plan.greedy_action[:, None], -1)[:, 0]
        a = jnp.where(masked.max(-1) - q_greedy > delta, jnp.argmax(masked, -1), plan.greedy_action)
        return jnp.where(plan.frontier.any(-1), a, GREEDY).astype(jnp.int32)

    return policy


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="experiments/beyond_greedy.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="checkpoints/default")
    p.add_argument("--size", type=int, default=50)
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--seed", type=int, default=4242)
    p.add_argument("--out", default="experiments/results/beyond_greedy.json")
    args = p.parse_args(argv)
    try:
        cfg, params, _ = checkpoint.load_model(args.checkpoint)
        env = evaluation.swarm_env(cfg, args.size, 1)
    except (ValueError, checkpoint.CheckpointError) as e:
        print(f"beyond_greedy.py: error: {e}", file=sys.stderr)
        return 2
    feats = SwarmEnv(EnvConfig(size=args.size, num_agents=1, observation="features"))
    env_params = EnvParams()
    states = rollout.new_mazes(env, jax.random.key(args.seed), args.episodes, env_params)

    def reward(e, policy=None) -> float:
        run = lambda s: (
            rollout.rollout(e, s, env_params, policy) if policy else rollout.rollout(e, s, env_params)
        )  # noqa: E731
        return float(jax.jit(run)(states)["reward"].mean())

    base = reward(env)
    info = machine()
    print(f"beyond greedy at {args.size}x{args.size}, {args.episodes} mazes; greedy-1 reward {base:.1f}")
    rows = []
    cases = [
        (f"nearest frontier cluster, ties: {t}", feats, rule(feats, t)) for t in ("first", "last", "random")
    ]
    cases += [
        (f"nearest frontier - {b} x unknown near goal", feats, rule(feats, "first", b))
        for b in (0.01, 0.03, 0.1)
    ]
    net = networks.from_config(cfg)
    cases += [
        (f"model, gated at delta {d}", env, gated(env, net, params, d)) for d in (0.0, 0.1, 0.3, 1.0, 3.0)
    ]
    for label, e, policy in cases:
        r = reward(e, policy)
        rows.append({"policy": label, "reward": r, "vs_greedy": r / base})
        print(f"  {label:45s} {r:8.1f}  {r / base:.3f}", flush=True)
    payload = {"benchmark": "beyond_greedy", "machine": info, "args": vars(args), "greedy_reward": base}
    payload["rows"] = rows
    write_json(args.out, payload)
    print()
    print(markdown_table(rows, [("policy", "policy"), ("reward", "reward"), ("vs_greedy", "/ greedy-1")]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
