"""PPO on the exploration MDP, written in the purejaxrl style: a worked example of using
mars_jax's functional environment from your own JAX RL code.

    python examples/ppo.py                                   # 15x15, a minute or two on 2 CPU cores
    python examples/ppo.py --size 50 --total-steps 600000    # 50x50
    python examples/ppo.py --gymnax                          # through the gymnax adapter

What it uses of mars_jax: ``ExplorationEnv`` (``reset`` / ``step`` with ``key``, ``state``,
``params``, automatic reset, ``jax.vmap`` over envs), the ``"features"`` observation (25
clusters x 12 numbers), ``env.frontier_mask`` (the clusters whose goal is a frontier cell) to
mask the policy's logits, ``EnvParams.charge_relocation`` (a maze's return is its evaluation
reward) and, for the final score, ``SwarmEnv`` + ``evaluation.run_systems`` against the greedy
planner on unseen mazes. With ``--gymnax`` the rollouts go through ``GymnaxExploration`` (the
mask is read from the state it returns, as any gymnax user would).

``make_train(config)`` returns a pure ``train(key) -> (runner_state, metrics)``: every update
collects ``num_steps`` steps of ``num_envs`` envs in one ``lax.scan``, computes GAE (``gae``: a
truncation bootstraps from the value of the state it reached, a termination does not) and runs
``update_epochs`` epochs of clipped-PPO minibatch updates, all under ``jit``. The script runs the
same update in jitted chunks so it can print progress, then writes ``--out``/``metrics.json``,
``learning_curve.png`` and ``eval.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mars_jax.envs import policies  # noqa: E402
from mars_jax.envs.base import GREEDY  # noqa: E402
from mars_jax.envs.exploration import ExplorationEnv  # noqa: E402
from mars_jax.envs.swarm import SwarmEnv  # noqa: E402
from mars_jax.envs.types import EnvConfig, EnvParams  # noqa: E402
from mars_jax.evaluate import evaluation


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    size: int = 15
    num_envs: int = 64
    num_steps: int = 32  # env steps per env per update
    total_steps: int = 200_000  # env transitions
    learning_rate: float = 3e-4
    anneal_lr: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_eps: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    update_epochs: int = 4
    num_minibatches: int = 4
    reward_scale: float = 0.1  # rewards enter the loss scaled (Eq. 1 rewards are tens of steps)
    hidden: int = 64
    max_rounds: int = 500
    maze_bank: int = 256  # pre-generated mazes the resets draw from
    gymnax: bool = False  # step through GymnaxExploration instead of ExplorationEnv

    @property
    def num_updates(self) -> int:
        return max(1, self.total_steps // (self.num_envs * self.num_steps))

    @property
    def minibatch_size(self) -> int:
        return self.num_envs * self.num_steps // self.num_minibatches


class ActorCritic(nn.Module):
    """A shared per-cluster MLP: obs float32[..., 25, F] -> (logits float32[..., 25], value
    float32[...]); the value reads the mean of the cluster embeddings."""

    hidden: int = 64

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = nn.relu(nn.LayerNorm()(nn.Dense(self.hidden)(obs)))
        x = nn.relu(nn.Dense(self.hidden)(x))
        logits = nn.Dense(1, kernel_init=nn.initializers.orthogonal(0.01))(x)[..., 0]
        v = nn.relu(nn.Dense(self.hidden)(x.mean(axis=-2)))
        value = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))(v)[..., 0]
        return logits, value


def masked_logits(logits: jax.Array, mask: jax.Array) -> jax.Array:
    """Logits of the frontier clusters only (all clusters where the mask is empty: a dead end,
    which only a maze truncation or a new maze can leave behind)."""
    mask = mask | ~mask.any(axis=-1, keepdims=True)
    return jnp.where(mask, logits, -1e9)


class Transition(NamedTuple):
    obs: jax.Array
    mask: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array  # V(s)
    reward: jax.Array
    next_value: jax.Array  # V(s'), s' the state the step reached (``info["final_observation"]``)
    terminated: jax.Array  # s' is terminal: worth 0
    done: jax.Array  # the episode ended (terminated or truncated): the advantages stop here
    maze_done: jax.Array
    maze_return: jax.Array


def gae(traj: Transition, gamma: float, gae_lambda: float, reward_scale: float = 1.0):
    """Generalised advantage estimates and value targets, float32[T, ...] each, of a trajectory
    (leading axis time, ``traj.reward`` scaled by ``reward_scale``).

        delta_t = r_t + gamma (1 - terminated_t) V(s'_t) - V(s_t)
        A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}

    A truncation (the round limit) is not a terminal state: it bootstraps from the value of the
    state it reached, ``V(s'_t)``, the env's ``final_observation`` (the next observation is the
    new maze's first), and only the recursion stops there. A termination bootstraps nothing."""

    def body(advantage, t):
        not_terminal = 1.0 - t.terminated.astype(jnp.float32)
        delta = reward_scale * t.reward + gamma * not_terminal * t.next_value - t.value
        advantage = delta + gamma * gae_lambda * (1.0 - t.done.astype(jnp.float32)) * advantage
        return advantage, advantage

    _, advantages = jax.lax.scan(body, jnp.zeros_like(traj.value[0]), traj, reverse=True)
    return advantages, advantages + traj.value


def ppo_loss(apply_fn, params, batch: Transition, advantages, targets, clip_eps, vf_coef, ent_coef):
    """Clipped PPO: ``(loss, (actor, critic, entropy))`` of a minibatch. ``apply_fn(params, obs)``
    gives (logits, value); the logits are masked to the frontier clusters, the advantages
    normalised over the minibatch, the value loss clipped around the collected values."""
    logits, value = apply_fn(params, batch.obs)
    logp_all = jax.nn.log_softmax(masked_logits(logits, batch.mask))
    log_prob = jnp.take_along_axis(logp_all, batch.action[:, None], axis=-1)[:, 0]
    ratio = jnp.exp(log_prob - batch.log_prob)
    adv = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    actor = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps) * adv).mean()
    v_clipped = batch.value + jnp.clip(value - batch.value, -clip_eps, clip_eps)
    critic = 0.5 * jnp.maximum((value - targets) ** 2, (v_clipped - targets) ** 2).mean()
    probs = jnp.exp(logp_all)
    entropy = -jnp.sum(jnp.where(probs > 0, probs * logp_all, 0.0), axis=-1).mean()
    return actor + vf_coef * critic - ent_coef * entropy, (actor, critic, entropy)


class RunnerState(NamedTuple):
    train_state: Any  # (params, opt_state)
    env_state: Any
    obs: jax.Array
    key: jax.Array
    update: jax.Array


def make_env(config: PPOConfig):
    """The environment, its params (maze bank, charged relocation) and ``mask_of(state)``."""
    env = ExplorationEnv(EnvConfig(size=config.size, observation="features"))
    params = EnvParams(max_rounds=config.max_rounds, charge_relocation=True)
    params = env.params_with_maze_bank(jax.random.key(2**20 + config.size), config.maze_bank, params)
    if config.gymnax:
        from mars_jax.adapters.gymnax import GymnaxExploration

        return GymnaxExploration(env), env, params
    return env, env, params


def make_train(config: PPOConfig):
    """``(init(key) -> RunnerState, update(RunnerState) -> (RunnerState, metrics))`` and a pure
    ``train(key)`` that scans ``update`` ``config.num_updates`` times."""
    step_env, env, env_params = make_env(config)
    network = ActorCritic(config.hidden)
    schedule = (
        optax.linear_schedule(
            config.learning_rate, 0.0, config.num_updates * config.update_epochs * config.num_minibatches
        )
        if config.anneal_lr
        else config.learning_rate
    )
    tx = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(schedule, eps=1e-5))

    def env_step(key, state, action):
        out = step_env.step(key, state, action, env_params)
        obs, state, reward, done, info = (*out[:3], out[3] | out[4], out[5]) if len(out) == 6 else out
        return obs, state, reward, done, info

    def init(key: jax.Array) -> RunnerState:
        k_net, k_env, key = jax.random.split(key, 3)
        obs, env_state = jax.vmap(step_env.reset, in_axes=(0, None))(
            jax.random.split(k_env, config.num_envs), env_params
        )
        params = network.init(k_net, obs[:1])
        return RunnerState((params, tx.init(params)), env_state, obs, key, jnp.int32(0))

    def collect(runner: RunnerState, _):
        (params, _), env_state, obs, key, _ = runner
        key, k_act, k_step = jax.random.split(key, 3)
        mask = env.frontier_mask(env_state)[:, 0]
        logits, value = network.apply(params, obs)
        logits = masked_logits(logits, mask)
        action = jax.random.categorical(k_act, logits)
        log_prob = jax.nn.log_softmax(logits)[jnp.arange(config.num_envs), action]
        obs2, env_state, reward, done, info = jax.vmap(env_step)(
            jax.random.split(k_step, config.num_envs), env_state, action
        )
        _, next_value = network.apply(params, info["final_observation"])  # V(s'), before any reset
        t = Transition(
            obs, mask, action, log_prob, value, reward, next_value, info["terminated"], done,
            info["maze_done"], info["metrics"].reward[:, 0],
        )  # fmt: skip
        return runner._replace(env_state=env_state, obs=obs2, key=key), t

    def loss_fn(params, batch: Transition, advantages, targets):
        c = config
        return ppo_loss(network.apply, params, batch, advantages, targets, c.clip_eps, c.vf_coef, c.ent_coef)

    def update(runner: RunnerState, _=None):
        runner, traj = jax.lax.scan(collect, runner, None, config.num_steps)
        (params, opt_state), key = runner.train_state, runner.key
        advantages, targets = gae(traj, config.gamma, config.gae_lambda, config.reward_scale)

        def epoch(carry, k):
            params, opt_state = carry
            n = config.num_envs * config.num_steps
            perm = jax.random.permutation(k, n)
            flat = jax.tree_util.tree_map(lambda x: x.reshape(n, *x.shape[2:]), (traj, advantages, targets))
            mbs = jax.tree_util.tree_map(
                lambda x: x[perm].reshape(config.num_minibatches, config.minibatch_size, *x.shape[1:]), flat
            )

            def minibatch(carry, mb):
                params, opt_state = carry
                (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, *mb)
                updates, opt_state = tx.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state), (loss, *aux)

            return jax.lax.scan(minibatch, (params, opt_state), mbs)

        key, k_epochs = jax.random.split(key)
        (params, opt_state), losses = jax.lax.scan(
            epoch, (params, opt_state), jax.random.split(k_epochs, config.update_epochs)
        )
        ended = traj.maze_done.astype(jnp.float32)
        metrics = {
            "env_steps": (runner.update + 1) * config.num_envs * config.num_steps,
            "reward_per_step": traj.reward.mean(),
            "mazes": ended.sum(),
            "maze_return": (traj.maze_return * ended).sum() / jnp.maximum(ended.sum(), 1.0),
            "loss": losses[0].mean(),
            "entropy": losses[3].mean(),
        }
        runner = runner._replace(train_state=(params, opt_state), key=key, update=runner.update + 1)
        return runner, metrics

    def train(key: jax.Array):
        return jax.lax.scan(update, init(key), None, config.num_updates)

    return init, update, train


def ppo_policy(config: PPOConfig, params: Any, env: SwarmEnv) -> policies.Policy:
    """Deploy: the argmax of the masked logits (``GREEDY`` at a dead end)."""
    network = ActorCritic(config.hidden)

    def policy(obs: jax.Array, state) -> jax.Array:
        logits, _ = network.apply(params, obs)
        return policies.masked_argmax(logits, env.frontier_mask(state), GREEDY)

    return policy


def score(config: PPOConfig, params: Any, key: jax.Array, episodes: int) -> dict[str, float]:
    """rl-1 (the PPO policy with Algorithm 1's fallbacks), greedy-1 and always-own-cluster on
    the same unseen mazes: mean total reward and the ratios to greedy-1."""
    one = SwarmEnv(EnvConfig(size=config.size, observation="features"))
    systems = {
        "greedy-1": (one, policies.greedy_policy),
        "ppo-1": (one, ppo_policy(config, params, one)),
        "own-cluster-1": (one, policies.own_cluster(one)),
    }
    res = evaluation.run_systems(systems, key, episodes, EnvParams(max_rounds=40 * config.size))
    out = {f"{k}/reward": float(np.mean(v["reward"])) for k, v in res.items()}
    for k in ("ppo-1", "own-cluster-1"):
        out[f"{k}/greedy reward"] = out[f"{k}/reward"] / out["greedy-1/reward"]
    return out


def plot(rows: list[dict], path: Path, title: str) -> None:
    """The learning curve of the log rows (``plots.learning_curve``)."""
    from mars_jax.evaluate import plots

    panels = [
        ("maze_return", "return of the mazes that ended (Eq. 1)"),
        ("reward_per_step", "reward per step"),
        ("entropy", "policy entropy"),
    ]
    plots.learning_curve(rows, panels, path, title, x_scale=1e3, x_label="env steps (thousands)")


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``."""
    p = argparse.ArgumentParser(prog="examples/ppo.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=15)
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--num-steps", type=int, default=32, help="steps per env per update")
    p.add_argument("--total-steps", type=float, default=200_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--log-every", type=int, default=10, help="updates per jitted chunk (one line each)")
    p.add_argument("--eval-episodes", type=int, default=32)
    p.add_argument("--gymnax", action="store_true", help="step through the gymnax adapter")
    p.add_argument("--out", default="runs/ppo", help="output directory (must be new or empty)")
    p.add_argument("--overwrite", action="store_true")
    return p


def check_args(args: argparse.Namespace) -> bool:
    """Whether ``args`` are good; the first problem is printed as a usage error."""
    problems = [
        (args.size < 15, f"--size must be >= 15, got {args.size}"),
        (args.num_envs < 1 or args.num_steps < 1, "--num-envs and --num-steps must be >= 1"),
        (args.total_steps < args.num_envs * args.num_steps, "--total-steps must cover one update"),
        (args.log_every < 1 or args.eval_episodes < 1, "--log-every and --eval-episodes must be >= 1"),
    ]
    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        problems.append((True, f"{out} holds results; pass --overwrite or another --out"))
    for bad, message in problems:
        if bad:
            print(f"ppo.py: error: {message}", file=sys.stderr)
            return False
    if args.num_envs * args.num_steps % 4:
        print(
            "ppo.py: error: --num-envs x --num-steps must be a multiple of 4 (minibatches)", file=sys.stderr
        )
        return False
    return True


def log_row(runner: Any, m: dict, start: float) -> dict:
    """The log row of a chunk of updates (``m``: its metrics, on the host)."""
    ended = m["mazes"].sum()
    row = {
        "update": int(runner.update),
        "env_steps": int(m["env_steps"][-1]),
        "wall_s": round(time.perf_counter() - start, 1),
        "reward_per_step": float(m["reward_per_step"].mean()),
        "maze_return": float((m["maze_return"] * m["mazes"]).sum() / max(ended, 1)),
        "mazes": int(ended),
        "loss": float(m["loss"].mean()),
        "entropy": float(m["entropy"].mean()),
    }
    return row


def train_loop(config: PPOConfig, runner: Any, chunk, start: float) -> tuple[Any, list[dict]]:
    """Run ``chunk`` (jitted updates) until the config's updates are done or the user interrupts:
    (the runner state, the log rows)."""
    rows = []
    try:
        while int(runner.update) < config.num_updates:
            runner, m = chunk(runner)
            row = log_row(runner, jax.device_get(m), start)
            rows.append(row)
            print(
                f"update {row['update']:5d}  steps {row['env_steps']:8d}  {row['wall_s']:7.1f}s  "
                f"reward/step {row['reward_per_step']:6.2f}  maze return {row['maze_return']:8.1f} "
                f"({row['mazes']} mazes)  entropy {row['entropy']:.2f}",
                flush=True,
            )
    except KeyboardInterrupt:
        print("interrupted: scoring the policy so far", file=sys.stderr)
    return runner, rows


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not check_args(args):
        return 2
    out = Path(args.out)
    config = PPOConfig(
        size=args.size,
        num_envs=args.num_envs,
        num_steps=args.num_steps,
        total_steps=int(args.total_steps),
        gymnax=args.gymnax,
    )
    out.mkdir(parents=True, exist_ok=True)
    init, update, _ = make_train(config)
    chunk = jax.jit(lambda r: jax.lax.scan(update, r, None, args.log_every))
    key, k_eval = jax.random.split(jax.random.key(args.seed))
    runner = jax.jit(init)(key)
    start = time.perf_counter()
    print(
        f"PPO at {config.size}x{config.size}: {config.num_updates} updates of "
        f"{config.num_envs} envs x {config.num_steps} steps"
    )
    runner, rows = train_loop(config, runner, chunk, start)
    (out / "metrics.json").write_text(json.dumps(rows, indent=1) + "\n")
    if rows:
        plot(rows, out / "learning_curve.png", f"PPO, {config.size}x{config.size}, {config.num_envs} envs")
    report = score(config, runner.train_state[0], k_eval, args.eval_episodes)
    report.update(config=dataclasses.asdict(config), wall_s=round(time.perf_counter() - start, 1))
    (out / "eval.json").write_text(json.dumps(report, indent=1) + "\n")
    print(
        f"unseen {config.size}x{config.size} mazes ({args.eval_episodes}): ppo-1 / greedy-1 "
        f"{report['ppo-1/greedy reward']:.3f}, "
        f"own-cluster-1 / greedy-1 {report['own-cluster-1/greedy reward']:.3f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
