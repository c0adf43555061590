"""Double DQN against the batched ``ExplorationEnv``, end to end in ``jit`` (purejaxrl style).

``make_train(config)`` returns a pure ``train(key) -> (RunnerState, metrics)`` that runs every
iteration in one ``lax.scan``; ``jax.vmap(train)(keys)`` trains independent seeds at once. The
host loop of ``train.py`` uses the same pieces in chunks: ``make_init(config)`` and
``make_run(config, num_iterations)``.

One iteration: ``env_steps_per_iter`` batched env steps (``num_envs`` transitions each, epsilon-
greedy on the online network, among the frontier clusters with ``action_mask``) into the replay
buffer (``n_step`` transitions folded into one: ``n_step_transition``), then
``grad_steps_per_iter`` gradient steps (once the buffer holds ``learning_starts`` transitions)
on the Double DQN target

    y = reward_scale * R + gamma^m (1 - terminal) * Q_target(s', argmax_{a in mask} Q_online(s', a))

(R the m-step return, m <= n_step) with the Huber loss, plus ``demo_weight`` times DQfD's
large-margin loss toward the greedy planner's cluster, and Adam; every ``target_period``
gradient steps the target moves to ``tau * online + (1 - tau) * target``
(``optax.incremental_update``). The loss is ``make_loss(config)``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from typing import Any

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax.sharding import Mesh

from mars_jax import networks, observations, replay, sharding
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

    What the paper leaves open, as options (``configs/paper.yaml`` keeps the paper's choice):
    ``observation`` (``EnvConfig.observation``: ``"map"``, ``"distance"``, ``"features"``);
    ``action_mask``: act, explore and take the target's argmax among the clusters whose goal
    is a frontier cell only (``ExplorationEnv.frontier_mask``; the next state's mask is stored
    in the replay; a state with an empty mask, a dead end, is worth 0 as a bootstrap);
    ``charge_relocation`` (``EnvParams.charge_relocation``); ``n_step``: n-step returns
    (gamma^k-discounted rewards up to n transitions or the episode's end, then the Double DQN
    bootstrap); ``bootstrap``: ``"argmax"`` (Double DQN) or ``"greedy"`` (the target takes the
    greedy planner's cluster at s': the Q-function of the greedy planner, whose argmax is one
    step of policy improvement over it); ``q_network``: ``"cnn"`` (the paper's) or
    ``"cluster"``; ``demo_weight`` ->
    ``demo_weight_end`` (linear over ``demo_decay_steps`` transitions): the weight of DQfD's
    large-margin loss ``max_a [Q(s, a) + demo_margin * (a != a_E)] - Q(s, a_E)`` toward the
    greedy local planner's cluster a_E at every sampled state (0: none).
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
    charge_relocation: bool = False
    observation: str = "map"
    action_mask: bool = False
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
    n_step: int = 1
    bootstrap: str = "argmax"
    reward_scale: float = 0.1
    huber_delta: float = 1.0
    tau: float = 1.0
    target_period: int = 200
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    epsilon_decay_steps: int = 400_000
    explore_feasible: float = 0.5
    stagger: bool = True
    # demonstrations (DQfD's large-margin loss toward the greedy local planner's choice)
    demo_weight: float = 0.0
    demo_weight_end: float = 0.0
    demo_decay_steps: int = 0
    demo_margin: float = 0.8
    # network
    q_network: str = "cnn"
    features: tuple[int, ...] = (16, 32)
    strides: tuple[int, ...] = (1, 2)
    hidden: int = 0
    conv: str = "im2col"
    cluster_width: int = 32
    cluster_layers: int = 2
    dueling: bool = True
    layer_norm: bool = True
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

    def env_config(self, train: bool = True, num_agents: int = 1) -> EnvConfig:
        """The environment this config trains in (or, with ``train=False``, is evaluated in)."""
        return EnvConfig(
            size=self.size,
            width=self.width,
            thickness=self.thickness,
            num_agents=num_agents,
            train=train,
            observation=self.observation,
        )

    def env_params(self, params: EnvParams | None = None) -> EnvParams:
        """The training MDP's ``EnvParams`` (coverage, round limit, idle and relocation rewards)."""
        return (params or EnvParams()).replace(
            coverage=self.coverage,
            max_rounds=self.max_rounds,
            loop_fraction=self.loop_fraction,
            idle_reward=self.idle_reward,
            charge_relocation=self.charge_relocation,
        )

    def network(self) -> nn.Module:
        """The Q-network (``q_network``): ``"cnn"`` the paper's (``features``, ``strides``,
        ``hidden``, ``conv``), ``"cluster"`` the cluster-aligned one (``cluster_width``,
        ``cluster_layers``, ``dueling``, ``layer_norm``)."""
        env = self.env_config()
        reads = dict(num_actions=env.num_actions, observation=self.observation, path_bound=env.path_bound)
        if self.q_network == "cluster":
            return networks.ClusterQNetwork(
                width=self.cluster_width,
                layers=self.cluster_layers,
                dueling=self.dueling,
                layer_norm=self.layer_norm,
                **reads,
            )
        return networks.QNetwork(
            features=self.features,
            strides=self.strides,
            hidden=self.hidden,
            implementation=self.conv,
            **reads,
        )

    def init_params(self, key: jax.Array) -> Any:
        """The network's parameters at initialisation from ``key`` (built on one observation of
        the environment it trains in, ``ExplorationEnv.observation_space``)."""
        space = make_env(self).observation_space()
        return self.network().init(key, jnp.zeros((1, *space.shape), space.dtype))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


Q_NETWORKS = ("cnn", "cluster")
BOOTSTRAPS = ("argmax", "greedy")


def check_config(c: DQNConfig) -> None:
    """Raise ``ValueError`` naming the first key whose value is out of range."""
    positive = (
        "num_envs total_steps env_steps_per_iter batch_size buffer_size maze_bank max_rounds "
        "target_period log_every checkpoint_every width thickness eval_episodes n_step cluster_width"
    ).split()
    for name in positive:
        v = getattr(c, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    non_negative = (
        "grad_steps_per_iter learning_starts epsilon_decay_steps hidden seed eval_every demo_decay_steps "
        "cluster_layers"
    ).split()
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
        "demo_weight": (0.0, 1000.0),
        "demo_weight_end": (0.0, 1000.0),
        "demo_margin": (0.0, 1000.0),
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
    if c.q_network not in Q_NETWORKS:
        raise ValueError(f"q_network must be one of {Q_NETWORKS}, got {c.q_network!r}")
    observations.check_kind(c.observation)
    if c.q_network == "cnn" and c.observation == "features":
        raise ValueError("q_network cnn needs a map observation; features need q_network: cluster")
    if c.bootstrap not in BOOTSTRAPS:
        raise ValueError(f"bootstrap must be one of {BOOTSTRAPS}, got {c.bootstrap!r}")
    if c.n_step > 64:
        raise ValueError(f"n_step must be at most 64, got {c.n_step}")
    EnvConfig(size=c.size, width=c.width, thickness=c.thickness)  # maze geometry checks


@struct.dataclass
class RunnerState:
    """All a run depends on: networks, optimiser, replay buffer, envs, PRNG key, counters."""

    params: Any
    target_params: Any
    opt_state: Any
    buffer: replay.Buffer
    env_state: EnvState
    obs: Any  # the current observations, compact (``observations.compact``), leading axis num_envs
    pending: replay.Transition  # each env's last n_step - 1 one-step transitions [num_envs, n_step - 1]
    pending_end: chex.Array  # bool[num_envs, n_step - 1]: the episode ended at that transition
    # (with n_step 1 both hold one unused slot)
    env_params: EnvParams
    key: chex.Array
    iteration: chex.Array  # int32
    env_steps: chex.Array  # int32 transitions collected
    grad_steps: chex.Array  # int32


CENTRE = 12  # the agent's own cluster: what a masked policy picks when its mask is empty


def epsilon_schedule(config: DQNConfig) -> optax.Schedule:
    """Exploration rate as a function of env transitions collected."""
    return optax.linear_schedule(config.epsilon_start, config.epsilon_end, max(config.epsilon_decay_steps, 1))


def demo_schedule(config: DQNConfig) -> optax.Schedule:
    """Weight of the large-margin demonstration loss as a function of env transitions collected."""
    return optax.linear_schedule(config.demo_weight, config.demo_weight_end, max(config.demo_decay_steps, 1))


def optimizer(config: DQNConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.learning_rate))


def masked_argmax(q: jax.Array, mask: jax.Array | None) -> jax.Array:
    """int32[...]: argmax of q[..., A] over the actions where ``mask`` (bool[..., A]) holds
    (the first of ties; 0 where the mask is empty; every action when ``mask`` is None)."""
    if mask is None:
        return jnp.argmax(q, axis=-1).astype(jnp.int32)
    return jnp.argmax(jnp.where(mask, q, -jnp.inf), axis=-1).astype(jnp.int32)


def double_dqn_targets(
    reward: jax.Array,
    discount: jax.Array,
    q_next_online: jax.Array,
    q_next_target: jax.Array,
    reward_scale: float = 1.0,
    next_mask: jax.Array | None = None,
) -> jax.Array:
    """float32[B]: reward_scale * r + discount * Q_target(s', argmax_{a in mask} Q_online(s', a)).

    ``discount`` is gamma^m (1 - terminal) for an m-step return (gamma (1 - terminal) for one
    step); ``next_mask`` bool[B, A] limits the argmax (None: every action)."""
    best = masked_argmax(q_next_online, next_mask)
    bootstrap = jnp.take_along_axis(q_next_target, best[:, None], axis=-1)[:, 0]
    return reward_scale * reward + discount * bootstrap


def large_margin_loss(
    q: jax.Array, expert: jax.Array, margin: float, mask: jax.Array | None = None
) -> jax.Array:
    """float32[B]: DQfD's ``max_{a in mask} [Q(s, a) + margin * (a != a_E)] - Q(s, a_E)`` (>= 0),
    0 where there is no expert action (``expert`` < 0)."""
    a = q.shape[-1]
    e = jnp.clip(expert, 0, a - 1)
    bonus = margin * (jnp.arange(a) != e[:, None])
    scores = q + bonus
    if mask is not None:
        scores = jnp.where(mask | (jnp.arange(a) == e[:, None]), scores, -jnp.inf)
    q_e = jnp.take_along_axis(q, e[:, None], axis=-1)[:, 0]
    return jnp.where(expert >= 0, scores.max(axis=-1) - q_e, 0.0)


def n_step_transition(window: replay.Transition, end: jax.Array, gamma: float) -> replay.Transition:
    """The n-step transition starting at each env's oldest of n one-step transitions.

    ``window`` holds n consecutive one-step transitions per env (leading axes [num_envs, n]),
    ``end`` bool[num_envs, n] marks those after which the episode ended (terminal or
    truncated). The return sums gamma^k r_k up to the first end (or all n); the bootstrap is
    that transition's s' with discount gamma^m * d_m (d_m its one-step discount, m its index)."""
    n = end.shape[1]
    alive = jnp.cumprod(jnp.concatenate([jnp.ones_like(end[:, :1]), ~end[:, :-1]], axis=1), axis=1)
    powers = gamma ** jnp.arange(n, dtype=jnp.float32)
    reward = jnp.sum(window.reward * powers * alive.astype(jnp.float32), axis=1)
    last = jnp.where(jnp.any(end, axis=1), jnp.argmax(end, axis=1), n - 1)
    at = lambda x: jnp.take_along_axis(x, last.reshape(-1, *(1,) * (x.ndim - 1)), axis=1)[:, 0]  # noqa: E731
    first = lambda x: x[:, 0]  # noqa: E731
    return replay.Transition(
        obs=jax.tree_util.tree_map(first, window.obs),
        action=window.action[:, 0],
        reward=reward,
        discount=powers[last] * at(window.discount),
        next_obs=jax.tree_util.tree_map(at, window.next_obs),
        next_mask=at(window.next_mask),
        mask=window.mask[:, 0],
        expert=window.expert[:, 0],
        next_expert=at(window.next_expert),
    )


def polyak(online: Any, target: Any, tau: float) -> Any:
    """target <- tau * online + (1 - tau) * target."""
    return optax.incremental_update(online, target, tau)


def make_env(config: DQNConfig) -> ExplorationEnv:
    return ExplorationEnv(config.env_config())


def _compact(config: DQNConfig, obs: jax.Array) -> Any:
    return observations.compact(config.observation, obs)


def _expand(config: DQNConfig, stored: Any) -> jax.Array:
    return observations.expand(config.observation, stored)


def _one_step_example(config: DQNConfig) -> replay.Transition:
    """One slot of the replay buffer (shapes and dtypes)."""
    space = make_env(config).observation_space()
    obs = _compact(config, jnp.zeros(space.shape, space.dtype))
    u, i, f = jnp.uint32(0), jnp.int32(0), jnp.float32(0)
    return replay.Transition(
        obs=obs, action=i, reward=f, discount=f, next_obs=obs, next_mask=u, mask=u, expert=i, next_expert=i
    )


def select_actions(
    config: DQNConfig, q: jax.Array, frontier: jax.Array, feasible: jax.Array, eps: jax.Array, keys: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Epsilon-greedy acting of the trainer: (action int32[n], best int32[n]).

    ``q`` float32[n, A] are the online network's values, ``frontier`` / ``feasible`` bool[n, A]
    the local plan's masks, ``eps`` the exploration rate and ``keys`` four PRNG keys (explore
    or not, uniform action, masked action, feasible or uniform). ``best`` is the greedy choice:
    with ``action_mask`` the argmax among the frontier clusters (``CENTRE`` where there is none:
    a dead end), else the plain argmax. With probability ``eps`` an env explores instead: with
    ``action_mask`` a uniform frontier cluster (``CENTRE`` at a dead end); without, a uniform
    feasible cluster with probability ``explore_feasible`` and a uniform one otherwise."""
    k_explore, k_random, k_feasible, k_kind = keys
    n, a_dim = q.shape
    has_move = frontier.any(-1)
    explore = jax.random.uniform(k_explore, (n,)) < eps
    random_action = jax.random.randint(k_random, (n,), 0, a_dim)
    if config.action_mask:
        logits = jnp.where(frontier, 0.0, -jnp.inf)
        pick = jax.random.categorical(k_feasible, jnp.where(has_move[:, None], logits, 0.0))
        random_action = jnp.where(has_move, pick, CENTRE)
        best = jnp.where(has_move, masked_argmax(q, frontier), CENTRE)
    else:
        if config.explore_feasible > 0:
            logits = jnp.where(feasible, 0.0, -jnp.inf)
            feasible_action = jax.random.categorical(
                k_feasible, jnp.where(feasible.any(-1, keepdims=True), logits, 0.0)
            )
            pick_feasible = jax.random.uniform(k_kind, (n,)) < config.explore_feasible
            random_action = jnp.where(pick_feasible, feasible_action, random_action)
        best = jnp.argmax(q, -1)
    return jnp.where(explore, random_action, best).astype(jnp.int32), best.astype(jnp.int32)


def make_init(config: DQNConfig) -> Callable[[jax.Array], RunnerState]:
    """``init(key)``: fresh networks, optimiser, an empty buffer and ``num_envs`` reset mazes."""
    env = make_env(config)
    tx = optimizer(config)
    # The last n_step - 1 one-step transitions of each env (one unused slot for one-step
    # returns: orbax does not save empty arrays).
    n, pend = config.num_envs, max(config.n_step - 1, 1)

    def init(key: jax.Array) -> RunnerState:
        k_bank, k_net, k_reset, k_stagger, k_run = jax.random.split(key, 5)
        env_params = env.params_with_maze_bank(
            k_bank, config.maze_bank, config.env_params(env.default_params)
        )
        params = config.init_params(k_net)
        obs, env_state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(k_reset, n), env_params)
        # Staggered round counters: the first mazes are truncated at different times, so the
        # envs do not all restart together (a batch of identical maze ages skews the buffer).
        if config.stagger:
            offset = jax.random.randint(k_stagger, (n,), 0, config.max_rounds)
            env_state = env_state.replace(round=offset.astype(jnp.int32))
        example = _one_step_example(config)
        return RunnerState(
            params=params,
            target_params=params,
            opt_state=tx.init(params),
            buffer=replay.init(config.buffer_size, example),
            env_state=env_state,
            obs=_compact(config, obs),
            pending=jax.tree_util.tree_map(lambda x: jnp.zeros((n, pend, *x.shape), x.dtype), example),
            pending_end=jnp.zeros((n, pend), bool),
            env_params=env_params,
            key=k_run,
            iteration=jnp.int32(0),
            env_steps=jnp.int32(0),
            grad_steps=jnp.int32(0),
        )

    return init


def make_loss(config: DQNConfig) -> Callable:
    """``loss(params, target_params, batch, demo_weight) -> (loss, (mean Q taken, margin loss))``:
    the Huber loss of Q_online(s, a) against the (Double DQN or greedy-planner) target, where the
    target's argmax uses the online parameters and its value the target parameters, plus
    ``demo_weight`` times the mean large-margin loss over transitions with an expert action."""
    net = config.network()
    a_dim = make_env(config).cfg.num_actions
    masked = config.action_mask
    use_demo = config.demo_weight > 0 or config.demo_weight_end > 0

    def loss_fn(params, target_params, batch: replay.Transition, demo_weight):
        q = net.apply(params, _expand(config, batch.obs))
        q_taken = jnp.take_along_axis(q, batch.action[:, None], axis=-1)[:, 0]
        next_obs = _expand(config, batch.next_obs)
        q_next_target = net.apply(target_params, next_obs)
        if config.bootstrap == "greedy":  # evaluate the greedy planner: Q_target(s', a_E(s'))
            a_next = jnp.clip(batch.next_expert, 0, a_dim - 1)
            value = jnp.take_along_axis(q_next_target, a_next[:, None], axis=-1)[:, 0]
            y = config.reward_scale * batch.reward + batch.discount * (batch.next_expert >= 0) * value
        else:
            y = double_dqn_targets(
                batch.reward,
                batch.discount,
                net.apply(params, next_obs),
                q_next_target,
                config.reward_scale,
                replay.unpack_mask(batch.next_mask, a_dim) if masked else None,
            )
        y = jax.lax.stop_gradient(y)
        loss = optax.huber_loss(q_taken, y, delta=config.huber_delta).mean()
        demo = jnp.float32(0.0)
        if use_demo:
            mask = replay.unpack_mask(batch.mask, a_dim) if masked else None
            margins = large_margin_loss(q, batch.expert, config.demo_margin, mask)
            demo = margins.sum() / jnp.maximum(jnp.sum(batch.expert >= 0), 1)
            loss = loss + demo_weight * demo
        return loss, (q_taken.mean(), demo)

    return loss_fn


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
    demo_fn = demo_schedule(config)
    n, a_dim = config.num_envs, env.cfg.num_actions
    masked = config.action_mask
    all_actions = replay.pack_mask(jnp.ones(a_dim, bool))

    def env_step(rs: RunnerState, _):
        keys = jax.random.split(rs.key, 6)
        key, k_env = keys[0], keys[5]
        q = net.apply(rs.params, _expand(config, rs.obs))
        plan = jax.tree_util.tree_map(lambda x: x[:, 0], rs.env_state.plan)  # each env's decision
        frontier = plan.frontier  # bool[n, A]
        eps = eps_fn(rs.env_steps)
        action, best = select_actions(config, q, plan.frontier, plan.feasible, eps, keys[1:5])
        obs, env_state, reward, _, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k_env, n), rs.env_state, action, rs.env_params
        )
        terminal = info["terminated"].astype(jnp.float32)
        discount = config.gamma * (1.0 - terminal)
        if masked:  # a dead end (empty mask) is worth 0 as a bootstrap
            discount = discount * info["final_mask"].any(-1)
        expert = jnp.where(plan.dead_end, -1, plan.greedy_action).astype(jnp.int32)
        one_step = replay.Transition(
            obs=rs.obs,
            action=action,
            reward=reward,
            discount=discount,
            next_obs=_compact(config, info["final_observation"]),
            next_mask=replay.pack_mask(info["final_mask"]) if masked else jnp.full(n, all_actions),
            mask=replay.pack_mask(frontier) if masked else jnp.full(n, all_actions),
            expert=expert,
            next_expert=info["final_greedy_action"].astype(jnp.int32),
        )
        end = info["terminated"] | info["truncated"]
        if config.n_step == 1:
            transition, pending, pending_end = one_step, rs.pending, rs.pending_end
        else:
            window = jax.tree_util.tree_map(
                lambda p, x: jnp.concatenate([p, x[:, None]], axis=1), rs.pending, one_step
            )
            window_end = jnp.concatenate([rs.pending_end, end[:, None]], axis=1)
            transition = n_step_transition(window, window_end, config.gamma)
            pending = jax.tree_util.tree_map(lambda x: x[:, 1:], window)
            pending_end = window_end[:, 1:]
        full = rs.env_steps >= (config.n_step - 1) * n  # the oldest slot of the window is real
        buffer = jax.lax.cond(full, lambda b: replay.add(b, transition), lambda b: b, rs.buffer)
        done = info["maze_done"].astype(jnp.float32)
        decided = ~plan.dead_end
        stats = {
            "reward": reward.mean(),
            "infeasible": 1.0 - info["feasible"].astype(jnp.float32).mean(),
            "idle": info["idle"].astype(jnp.float32).mean(),
            "dead_end": info["dead_end"].astype(jnp.float32).mean(),
            "agree": jnp.sum((best == plan.greedy_action) & decided) / jnp.maximum(jnp.sum(decided), 1),
            "mazes": done.sum(),
            "maze_return": (done * info["metrics"].reward[:, 0]).sum(),
            "maze_coverage": (done * info["coverage"]).sum(),
            "maze_decisions": (done * info["metrics"].decisions[:, 0]).sum(),
            "epsilon": eps,
        }
        rs = rs.replace(
            buffer=buffer,
            env_state=split(env_state),
            obs=split(_compact(config, obs)),
            pending=split(pending),
            pending_end=split(pending_end),
            key=key,
            env_steps=rs.env_steps + n,
        )
        return rs, stats

    loss_fn = make_loss(config)

    def grad_step(rs: RunnerState, _):
        key, k_sample = jax.random.split(rs.key)
        batch = split(replay.sample(rs.buffer, k_sample, config.batch_size))
        (loss, (q_mean, demo)), grads = jax.value_and_grad(loss_fn, has_aux=True)(
            rs.params, rs.target_params, batch, demo_fn(rs.env_steps)
        )
        updates, opt_state = tx.update(grads, rs.opt_state, rs.params)
        params = optax.apply_updates(rs.params, updates)
        grad_steps = rs.grad_steps + 1
        due = grad_steps % config.target_period == 0
        moved = polyak(params, rs.target_params, config.tau)
        target = jax.tree_util.tree_map(lambda m, t: jnp.where(due, m, t), moved, rs.target_params)
        rs = rs.replace(
            params=params, target_params=target, opt_state=opt_state, key=key, grad_steps=grad_steps
        )
        return rs, {"loss": loss, "q": q_mean, "demo_loss": demo}

    def learn(rs: RunnerState):
        rs, out = jax.lax.scan(grad_step, rs, None, config.grad_steps_per_iter)
        return rs, {**jax.tree_util.tree_map(jnp.mean, out), "learned": jnp.float32(1.0)}

    def skip(rs: RunnerState):
        nan = jnp.float32(jnp.nan)
        return rs, {"loss": nan, "q": nan, "demo_loss": nan, "learned": jnp.float32(0.0)}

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
