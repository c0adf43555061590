"""Parameter-shared IPPO on the swarm through JaxMARL's interface, in the JaxMARL baselines'
style: a worked example of training your own multi-agent code on ``JaxMARLSwarm``.

    python examples/ippo.py                                  # 15x15, k = 5: about a minute on 2 CPU cores
    python examples/ippo.py --size 50 --total-steps 400000   # 50x50, k = 5

What it uses: ``JaxMARLSwarm`` (``mars_jax.adapters.jaxmarl``) under JaxMARL's ``LogWrapper``,
``jax.vmap`` of ``reset`` and ``step`` over ``--num-envs`` envs, the ``"team"`` observation (25
clusters x 16 numbers: the planner's features and what the agent's teammate table says near each
cluster) with ``sharing="intents"`` (positions and goals exchanged at rendez-vous), and
``get_avail_actions`` to mask the policy's logits. As JaxMARL's IPPO does, ``batchify`` stacks the
agents' values agent-major into ``NUM_ACTORS = num_agents x num_envs`` rows, one network acts for
every agent, infos are reshaped to ``NUM_ACTORS``, and GAE and clipped-PPO epochs run under ``jit``
in a pure ``train(key)`` built from ``lax.scan`` (``make_train``).

The script runs the update in jitted chunks so it can print progress, then writes
``--out``/``metrics.json``, ``learning_curve.png`` and ``eval.json``: the policy (argmax of the
masked logits) as ``ippo-k`` beside greedy-k (the default maps) and coord-greedy-k (the same
information) on unseen mazes, with eval.py's swarm metrics (total steps, makespan, overlap, the
paper's reward).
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

from mars_jax.envs import observations, policies, swarm_mdp  # noqa: E402
from mars_jax.envs.base import GREEDY  # noqa: E402
from mars_jax.envs.swarm import SwarmEnv  # noqa: E402
from mars_jax.envs.types import EnvConfig, EnvParams  # noqa: E402
from mars_jax.evaluate import evaluation


@dataclasses.dataclass(frozen=True)
class IPPOConfig:
    size: int = 15
    num_agents: int = 5
    num_envs: int = 16
    num_steps: int = 16  # rounds per env per update
    total_steps: int = 40_000  # agent transitions (rounds x envs x agents)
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
    reward_scale: float = 0.1  # Eq. 1 rewards are tens of steps
    hidden: int = 64
    observation: str = "team"
    sharing: str = "intents"
    max_rounds: int = 600  # a maze's round limit (main: 40 x size, eval.py's)

    @property
    def num_actors(self) -> int:
        return self.num_agents * self.num_envs

    @property
    def num_updates(self) -> int:
        return max(1, self.total_steps // (self.num_actors * self.num_steps))

    @property
    def minibatch_size(self) -> int:
        return self.num_actors * self.num_steps // self.num_minibatches


class ActorCritic(nn.Module):
    """A per-cluster MLP shared by the clusters: obs float32[..., 25, F] -> (logits
    float32[..., 25], value float32[...]); the value reads the mean of the cluster embeddings."""

    hidden: int = 64

    @nn.compact
    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        x = nn.relu(nn.LayerNorm()(nn.Dense(self.hidden)(obs)))
        x = nn.relu(nn.Dense(self.hidden)(x))
        logits = nn.Dense(1, kernel_init=nn.initializers.orthogonal(0.01))(x)[..., 0]
        v = nn.relu(nn.Dense(self.hidden)(x.mean(axis=-2)))
        value = nn.Dense(1, kernel_init=nn.initializers.orthogonal(1.0))(v)[..., 0]
        return logits, value


def batchify(x: dict, agents: list[str], num_actors: int) -> jax.Array:
    """Agent-major rows: ``[x[agent_0] (envs), x[agent_1] (envs), ...]`` -> [num_actors, ...]."""
    stacked = jnp.stack([x[a] for a in agents])
    return stacked.reshape((num_actors, *stacked.shape[2:]))


def unbatchify(x: jax.Array, agents: list[str], num_envs: int) -> dict:
    """The inverse of ``batchify``: [num_actors, ...] -> {agent: [num_envs, ...]}."""
    x = x.reshape((len(agents), num_envs, *x.shape[1:]))
    return {a: x[i] for i, a in enumerate(agents)}


def masked_logits(logits: jax.Array, avail: jax.Array) -> jax.Array:
    """Logits of the available actions only (``get_avail_actions``: never empty)."""
    return jnp.where(avail, logits, -1e9)


class Transition(NamedTuple):
    obs: jax.Array
    avail: jax.Array
    action: jax.Array
    log_prob: jax.Array
    value: jax.Array
    reward: jax.Array
    done: jax.Array
    info: dict


def gae(traj: Transition, last_value: jax.Array, gamma: float, gae_lambda: float, reward_scale: float):
    """JaxMARL IPPO's advantages and value targets, float32[T, NUM_ACTORS]: ``done`` (the maze
    ended, the next observation a new maze's) cuts the bootstrap; ``last_value`` is V of the
    observation after the rollout. As in JaxMARL's IPPO a truncation (the round limit, 40 L
    rounds: rare once the policy explores) is treated as an end; ``examples/ppo.py`` shows the
    bootstrap from the final observation that keeps them apart."""

    def body(carry, t):
        advantage, next_value = carry
        not_done = 1.0 - t.done.astype(jnp.float32)
        delta = reward_scale * t.reward + gamma * next_value * not_done - t.value
        advantage = delta + gamma * gae_lambda * not_done * advantage
        return (advantage, t.value), advantage

    init = (jnp.zeros_like(last_value), last_value)
    _, advantages = jax.lax.scan(body, init, traj, reverse=True)
    return advantages, advantages + traj.value


def ppo_loss(apply_fn, params, batch: Transition, advantages, targets, c: IPPOConfig):
    logits, value = apply_fn(params, batch.obs)
    logp_all = jax.nn.log_softmax(masked_logits(logits, batch.avail))
    log_prob = jnp.take_along_axis(logp_all, batch.action[:, None], axis=-1)[:, 0]
    ratio = jnp.exp(log_prob - batch.log_prob)
    adv = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    actor = -jnp.minimum(ratio * adv, jnp.clip(ratio, 1 - c.clip_eps, 1 + c.clip_eps) * adv).mean()
    v_clipped = batch.value + jnp.clip(value - batch.value, -c.clip_eps, c.clip_eps)
    critic = 0.5 * jnp.maximum((value - targets) ** 2, (v_clipped - targets) ** 2).mean()
    probs = jnp.exp(logp_all)
    entropy = -jnp.sum(jnp.where(probs > 0, probs * logp_all, 0.0), axis=-1).mean()
    return actor + c.vf_coef * critic - c.ent_coef * entropy, (actor, critic, entropy)


class RunnerState(NamedTuple):
    train_state: Any  # (params, opt_state)
    env_state: Any
    obs: dict
    key: jax.Array
    update: jax.Array


def make_env(config: IPPOConfig):
    """``LogWrapper(JaxMARLSwarm(...))`` of the config."""
    from jaxmarl.wrappers.baselines import LogWrapper

    from mars_jax.adapters.jaxmarl import JaxMARLSwarm

    return LogWrapper(
        JaxMARLSwarm(
            size=config.size,
            num_agents=config.num_agents,
            observation=config.observation,
            sharing=config.sharing,
            max_rounds=config.max_rounds,
        )
    )


def make_train(config: IPPOConfig):
    """``(init(key) -> RunnerState, update(RunnerState) -> (RunnerState, metrics))`` and a pure
    ``train(key)`` that scans ``update`` ``config.num_updates`` times."""
    env = make_env(config)
    agents, n_envs, n_actors = env.agents, config.num_envs, config.num_actors
    network = ActorCritic(config.hidden)
    steps = config.num_updates * config.update_epochs * config.num_minibatches
    lr = optax.linear_schedule(config.learning_rate, 0.0, steps) if config.anneal_lr else config.learning_rate
    tx = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(lr, eps=1e-5))

    def init(key: jax.Array) -> RunnerState:
        k_net, k_env, key = jax.random.split(key, 3)
        obs, env_state = jax.vmap(env.reset)(jax.random.split(k_env, n_envs))
        params = network.init(k_net, batchify(obs, agents, n_actors)[:1])
        return RunnerState((params, tx.init(params)), env_state, obs, key, jnp.int32(0))

    def collect(runner: RunnerState, _):
        (params, _), env_state, obs, key, _ = runner
        key, k_act, k_step = jax.random.split(key, 3)
        obs_batch = batchify(obs, agents, n_actors)
        avail = batchify(jax.vmap(env.get_avail_actions)(env_state.env_state), agents, n_actors)
        logits, value = network.apply(params, obs_batch)
        logits = masked_logits(logits, avail)
        action = jax.random.categorical(k_act, logits)
        log_prob = jnp.take_along_axis(jax.nn.log_softmax(logits), action[:, None], axis=-1)[:, 0]
        actions = unbatchify(action, agents, n_envs)
        obs2, env_state, reward, done, info = jax.vmap(env.step)(
            jax.random.split(k_step, n_envs), env_state, actions
        )
        info = jax.tree_util.tree_map(lambda x: x.reshape((n_actors,)), info)
        t = Transition(
            obs_batch, avail, action, log_prob, value,
            batchify(reward, agents, n_actors), batchify(done, agents, n_actors), info,
        )  # fmt: skip
        return runner._replace(env_state=env_state, obs=obs2, key=key), t

    def update(runner: RunnerState, _=None):
        runner, traj = jax.lax.scan(collect, runner, None, config.num_steps)
        (params, opt_state), key = runner.train_state, runner.key
        _, last_value = network.apply(params, batchify(runner.obs, agents, n_actors))
        advantages, targets = gae(traj, last_value, config.gamma, config.gae_lambda, config.reward_scale)

        def epoch(carry, k):
            n = n_actors * config.num_steps
            perm = jax.random.permutation(k, n)
            data = (traj._replace(info={}), advantages, targets)
            flat = jax.tree_util.tree_map(lambda x: x.reshape(n, *x.shape[2:]), data)
            mbs = jax.tree_util.tree_map(
                lambda x: x[perm].reshape(config.num_minibatches, config.minibatch_size, *x.shape[1:]), flat
            )

            def minibatch(carry, mb):
                params, opt_state = carry
                loss = lambda p: ppo_loss(network.apply, p, *mb, config)  # noqa: E731
                (value, aux), grads = jax.value_and_grad(loss, has_aux=True)(params)
                updates, opt_state = tx.update(grads, opt_state, params)
                return (optax.apply_updates(params, updates), opt_state), (value, *aux)

            return jax.lax.scan(minibatch, carry, mbs)

        key, k_epochs = jax.random.split(key)
        (params, opt_state), losses = jax.lax.scan(
            epoch, (params, opt_state), jax.random.split(k_epochs, config.update_epochs)
        )
        ended = traj.info["returned_episode"].astype(jnp.float32)  # [T, NUM_ACTORS]
        metrics = {
            "env_steps": (runner.update + 1) * n_actors * config.num_steps,
            "reward_per_step": traj.reward.mean(),
            "episodes": ended.sum() / config.num_agents,
            "episode_return": (traj.info["returned_episode_returns"] * ended).sum()
            / jnp.maximum(ended.sum(), 1),
            "makespan": (traj.info["makespan"] * ended).sum() / jnp.maximum(ended.sum(), 1),
            "loss": losses[0].mean(),
            "entropy": losses[3].mean(),
        }
        runner = runner._replace(train_state=(params, opt_state), key=key, update=runner.update + 1)
        return runner, metrics

    def train(key: jax.Array):
        return jax.lax.scan(update, init(key), None, config.num_updates)

    return init, update, train


def ippo_policy(config: IPPOConfig, params: Any, env: SwarmEnv) -> policies.Policy:
    """Deploy in ``SwarmEnv``: each agent's argmax of its masked logits (``GREEDY`` at a dead end)."""
    network = ActorCritic(config.hidden)
    cfg = env.cfg

    def policy(obs: jax.Array, state) -> jax.Array:
        logits, _ = network.apply(params, observations.network_input(cfg.observation, obs, cfg.path_bound))
        plan = state.plan if state.plan is not None else env.local_plans(state)
        mask = swarm_mdp.decision_mask(plan, cfg.own_cluster)
        return jnp.where(plan.dead_end, GREEDY, policies.masked_argmax(logits, mask, GREEDY))

    return policy


def score(config: IPPOConfig, params: Any, key: jax.Array, episodes: int) -> dict:
    """ippo-k, greedy-k (the default maps) and coord-greedy-k (the policy's sharing option) on the same
    unseen mazes: eval.py's swarm metrics per system, and steps and makespan over greedy-k's."""
    k, size = config.num_agents, config.size
    base = dict(size=size, num_agents=k, observation=config.observation, train=False)
    spec = SwarmEnv(EnvConfig(**base))
    shared = SwarmEnv(EnvConfig(**base, sharing=config.sharing))
    systems = {
        f"greedy-{k}": (spec, policies.greedy_policy),
        f"coord-greedy-{k}": (shared, policies.coordinated(shared)),
        f"ippo-{k}": (shared, ippo_policy(config, params, shared)),
    }
    res = evaluation.run_systems(systems, key, episodes, EnvParams(max_rounds=40 * size))
    out = {}
    for name, m in res.items():
        out[name] = {
            metric: float(np.mean(m[metric])) for metric in ("steps", "makespan", "overlap", "reward")
        }
    for row in out.values():
        for metric in ("steps", "makespan"):
            row[f"{metric}_vs_greedy"] = row[metric] / out[f"greedy-{k}"][metric]
    return out


def plot(rows: list[dict], path: Path, title: str) -> None:
    """The learning curve of the log rows (``plots.learning_curve``)."""
    from mars_jax.evaluate import plots

    panels = [
        ("episode_return", "an agent's return per maze (Eq. 1)"),
        ("makespan", "makespan of the mazes that ended"),
        ("entropy", "policy entropy"),
    ]
    plots.learning_curve(rows, panels, path, title, x_scale=1e3, x_label="agent transitions (thousands)")


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``."""
    p = argparse.ArgumentParser(prog="examples/ippo.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=15)
    p.add_argument("--num-agents", type=int, default=5)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--num-steps", type=int, default=16, help="rounds per env per update")
    p.add_argument("--total-steps", type=float, default=40_000, help="agent transitions")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--log-every", type=int, default=5, help="updates per jitted chunk (one line each)")
    p.add_argument("--eval-episodes", type=int, default=32)
    p.add_argument("--out", default="runs/ippo", help="output directory (must be new or empty)")
    p.add_argument("--overwrite", action="store_true")
    return p


def check_args(args: argparse.Namespace, c: IPPOConfig) -> bool:
    """Whether ``args`` are good (``c``: the default config, for its minibatches) and JaxMARL is
    installed; the first problem is printed as a usage error."""
    actors = args.num_agents * args.num_envs
    problems = [
        (args.size < 15, f"--size must be >= 15, got {args.size}"),
        (args.num_agents < 2, f"--num-agents must be >= 2 (a swarm), got {args.num_agents}"),
        (args.num_envs < 1 or args.num_steps < 1, "--num-envs and --num-steps must be >= 1"),
        (args.total_steps < actors * args.num_steps, "--total-steps must cover one update"),
        (args.log_every < 1 or args.eval_episodes < 1, "--log-every and --eval-episodes must be >= 1"),
        (actors * args.num_steps % c.num_minibatches, "agents x envs x steps must be a multiple of 4"),
    ]  # fmt: skip
    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        problems.append((True, f"{out} holds results; pass --overwrite or another --out"))
    for bad, message in problems:
        if bad:
            print(f"ippo.py: error: {message}", file=sys.stderr)
            return False
    try:
        import jaxmarl  # noqa: F401
    except ImportError:
        print("ippo.py: error: jaxmarl is not installed: pip install -e '.[jaxmarl]'", file=sys.stderr)
        return False
    return True


def log_row(runner: Any, m: dict, start: float) -> dict:
    """The log row of a chunk of updates (``m``: its metrics, on the host)."""
    ended = m["episodes"].sum()
    return {
        "update": int(runner.update),
        "env_steps": int(m["env_steps"][-1]),
        "wall_s": round(time.perf_counter() - start, 1),
        "reward_per_step": float(m["reward_per_step"].mean()),
        "episode_return": float((m["episode_return"] * m["episodes"]).sum() / max(ended, 1)),
        "makespan": float((m["makespan"] * m["episodes"]).sum() / max(ended, 1)),
        "episodes": int(ended),
        "loss": float(m["loss"].mean()),
        "entropy": float(m["entropy"].mean()),
    }


def train_loop(config: IPPOConfig, runner: Any, chunk, start: float) -> tuple[Any, list[dict]]:
    """Run ``chunk`` (jitted updates) until the config's updates are done or the user interrupts:
    (the runner state, the log rows)."""
    rows = []
    try:
        while int(runner.update) < config.num_updates:
            runner, m = chunk(runner)
            row = log_row(runner, jax.device_get(m), start)
            rows.append(row)
            print(
                f"update {row['update']:5d}  transitions {row['env_steps']:8d}  {row['wall_s']:7.1f}s  "
                f"return {row['episode_return']:7.1f}  makespan {row['makespan']:6.1f} "
                f"({row['episodes']} mazes)  entropy {row['entropy']:.2f}",
                flush=True,
            )
    except KeyboardInterrupt:
        print("interrupted: scoring the policy so far", file=sys.stderr)
    return runner, rows


def print_report(config: IPPOConfig, report: dict, episodes: int) -> None:
    """A line per system of the final score on unseen mazes."""
    k = config.num_agents
    for name, row in report["systems"].items():
        print(
            f"unseen {config.size}x{config.size} mazes ({episodes}): {name:>15}  steps "
            f"{row['steps']:8.1f} ({row['steps_vs_greedy']:.3f} of greedy-{k})  makespan "
            f"{row['makespan']:7.1f} ({row['makespan_vs_greedy']:.3f})  overlap {row['overlap']:.3f}  "
            f"reward {row['reward']:8.1f}"
        )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    c = IPPOConfig()
    if not check_args(args, c):
        return 2
    out = Path(args.out)
    config = dataclasses.replace(
        c,
        size=args.size,
        num_agents=args.num_agents,
        num_envs=args.num_envs,
        num_steps=args.num_steps,
        total_steps=int(args.total_steps),
        max_rounds=40 * args.size,
    )
    out.mkdir(parents=True, exist_ok=True)
    init, update, _ = make_train(config)
    chunks = {}  # updates per jitted chunk -> its compiled scan (the last chunk may be shorter)

    def chunk(runner):
        n = min(args.log_every, config.num_updates - int(runner.update))
        if n not in chunks:
            chunks[n] = jax.jit(lambda r: jax.lax.scan(update, r, None, n))
        return chunks[n](runner)

    key, k_eval = jax.random.split(jax.random.key(args.seed))
    runner = jax.jit(init)(key)
    start = time.perf_counter()
    print(
        f"IPPO at {config.size}x{config.size}, k = {config.num_agents}: {config.num_updates} updates of "
        f"{config.num_envs} envs x {config.num_steps} rounds ({config.num_actors} actors)",
        flush=True,
    )
    runner, rows = train_loop(config, runner, chunk, start)
    (out / "metrics.json").write_text(json.dumps(rows, indent=1) + "\n")
    if rows:
        title = f"IPPO on JaxMARLSwarm, {config.size}x{config.size}, k = {config.num_agents}"
        plot(rows, out / "learning_curve.png", title)
    report = {"systems": score(config, runner.train_state[0], k_eval, args.eval_episodes)}
    report.update(config=dataclasses.asdict(config), wall_s=round(time.perf_counter() - start, 1))
    (out / "eval.json").write_text(json.dumps(report, indent=1) + "\n")
    print_report(config, report, args.eval_episodes)
    return 0


if __name__ == "__main__":
    sys.exit(main())
