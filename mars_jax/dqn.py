"""Double DQN against the batched ``ExplorationEnv``, end to end in ``jit`` (purejaxrl style).

``make_train(config)`` returns a pure ``train(key) -> (RunnerState, metrics)`` that runs every
iteration in one ``lax.scan``; ``jax.vmap(train)(keys)`` trains independent seeds at once. The
host loop of ``train.py`` uses the same pieces in chunks: ``make_init(config)`` and
``make_run(config, num_iterations)``.

One iteration: ``env_steps_per_iter`` batched env steps (``num_envs`` transitions each, epsilon-
greedy on the online network) into the replay buffer, then ``grad_steps_per_iter`` gradient steps
(once the buffer holds ``learning_starts`` transitions) on the Double DQN target

    y = reward_scale * r + gamma * (1 - terminal) * Q_target(s', argmax_a Q_online(s', a))

with the Huber loss and Adam; every ``target_period`` gradient steps the target moves to
``tau * online + (1 - tau) * target`` (``optax.incremental_update``).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import chex
import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax.sharding import Mesh

from mars_jax import networks, replay, sharding
from mars_jax.env import ExplorationEnv
from mars_jax.maze import MIN_SIZE
from mars_jax.types import EnvConfig, EnvParams, EnvState


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """Everything a training run depends on (the YAML files in ``configs/`` set these keys).

    Counts: ``total_steps`` env transitions in all (``num_envs`` per batched env step);
    ``epsilon_decay_steps`` env transitions of linear decay; ``learning_starts`` transitions in
    the buffer before the first gradient step; ``target_period`` gradient steps between target
    updates. A random (epsilon) action is drawn among the feasible clusters with probability
    ``explore_feasible`` and among all clusters otherwise (0 is the paper's plain epsilon-greedy).
    ``reward_scale`` multiplies rewards in the loss only (logged returns are unscaled).
    ``idle_reward`` is the training reward of a move of 0 steps (the goal is the agent's own
    cell; ``EnvParams.idle_reward``; 0 is the SPEC's literal Eq. 1).
    ``stagger`` starts each env's round counter at a random point below ``max_rounds``, so the
    first mazes end at different times instead of all together. Every ``eval_every`` iterations
    (0: never) ``train.py`` plays rl-1 (with the fallbacks) on ``eval_episodes`` validation mazes
    and exports the best parameters so far (model selection; the test mazes are other ones).
    """

    # environment
    size: int = 50
    width: int = 1
    thickness: int = 1
    loop_fraction: float = 0.0
    coverage: float = 0.8
    max_rounds: int = 500
    maze_bank: int = 1024
    idle_reward: float = 0.0
    # run length and batching
    num_envs: int = 512
    total_steps: int = 1_000_000
    env_steps_per_iter: int = 1
    grad_steps_per_iter: int = 2
    batch_size: int = 256
    buffer_size: int = 65_536
    learning_starts: int = 8_192
    # learning
    learning_rate: float = 3e-4
    max_grad_norm: float = 10.0
    gamma: float = 0.9
    reward_scale: float = 0.1
    huber_delta: float = 1.0
    tau: float = 1.0
    target_period: int = 200
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    epsilon_decay_steps: int = 400_000
    explore_feasible: float = 0.5
    stagger: bool = True
    # network
    features: tuple[int, ...] = (16, 32)
    strides: tuple[int, ...] = (1, 2)
    hidden: int = 0
    conv: str = "im2col"
    # host loop (train.py)
    seed: int = 0
    log_every: int = 20
    checkpoint_every: int = 100
    eval_every: int = 0
    eval_episodes: int = 32

    def __post_init__(self):
        for name in ("features", "strides"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        check_config(self)

    @property
    def steps_per_iter(self) -> int:
        return self.num_envs * self.env_steps_per_iter

    @property
    def num_iterations(self) -> int:
        return max(1, self.total_steps // self.steps_per_iter)

    def env_config(self) -> EnvConfig:
        return EnvConfig(size=self.size, width=self.width, thickness=self.thickness, num_agents=1, train=True)

    def network(self) -> networks.QNetwork:
        return networks.QNetwork(
            num_actions=self.env_config().num_actions,
            features=self.features,
            strides=self.strides,
            hidden=self.hidden,
            implementation=self.conv,
        )

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def check_config(c: DQNConfig) -> None:
    """Raise ``ValueError`` naming the first key whose value is out of range."""
    positive = (
        "num_envs total_steps env_steps_per_iter batch_size buffer_size maze_bank max_rounds "
        "target_period log_every checkpoint_every width thickness eval_episodes"
    ).split()
    for name in positive:
        v = getattr(c, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    non_negative = "grad_steps_per_iter learning_starts epsilon_decay_steps hidden seed eval_every".split()
    for name in non_negative:
        v = getattr(c, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
    if not isinstance(c.size, int) or c.size < MIN_SIZE:
        raise ValueError(f"size must be an integer >= {MIN_SIZE}, got {c.size!r}")
    ranges = {
        "loop_fraction": (0.0, 1.0),
        "coverage": (0.0, 1.0),
        "gamma": (0.0, 1.0),
        "tau": (0.0, 1.0),
        "epsilon_start": (0.0, 1.0),
        "epsilon_end": (0.0, 1.0),
        "explore_feasible": (0.0, 1.0),
        "idle_reward": (-1000.0, 0.0),
    }
    for name, (lo, hi) in ranges.items():
        v = getattr(c, name)
        if not isinstance(v, int | float) or isinstance(v, bool) or not lo <= v <= hi:
            raise ValueError(f"{name} must be a number in [{lo}, {hi}], got {v!r}")
    for name in ("learning_rate", "max_grad_norm", "reward_scale", "huber_delta"):
        v = getattr(c, name)
        if not isinstance(v, int | float) or isinstance(v, bool) or not v > 0:
            raise ValueError(f"{name} must be a positive number, got {v!r}")
    if c.tau == 0:
        raise ValueError("tau must be in (0, 1], got 0 (the target would never move)")
    if c.num_envs > c.buffer_size:
        raise ValueError(f"buffer_size ({c.buffer_size}) must hold one batch of num_envs ({c.num_envs})")
    if len(c.features) != len(c.strides) or not c.features:
        raise ValueError(f"features {c.features} and strides {c.strides} need the same, non-zero length")
    if any(not isinstance(f, int) or f < 1 for f in c.features + c.strides):
        raise ValueError(f"features and strides must be positive integers, got {c.features}, {c.strides}")
    if c.conv not in networks.IMPLEMENTATIONS:
        raise ValueError(f"conv must be one of {networks.IMPLEMENTATIONS}, got {c.conv!r}")
    EnvConfig(size=c.size, width=c.width, thickness=c.thickness)  # maze geometry checks


@struct.dataclass
class RunnerState:
    """All a run depends on: networks, optimiser, replay buffer, envs, PRNG key, counters."""

    params: Any
    target_params: Any
    opt_state: Any
    buffer: replay.Buffer
    env_state: EnvState
    obs: chex.Array  # int8[num_envs, 45, 45] current observations (codes)
    env_params: EnvParams
    key: chex.Array
    iteration: chex.Array  # int32
    env_steps: chex.Array  # int32 transitions collected
    grad_steps: chex.Array  # int32


def epsilon_schedule(config: DQNConfig) -> optax.Schedule:
    """Exploration rate as a function of env transitions collected."""
    return optax.linear_schedule(config.epsilon_start, config.epsilon_end, max(config.epsilon_decay_steps, 1))


def optimizer(config: DQNConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.learning_rate))


def double_dqn_targets(
    reward: jax.Array,
    terminal: jax.Array,
    q_next_online: jax.Array,
    q_next_target: jax.Array,
    gamma: float,
    reward_scale: float = 1.0,
) -> jax.Array:
    """float32[B]: reward_scale * r + gamma * (1 - terminal) * Q_target(s', argmax Q_online(s'))."""
    best = jnp.argmax(q_next_online, axis=-1)
    bootstrap = jnp.take_along_axis(q_next_target, best[:, None], axis=-1)[:, 0]
    return reward_scale * reward + gamma * (1.0 - terminal.astype(jnp.float32)) * bootstrap


def polyak(online: Any, target: Any, tau: float) -> Any:
    """target <- tau * online + (1 - tau) * target."""
    return optax.incremental_update(online, target, tau)


def make_env(config: DQNConfig) -> ExplorationEnv:
    return ExplorationEnv(config.env_config())


def make_init(config: DQNConfig) -> Callable[[jax.Array], RunnerState]:
    """``init(key)``: fresh networks, optimiser, an empty buffer and ``num_envs`` reset mazes."""
    env = make_env(config)
    net = config.network()
    tx = optimizer(config)
    w = env.cfg.window

    def init(key: jax.Array) -> RunnerState:
        k_bank, k_net, k_reset, k_stagger, k_run = jax.random.split(key, 5)
        env_params = env.default_params.replace(
            coverage=config.coverage,
            max_rounds=config.max_rounds,
            loop_fraction=config.loop_fraction,
            idle_reward=config.idle_reward,
        )
        env_params = env.params_with_maze_bank(k_bank, config.maze_bank, env_params)
        params = net.init(k_net, jnp.zeros((1, w, w, 4), jnp.float32))
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(k_reset, config.num_envs), env_params
        )
        # Staggered round counters: the first mazes are truncated at different times, so the
        # envs do not all restart together (a batch of identical maze ages skews the buffer).
        if config.stagger:
            offset = jax.random.randint(k_stagger, (config.num_envs,), 0, config.max_rounds)
            env_state = env_state.replace(round=offset.astype(jnp.int32))
        return RunnerState(
            params=params,
            target_params=params,
            opt_state=tx.init(params),
            buffer=replay.init(config.buffer_size, w),
            env_state=env_state,
            obs=networks.decode(obs),
            env_params=env_params,
            key=k_run,
            iteration=jnp.int32(0),
            env_steps=jnp.int32(0),
            grad_steps=jnp.int32(0),
        )

    return init


def make_iteration(
    config: DQNConfig, mesh: Mesh | None = None
) -> Callable[[RunnerState], tuple[RunnerState, dict]]:
    """One training iteration ``(state) -> (state, metrics)``; metrics are float32 scalars.

    With a ``mesh`` (``mars_jax.sharding``) the env batch and each sampled training batch are
    split over its devices (so the batch gradient is averaged across them)."""
    split = (
        (lambda x: x)
        if mesh is None
        else (lambda x: jax.lax.with_sharding_constraint(x, sharding.batched(mesh)))
    )
    env = make_env(config)
    net = config.network()
    tx = optimizer(config)
    eps_fn = epsilon_schedule(config)
    n, a_dim = config.num_envs, env.cfg.num_actions

    def env_step(rs: RunnerState, _):
        key, k_explore, k_random, k_feasible, k_kind, k_env = jax.random.split(rs.key, 6)
        q = net.apply(rs.params, networks.encode(rs.obs))
        eps = eps_fn(rs.env_steps)
        explore = jax.random.uniform(k_explore, (n,)) < eps
        random_action = jax.random.randint(k_random, (n,), 0, a_dim)
        if config.explore_feasible > 0:
            mask = jax.vmap(env.action_mask)(rs.env_state)[:, 0]  # bool[n, A]
            logits = jnp.where(mask, 0.0, -jnp.inf)
            feasible_action = jax.random.categorical(
                k_feasible, jnp.where(mask.any(-1, keepdims=True), logits, 0.0)
            )
            pick_feasible = jax.random.uniform(k_kind, (n,)) < config.explore_feasible
            random_action = jnp.where(pick_feasible, feasible_action, random_action)
        action = jnp.where(explore, random_action, jnp.argmax(q, -1))
        obs, env_state, reward, _, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k_env, n), rs.env_state, action, rs.env_params
        )
        transition = replay.Transition(
            obs=rs.obs,
            action=action.astype(jnp.int32),
            reward=reward,
            next_obs=networks.decode(info["final_observation"]),
            terminal=info["terminated"],
        )
        done = info["maze_done"].astype(jnp.float32)
        stats = {
            "reward": reward.mean(),
            "infeasible": 1.0 - info["feasible"].astype(jnp.float32).mean(),
            "idle": info["idle"].astype(jnp.float32).mean(),
            "dead_end": info["dead_end"].astype(jnp.float32).mean(),
            "mazes": done.sum(),
            "maze_return": (done * info["metrics"].reward[:, 0]).sum(),
            "maze_coverage": (done * info["coverage"]).sum(),
            "maze_decisions": (done * info["metrics"].decisions[:, 0]).sum(),
            "epsilon": eps,
        }
        rs = rs.replace(
            buffer=replay.add(rs.buffer, transition),
            env_state=split(env_state),
            obs=split(networks.decode(obs)),
            key=key,
            env_steps=rs.env_steps + n,
        )
        return rs, stats

    def loss_fn(params, target_params, batch: replay.Transition):
        q = net.apply(params, networks.encode(batch.obs))
        q_taken = jnp.take_along_axis(q, batch.action[:, None], axis=-1)[:, 0]
        next_obs = networks.encode(batch.next_obs)
        y = double_dqn_targets(
            batch.reward,
            batch.terminal,
            net.apply(params, next_obs),
            net.apply(target_params, next_obs),
            config.gamma,
            config.reward_scale,
        )
        y = jax.lax.stop_gradient(y)
        loss = optax.huber_loss(q_taken, y, delta=config.huber_delta).mean()
        return loss, q_taken.mean()

    def grad_step(rs: RunnerState, _):
        key, k_sample = jax.random.split(rs.key)
        batch = split(replay.sample(rs.buffer, k_sample, config.batch_size))
        (loss, q_mean), grads = jax.value_and_grad(loss_fn, has_aux=True)(rs.params, rs.target_params, batch)
        updates, opt_state = tx.update(grads, rs.opt_state, rs.params)
        params = optax.apply_updates(rs.params, updates)
        grad_steps = rs.grad_steps + 1
        due = grad_steps % config.target_period == 0
        moved = polyak(params, rs.target_params, config.tau)
        target = jax.tree_util.tree_map(lambda m, t: jnp.where(due, m, t), moved, rs.target_params)
        rs = rs.replace(
            params=params, target_params=target, opt_state=opt_state, key=key, grad_steps=grad_steps
        )
        return rs, {"loss": loss, "q": q_mean}

    def learn(rs: RunnerState):
        rs, out = jax.lax.scan(grad_step, rs, None, config.grad_steps_per_iter)
        return rs, {**jax.tree_util.tree_map(jnp.mean, out), "learned": jnp.float32(1.0)}

    def skip(rs: RunnerState):
        return rs, {"loss": jnp.float32(jnp.nan), "q": jnp.float32(jnp.nan), "learned": jnp.float32(0.0)}

    def iteration(rs: RunnerState):
        rs, stats = jax.lax.scan(env_step, rs, None, config.env_steps_per_iter)
        stats = {k: (v.sum() if k.startswith("maze") else v.mean()) for k, v in stats.items()}
        if config.grad_steps_per_iter:
            rs, learned = jax.lax.cond(rs.buffer.size >= config.learning_starts, learn, skip, rs)
        else:
            rs, learned = skip(rs)
        rs = rs.replace(iteration=rs.iteration + 1)
        finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(rs.params)]))
        return rs, {**stats, **learned, "params_finite": finite.astype(jnp.float32)}

    return iteration


def make_run(
    config: DQNConfig, num_iterations: int, mesh: Mesh | None = None
) -> Callable[[RunnerState], tuple[RunnerState, dict]]:
    """``run(state) -> (state, metrics)``: ``num_iterations`` iterations in one ``lax.scan``;
    metrics are float32[num_iterations] per key."""
    iteration = make_iteration(config, mesh)

    def run(rs: RunnerState):
        return jax.lax.scan(lambda s, _: iteration(s), rs, None, num_iterations)

    return run


def make_train(config: DQNConfig) -> Callable[[jax.Array], tuple[RunnerState, dict]]:
    """A pure ``train(key) -> (final RunnerState, per-iteration metrics)`` of the whole run."""
    init = make_init(config)
    run = make_run(config, config.num_iterations)

    def train(key: jax.Array):
        return run(init(key))

    return train


# Keys read only by the host loop: the compiled functions do not depend on them.
HOST_KEYS = ("total_steps", "seed", "log_every", "checkpoint_every", "eval_every", "eval_episodes")


def _traced_part(config: DQNConfig) -> DQNConfig:
    return dataclasses.replace(config, **{k: DQNConfig.__dataclass_fields__[k].default for k in HOST_KEYS})


def state_shardings(config: DQNConfig, mesh: Mesh) -> RunnerState:
    """Where each part of a run's state lives on ``mesh`` (``sharding.runner_shardings``)."""
    abstract = jax.eval_shape(make_init(config), jax.random.key(0))
    return sharding.runner_shardings(abstract, mesh)


@functools.lru_cache(maxsize=16)
def _jitted_init(config: DQNConfig, mesh: Mesh | None):
    if mesh is None:
        return jax.jit(make_init(config))
    return jax.jit(make_init(config), out_shardings=state_shardings(config, mesh))


@functools.lru_cache(maxsize=16)
def _jitted_run(config: DQNConfig, num_iterations: int, mesh: Mesh | None):
    run = make_run(config, num_iterations, mesh)
    if mesh is None:
        return jax.jit(run, donate_argnums=0)
    out = (state_shardings(config, mesh), sharding.replicated(mesh))
    return jax.jit(run, donate_argnums=0, out_shardings=out)


def jitted_init(config: DQNConfig, mesh: Mesh | None = None):
    """``jax.jit(make_init(config))``, shared by every config that differs only in host-loop keys
    (``HOST_KEYS``): runs in one process share the compilation. With a ``mesh`` the state is
    created sharded (``state_shardings``)."""
    return _jitted_init(_traced_part(config), mesh)


def jitted_run(config: DQNConfig, num_iterations: int, mesh: Mesh | None = None):
    """``jax.jit(make_run(config, num_iterations, mesh))`` with the state donated, shared likewise."""
    return _jitted_run(_traced_part(config), num_iterations, mesh)
