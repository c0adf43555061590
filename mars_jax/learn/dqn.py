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
large-margin loss toward the demonstrator's cluster, and Adam; every ``target_period``
gradient steps the target moves to ``tau * online + (1 - tau) * target``
(``optax.incremental_update``). The loss is ``make_loss(config)``.

With ``num_agents`` k >= 2 the envs are swarms (``mars_jax.envs.swarm_mdp``): a batched env step is a
round of ``num_envs`` mazes and gives ``num_envs * k`` transitions ("actors", env-major: actor
``e * k + i`` is agent i of env e), each agent's own, all acted and learnt by the one network.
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

from mars_jax.envs import observations, planners, policies, swarm_mdp
from mars_jax.envs.base import GREEDY
from mars_jax.envs.exploration import ExplorationEnv
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvParams, EnvState, StepInfo
from mars_jax.infra import sharding
from mars_jax.learn import networks, replay
from mars_jax.learn.config import BOOTSTRAPS, Q_NETWORKS, DQNConfig, check_config
from mars_jax.world import packing

__all__ = ["BOOTSTRAPS", "Q_NETWORKS", "DQNConfig", "check_config"]  # their home is mars_jax.learn.config


@struct.dataclass
class RunnerState:
    """All a run depends on: networks, optimiser, replay buffer, envs, PRNG key, counters."""

    params: Any
    target_params: Any
    opt_state: Any
    buffer: replay.Buffer
    env_state: EnvState
    obs: Any  # the current observations, compact (``observations.compact``), leading axis num_envs
    # (a swarm: [num_envs, k])
    pending: replay.Transition  # each actor's last n_step - 1 one-step transitions [actors, n_step - 1]
    pending_end: chex.Array  # bool[actors, n_step - 1]: the episode ended at that transition
    # (with n_step 1 both hold one unused slot)
    env_params: EnvParams
    key: chex.Array
    iteration: chex.Array  # int32
    env_steps: chex.Array  # int32 transitions collected
    grad_steps: chex.Array  # int32


def epsilon_schedule(config: DQNConfig) -> optax.Schedule:
    """Exploration rate as a function of env transitions collected."""
    return optax.linear_schedule(config.epsilon_start, config.epsilon_end, max(config.epsilon_decay_steps, 1))


def demo_schedule(config: DQNConfig) -> optax.Schedule:
    """Weight of the large-margin demonstration loss as a function of env transitions collected."""
    return optax.linear_schedule(config.demo_weight, config.demo_weight_end, max(config.demo_decay_steps, 1))


def learning_rate(config: DQNConfig) -> float | optax.Schedule:
    """The learning rate: constant, or a linear schedule over gradient steps (optax counts
    updates) from ``learning_rate`` to ``learning_rate_end``, as many as the trainer takes in
    ``lr_decay_steps`` transitions."""
    if not config.lr_decay_steps:
        return config.learning_rate
    per_iter = config.num_envs * config.env_steps_per_iter
    updates = max(config.lr_decay_steps // per_iter * config.grad_steps_per_iter, 1)
    return optax.linear_schedule(config.learning_rate, config.learning_rate_end, updates)


def optimizer(config: DQNConfig) -> optax.GradientTransformation:
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(learning_rate(config)))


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
    best = policies.masked_argmax(q_next_online, next_mask, 0)  # (an empty mask bootstraps nothing)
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


def make_env(config: DQNConfig) -> ExplorationEnv | SwarmEnv:
    """The env a config trains in: the single-agent training MDP, or a swarm's ``SwarmEnv``."""
    if config.swarm:
        return SwarmEnv(config.swarm_env_config())
    return ExplorationEnv(config.env_config())


def flat(tree: Any) -> Any:
    """A swarm's [num_envs, k, ...] leaves as [num_envs * k, ...] (actors, env-major)."""
    return jax.tree_util.tree_map(lambda x: x.reshape(-1, *x.shape[2:]), tree)


def make_expert(config: DQNConfig, env: SwarmEnv) -> swarm_mdp.Expert:
    """The swarm's demonstrator (``demo_policy``): the greedy planner's cluster, or
    coord-greedy-k's (``policies.coordinated``, its tuned weight and radius); -1 at a dead end."""
    if config.demo_policy == "coordinated":
        coordinated = policies.coordinated(env)
        return lambda obs, state: jnp.maximum(coordinated(obs, state), -1).astype(jnp.int32)
    return lambda obs, state: planners.expert(state.plan)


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
    with ``action_mask`` the argmax among the frontier clusters (the agent's own cluster,
    ``EnvConfig.own_cluster``, where there is none: a dead end), else the plain argmax. With
    probability ``eps`` an env explores instead: with ``action_mask`` a uniform frontier cluster
    (the own cluster at a dead end); without, a uniform feasible cluster with probability
    ``explore_feasible`` and a uniform one otherwise."""
    k_explore, k_random, k_feasible, k_kind = keys
    n, a_dim = q.shape
    own = config.env_config().own_cluster
    has_move = frontier.any(-1)
    explore = jax.random.uniform(k_explore, (n,)) < eps
    random_action = jax.random.randint(k_random, (n,), 0, a_dim)
    if config.action_mask:
        logits = jnp.where(frontier, 0.0, -jnp.inf)
        pick = jax.random.categorical(k_feasible, jnp.where(has_move[:, None], logits, 0.0))
        random_action = jnp.where(has_move, pick, own)
        best = policies.masked_argmax(q, frontier, own)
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


def one_step_transition(
    config: DQNConfig, obs: Any, plan: Any, action: jax.Array, reward: jax.Array, info: StepInfo
) -> replay.Transition:
    """The replay's one-step transitions of a batched env step: ``obs`` (compact) and ``plan``
    (each env's ``LocalPlan``, leading axis num_envs) are s's; ``info`` is the step's. The
    discount is gamma (1 - terminated), and with ``action_mask`` 0 where s' has no frontier
    cluster (a dead end is worth 0 as a bootstrap); the masks are all ones unmasked; the
    experts are the greedy planner's clusters at s and s' (-1 at a dead end)."""
    discount = config.gamma * (1.0 - info.terminated.astype(jnp.float32))
    a_dim = plan.frontier.shape[-1]
    if config.action_mask:
        discount = discount * info.final_mask.any(-1)
        mask, next_mask = packing.pack_actions(plan.frontier), packing.pack_actions(info.final_mask)
    else:
        mask = next_mask = jnp.full(action.shape, packing.pack_actions(jnp.ones(a_dim, bool)))
    return replay.Transition(
        obs=obs,
        action=action,
        reward=reward,
        discount=discount,
        next_obs=_compact(config, info.final_observation),
        next_mask=next_mask,
        mask=mask,
        expert=planners.expert(plan),
        next_expert=info.final_greedy_action.astype(jnp.int32),
    )


def fold_window(
    config: DQNConfig,
    one_step: replay.Transition,
    end: jax.Array,
    pending: replay.Transition,
    pending_end: jax.Array,
) -> tuple[replay.Transition, replay.Transition, jax.Array]:
    """(the transition to store, the new pending window, its ends): with ``n_step`` 1 the one-
    step transition itself; else the ``n_step_transition`` of the envs' last n - 1 one-step
    transitions and this one (``end`` bool[num_envs]: the episode ended at this one)."""
    if config.n_step == 1:
        return one_step, pending, pending_end
    window = jax.tree_util.tree_map(lambda p, x: jnp.concatenate([p, x[:, None]], axis=1), pending, one_step)
    window_end = jnp.concatenate([pending_end, end[:, None]], axis=1)
    transition = n_step_transition(window, window_end, config.gamma)
    return transition, jax.tree_util.tree_map(lambda x: x[:, 1:], window), window_end[:, 1:]


def step_stats(plan: Any, best: jax.Array, reward: jax.Array, info: StepInfo) -> dict[str, jax.Array]:
    """What ``train.py`` logs of a batched env step: means over the envs, and sums over the
    mazes that ended (return, coverage, decisions); ``agree`` is the greedy choice's agreement
    with the greedy planner where there was a decision to make."""
    done = info.maze_done.astype(jnp.float32)
    decided = ~plan.dead_end
    return {
        "reward": reward.mean(),
        "infeasible": 1.0 - info.feasible.astype(jnp.float32).mean(),
        "idle": info.idle.astype(jnp.float32).mean(),
        "dead_end": info.dead_end.astype(jnp.float32).mean(),
        "agree": jnp.sum((best == plan.greedy_action) & decided) / jnp.maximum(jnp.sum(decided), 1),
        "mazes": done.sum(),
        "maze_return": (done * info.metrics.reward[:, 0]).sum(),
        "maze_coverage": (done * info.coverage).sum(),
        "maze_decisions": (done * info.metrics.decisions[:, 0]).sum(),
        "maze_steps": (done * info.metrics.steps[:, 0]).sum(),
        "maze_makespan": (done * info.metrics.steps[:, 0]).sum(),
    }


def swarm_step_stats(
    plan: Any, action: jax.Array, best: jax.Array, rec: swarm_mdp.Round
) -> dict[str, jax.Array]:
    """``step_stats`` of a swarm's round (``plan`` and actions per actor, ``rec`` per env): the
    maze sums are the swarm's (its reward, its agents' decisions and steps, its makespan)."""
    done = (rec.terminated | rec.truncated).astype(jnp.float32)
    decided = ~plan.dead_end
    taken = jnp.take_along_axis(plan.feasible, action[:, None], axis=-1)[:, 0]
    m = rec.metrics
    return {
        "reward": rec.reward.mean(),
        "infeasible": jnp.sum(~taken & decided) / jnp.maximum(jnp.sum(decided), 1),
        "idle": jnp.float32(0.0),  # the mask: every pick is a frontier cluster
        "dead_end": plan.dead_end.astype(jnp.float32).mean(),
        "agree": jnp.sum((best == plan.greedy_action) & decided) / jnp.maximum(jnp.sum(decided), 1),
        "mazes": done.sum(),
        "maze_return": (done * m.reward.sum(-1)).sum(),
        "maze_coverage": (done * rec.coverage).sum(),
        "maze_decisions": (done * m.decisions.sum(-1)).sum(),
        "maze_steps": (done * m.steps.sum(-1)).sum(),
        "maze_makespan": (done * m.steps.max(-1)).sum(),
    }


def make_init(config: DQNConfig) -> Callable[[jax.Array], RunnerState]:
    """``init(key)``: fresh networks, optimiser, an empty buffer and ``num_envs`` reset mazes."""
    env = make_env(config)
    tx = optimizer(config)
    # The last n_step - 1 one-step transitions of each actor (one unused slot for one-step
    # returns: orbax does not save empty arrays).
    n, pend = config.num_envs, max(config.n_step - 1, 1)
    actors = config.num_actors
    reset = functools.partial(swarm_mdp.reset, env) if config.swarm else env.reset

    def init(key: jax.Array) -> RunnerState:
        k_bank, k_net, k_reset, k_stagger, k_run = jax.random.split(key, 5)
        env_params = env.params_with_maze_bank(
            k_bank, config.maze_bank, config.env_params(env.default_params)
        )
        params = networks.init_params(config, k_net)
        obs, env_state = jax.vmap(reset, in_axes=(0, None))(jax.random.split(k_reset, n), env_params)
        # Staggered round counters: the first mazes are truncated at different times, so the
        # envs do not all restart together (a batch of identical maze ages skews the buffer).
        if config.stagger:
            offset = jax.random.randint(k_stagger, (n,), 0, config.max_rounds).astype(jnp.int32)
            env_state = env_state.replace(round=offset)
            if config.swarm:  # the teammates' tables are stamped at the staggered start, and seen so
                a = env_state.agents
                start = (offset * config.num_agents)[:, None, None]
                turn = jnp.where(a.mates_turn >= 0, start, -1).astype(jnp.int32)
                env_state = env_state.replace(agents=a.replace(mates_turn=turn))
                obs = jax.vmap(env.observe)(env_state)
        example = _one_step_example(config)
        return RunnerState(
            params=params,
            target_params=params,
            opt_state=tx.init(params),
            buffer=replay.init(config.buffer_size, example),
            env_state=env_state,
            obs=_compact(config, obs),
            pending=jax.tree_util.tree_map(lambda x: jnp.zeros((actors, pend, *x.shape), x.dtype), example),
            pending_end=jnp.zeros((actors, pend), bool),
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
    net = networks.from_config(config)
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
                packing.unpack_actions(batch.next_mask, a_dim) if masked else None,
            )
        y = jax.lax.stop_gradient(y)
        loss = optax.huber_loss(q_taken, y, delta=config.huber_delta).mean()
        demo = jnp.float32(0.0)
        if use_demo:
            mask = packing.unpack_actions(batch.mask, a_dim) if masked else None
            margins = large_margin_loss(q, batch.expert, config.demo_margin, mask)
            demo = margins.sum() / jnp.maximum(jnp.sum(batch.expert >= 0), 1)
            loss = loss + demo_weight * demo
        return loss, (q_taken.mean(), demo)

    return loss_fn


def make_iteration(
    config: DQNConfig, mesh: Mesh | None = None
) -> Callable[[RunnerState], tuple[RunnerState, dict]]:
    """One training iteration ``(state) -> (state, metrics)``; metrics are float32 scalars.

    With a ``mesh`` (``mars_jax.infra.sharding``) the env batch and each sampled training batch are
    split over its devices (so the batch gradient is averaged across them)."""
    split = (
        (lambda x: x)
        if mesh is None
        else (lambda x: jax.lax.with_sharding_constraint(x, sharding.batched(mesh)))
    )
    env = make_env(config)
    net = networks.from_config(config)
    tx = optimizer(config)
    eps_fn = epsilon_schedule(config)
    demo_fn = demo_schedule(config)
    n, actors = config.num_envs, config.num_actors

    def env_step(rs: RunnerState, _):
        keys = jax.random.split(rs.key, 6)
        key, k_env = keys[0], keys[5]
        q = net.apply(rs.params, _expand(config, rs.obs))
        plan = jax.tree_util.tree_map(lambda x: x[:, 0], rs.env_state.plan)  # each env's decision
        eps = eps_fn(rs.env_steps)
        action, best = select_actions(config, q, plan.frontier, plan.feasible, eps, keys[1:5])
        obs, env_state, reward, _, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
            jax.random.split(k_env, n), rs.env_state, action, rs.env_params
        )
        one_step = one_step_transition(config, rs.obs, plan, action, reward, info)
        end = info.terminated | info.truncated
        transition, pending, pending_end = fold_window(config, one_step, end, rs.pending, rs.pending_end)
        return stored(rs, transition, pending, pending_end, env_state, obs, key), {
            **step_stats(plan, best, reward, info),
            "epsilon": eps,
        }

    def stored(rs: RunnerState, transition, pending, pending_end, env_state, obs, key) -> RunnerState:
        full = rs.env_steps >= (config.n_step - 1) * actors  # the oldest slot of the window is real
        buffer = jax.lax.cond(full, lambda b: replay.add(b, transition), lambda b: b, rs.buffer)
        return rs.replace(
            buffer=buffer,
            env_state=split(env_state),
            obs=split(_compact(config, obs)),
            pending=split(pending),
            pending_end=split(pending_end),
            key=key,
            env_steps=rs.env_steps + actors,
        )

    if config.swarm:
        k, own = config.num_agents, env.cfg.own_cluster
        expert = make_expert(config, env)
        swarm_step = functools.partial(swarm_mdp.step, env, expert=expert)

    def swarm_env_step(rs: RunnerState, _):
        """A round of every swarm: one transition per actor (``swarm_mdp``)."""
        keys = jax.random.split(rs.key, 6)
        key = keys[0]
        q = net.apply(rs.params, _expand(config, flat(rs.obs)))
        plan = flat(rs.env_state.plan)  # each actor's decision at the round's start
        eps = eps_fn(rs.env_steps)
        action, best = select_actions(config, q, plan.frontier, plan.feasible, eps, keys[1:5])
        now = flat(jax.vmap(expert)(_expand(config, rs.obs), rs.env_state))
        # At a dead end the stored action is the own cluster (a state of one action), and the
        # env is asked for the greedy planner as in evaluation (``GREEDY``): a rendez-vous
        # earlier in the round may have given the agent a frontier, and then it takes greedy's.
        played = jnp.where(plan.dead_end, GREEDY, action)
        obs, env_state, rec = jax.vmap(swarm_step, in_axes=(0, 0, None))(
            rs.env_state, played.reshape(n, k), rs.env_params
        )
        end = jnp.repeat(rec.terminated | rec.truncated, k)
        one_step = replay.Transition(
            obs=flat(rs.obs),
            action=action,
            reward=flat(rec.reward),
            discount=config.gamma * (1.0 - jnp.repeat(rec.terminated, k).astype(jnp.float32)),
            next_obs=_compact(config, flat(rec.final_observation)),
            next_mask=packing.pack_actions(flat(rec.final_mask)),
            mask=packing.pack_actions(swarm_mdp.decision_mask(plan, own)),
            expert=now,
            next_expert=flat(rec.final_expert),
        )
        transition, pending, pending_end = fold_window(config, one_step, end, rs.pending, rs.pending_end)
        return stored(rs, transition, pending, pending_end, env_state, obs, key), {
            **swarm_step_stats(plan, action, best, rec),
            "epsilon": eps,
        }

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
        one_step = swarm_env_step if config.swarm else env_step
        rs, stats = jax.lax.scan(one_step, rs, None, config.env_steps_per_iter)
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
