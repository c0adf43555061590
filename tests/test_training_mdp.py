"""The trainer's contract, slot by slot: what the replay holds after a plain move, a dead end, a
truncation and a new maze (in the paper's MDP and with the relocation charged), the n-step
returns built from consecutive one-step transitions, the loss's wiring (online argmax, target
value), the target schedule, the paper config's options, and a short masked run that learns."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from corridors import start_in_corridors
from tiny import OPTIMISED, small_config

from mars_jax.envs import observations
from mars_jax.learn import config as config_lib
from mars_jax.learn import dqn, networks
from mars_jax.testing import reference
from mars_jax.world import packing

N, STEPS = 8, 10
TINY = dict(
    size=45,
    num_envs=N,
    total_steps=N * STEPS,
    maze_bank=8,
    buffer_size=N * STEPS,
    learning_starts=10**6,  # no learning: the actions are the random ones below
    batch_size=8,
    max_rounds=4,  # truncations within the run
    coverage=0.9,
    stagger=False,
    epsilon_start=1.0,
    epsilon_end=1.0,
    explore_feasible=1.0,  # random feasible clusters: dead ends are frequent
    observation="features",
    q_network="cluster",
    cluster_width=8,
    cluster_layers=1,
    gamma=0.9,
)


SMALL = {**TINY, "size": 15, "max_rounds": 3}  # mazes end and are truncated within the run


def _replay_env(cfg, s0, actions):
    """Step the env by hand with the run's actions from its initial state: per step the obs
    before the step, reward, info, the state after and the state before."""
    env = dqn.make_env(cfg)
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    observe = jax.jit(jax.vmap(env.observe))
    state, out = s0.env_state, []
    for t in range(actions.shape[0]):
        obs = observe(state)[:, 0]
        before = state
        _, state, reward, _, info = step(
            jax.random.split(jax.random.key(0), N), state, actions[t], s0.env_params
        )
        out.append((obs, reward, info, state, before))
    return out


@pytest.fixture(
    scope="module",
    params=[
        pytest.param((False, False), id="paper-episodes", marks=pytest.mark.slow),
        pytest.param((True, False), id="charged", marks=pytest.mark.slow),
        pytest.param((True, True), id="charged-masked", marks=pytest.mark.slow),  # the default config's path
    ],
)
def collected(request):
    charge, masked = request.param
    cfg = dqn.DQNConfig(**TINY, charge_relocation=charge, action_mask=masked)
    s0 = start_in_corridors(cfg, jax.random.key(1))
    assert bool(s0.env_state.plan.dead_end.all())
    run = jax.jit(dqn.make_run(cfg, STEPS))
    s1, _ = run(s0)
    data = jax.tree_util.tree_map(lambda x: np.asarray(x).reshape(STEPS, N, *x.shape[1:]), s1.buffer.data)
    return cfg, s0, data, _replay_env(cfg, s0, jnp.asarray(data.action)), run


def test_every_slot_holds_its_transition(collected):
    """Each slot is the transition the env made: obs, reward, s' (the final observation), the
    discount (with the mask, 0 where s' has no frontier cluster: a dead end), the action masks
    at s and s' (all ones unmasked) and the greedy planner's clusters there."""
    cfg, s0, data, steps, _ = collected
    compact = lambda o: np.asarray(observations.compact(cfg.observation, o)["features"])  # noqa: E731
    seen = {"dead_end": 0, "truncated": 0, "maze_done": 0}
    for t, (obs, reward, info, _, before) in enumerate(steps):
        np.testing.assert_array_equal(data.obs["features"][t], compact(obs), err_msg=f"t={t}")
        np.testing.assert_array_equal(data.reward[t], np.asarray(reward))
        terminated = np.asarray(info["terminated"])
        final_mask = np.asarray(info["final_mask"])
        discount = 0.9 * (1.0 - terminated)
        if cfg.action_mask:
            discount = discount * final_mask.any(-1)
        np.testing.assert_allclose(data.discount[t], discount, rtol=1e-6, err_msg=f"t={t}")
        np.testing.assert_array_equal(data.next_obs["features"][t], compact(info["final_observation"]))
        frontier = np.asarray(before.plan.frontier[:, 0])
        if cfg.action_mask:  # the masks at s and s', bit a for cluster a
            bits = 1 << np.arange(25, dtype=np.uint64)
            np.testing.assert_array_equal(data.mask[t], (frontier * bits).sum(-1), err_msg=f"t={t}")
            np.testing.assert_array_equal(data.next_mask[t], (final_mask * bits).sum(-1))
        else:
            assert (data.next_mask[t] == 2**25 - 1).all() and (data.mask[t] == 2**25 - 1).all()
        dead = np.asarray(before.plan.dead_end[:, 0])
        greedy = np.asarray(before.plan.greedy_action[:, 0])
        np.testing.assert_array_equal(data.expert[t], np.where(dead, -1, greedy), err_msg=f"t={t}")
        np.testing.assert_array_equal(data.next_expert[t], np.asarray(info["final_greedy_action"]))
        for name in seen:
            seen[name] += int(np.asarray(info[name]).sum())
    assert all(v > 0 for v in seen.values()), seen  # each case was exercised


def test_a_truncation_at_a_dead_end_bootstraps_only_unmasked(collected):
    """``max_rounds`` 1 from the corridor start: every env's first decision is the last of its
    maze. A move that ends at a dead end terminates in the paper's MDP (discount 0); charged,
    the maze is truncated and s' is the dead end itself: worth gamma x Q(s') unmasked, and 0
    with the mask (no frontier cluster to bootstrap from: ``final_mask`` is empty; masked, every
    env is at a dead end, takes its own cluster and stays there). A move east that leaves the
    dead end behind is truncated with a frontier ahead: gamma."""
    cfg, s0, _, _, run = collected
    s0 = s0.replace(env_params=s0.env_params.replace(max_rounds=1))
    s1, _ = run(s0)
    first = jax.tree_util.tree_map(lambda x: np.asarray(x)[:N], s1.buffer.data)
    info = _replay_env(cfg, s0, jnp.asarray(first.action)[None])[0][2]
    dead = np.asarray(info["dead_end"])
    bootstraps = ~dead | (cfg.charge_relocation and not cfg.action_mask)
    np.testing.assert_array_equal(first.discount, np.where(bootstraps, np.float32(0.9), 0.0))
    assert dead.any()
    np.testing.assert_array_equal(first.expert, -1)  # the start is a dead end
    if cfg.action_mask:
        assert dead.all() and (first.action == 12).all()
        np.testing.assert_array_equal(first.mask, 0)
        np.testing.assert_array_equal(first.next_mask, 0)


def test_masked_actions_are_frontier_clusters_or_the_own_cluster(collected):
    """Epsilon 1: with the mask every action is a uniform pick among the frontier clusters of
    the state it was taken in, or the own cluster (12) at a dead end (the first decision of
    every env is at one); unmasked, among the feasible clusters (``explore_feasible`` 1)."""
    cfg, s0, data, steps, _ = collected
    picked = np.zeros(25, int)
    for t, (*_, before) in enumerate(steps):
        allowed = np.asarray((before.plan.frontier if cfg.action_mask else before.plan.feasible)[:, 0])
        action = data.action[t]
        has_move = allowed.any(-1)
        if cfg.action_mask:
            np.testing.assert_array_equal(action[~has_move], 12, err_msg=f"t={t}")
        assert allowed[has_move, action[has_move]].all(), t
        np.add.at(picked, action[has_move], 1)
    if cfg.action_mask:
        assert (data.action[0] == 12).all()  # every env starts at a dead end
    assert (picked > 0).sum() >= 2  # more than one cluster was drawn


def test_expert_slots_follow_the_reference_planner(collected):
    """``expert`` and ``next_expert`` against the NumPy reference planner on the states the run
    went through: the greedy cluster at s (-1 at a dead end) and at s', which after a charged
    relocation is the state the global planner walked the agent to (in the paper's MDP s' is
    the dead end itself, whose expert is -1). Slots whose maze ended are not checked (their s'
    is gone with the reset)."""
    cfg, s0, data, steps, _ = collected

    def greedy(state, e):
        plan = reference.ReferencePlan(np.asarray(state.agents.map[e, 0]), np.asarray(state.agents.pos[e, 0]))
        return -1 if plan.dead_end else plan.greedy_action

    checked_relocated = 0
    for t, (_, _, info, after, before) in enumerate(steps):
        dead, done = np.asarray(info["dead_end"]), np.asarray(info["maze_done"])
        for e in range(N):
            assert data.expert[t, e] == greedy(before, e), (t, e)
            if done[e]:
                continue
            if dead[e] and not cfg.charge_relocation:
                assert data.next_expert[t, e] == -1, (t, e)
            else:
                assert data.next_expert[t, e] == greedy(after, e), (t, e)
                checked_relocated += int(dead[e])
    assert (data.expert[0] == -1).all()  # the start is a dead end
    if cfg.charge_relocation:
        assert checked_relocated > 0


def test_dead_ends_truncations_and_new_mazes(collected):
    cfg, s0, data, steps, _ = collected
    for t, (_, _, info, after, _) in enumerate(steps):
        dead, trunc, done = (np.asarray(info[k]) for k in ("dead_end", "truncated", "maze_done"))
        relocation = np.asarray(info["relocation_reward"])
        nxt = np.asarray(steps[t + 1][0]) if t + 1 < len(steps) else None
        # With the mask, s' without a frontier cluster (a dead end) is worth 0 as a bootstrap.
        moves = np.asarray(info["final_mask"]).any(-1) | (not cfg.action_mask)
        for e in range(N):
            if trunc[e]:  # a time limit bootstraps from the old maze's last state
                assert data.discount[t, e] == np.float32(0.9 * moves[e]) and np.asarray(after.round[e]) == 0
            if dead[e] and not cfg.charge_relocation:  # the paper's local episode ends there
                assert data.discount[t, e] == 0.0 and bool(info["terminated"][e])
            if dead[e] and cfg.charge_relocation:  # the walk is charged and the maze goes on
                base = float(info["new_squares"][e] - info["steps"][e])
                assert float(data.reward[t, e]) == base + relocation[e]
                if not done[e]:
                    assert data.discount[t, e] == np.float32(0.9 * moves[e])
                    if nxt is not None:  # s' is the next decision's observation
                        np.testing.assert_array_equal(
                            data.next_obs["features"][t, e], nxt[e].astype(np.float16)
                        )
            if done[e]:  # a new maze: round 0, zeroed counters, a bank maze, the plan of its start
                assert int(after.round[e]) == 0 and int(after.metrics.decisions[e, 0]) == 0
                assert float(after.metrics.reward[e, 0]) == 0.0 and int(after.metrics.steps[e, 0]) == 0
                bank = np.asarray(s0.env_params.maze_bank)
                assert (bank == np.asarray(after.truth[e])).all(axis=(1, 2)).any()
                if nxt is not None and trunc[e]:  # s' is the old maze's, not the new one's first
                    assert not np.array_equal(data.next_obs["features"][t, e], nxt[e].astype(np.float16))


@pytest.mark.slow
def test_n_step_slots_are_built_from_the_one_step_ones():
    """With the same seed and no learning the actions are the same, so the 3-step run's slot at
    time t equals n_step_transition of the 1-step run's slots t, t+1, t+2 (ended episodes
    included)."""
    one_cfg = dqn.DQNConfig(**SMALL, charge_relocation=True)
    three_cfg = dataclasses.replace(one_cfg, n_step=3)
    runs = {}
    for cfg in (one_cfg, three_cfg):
        s1, _ = jax.jit(dqn.make_train(cfg))(jax.random.key(2))
        runs[cfg.n_step] = s1
    one = jax.tree_util.tree_map(lambda x: x.reshape(STEPS, N, *x.shape[1:]), runs[1].buffer.data)
    steps = _replay_env(one_cfg, jax.jit(dqn.make_init(one_cfg))(jax.random.key(2)), one.action)
    assert bool(jnp.any(jnp.stack([s[2]["maze_done"] for s in steps])))
    ends = jnp.stack([s[2]["terminated"] | s[2]["truncated"] for s in steps])  # [STEPS, N]
    three = runs[3].buffer.data
    assert int(runs[3].buffer.size) == (STEPS - 2) * N  # the first two steps only fill the window
    for t in range(STEPS - 2):
        window = jax.tree_util.tree_map(lambda x, t=t: jnp.swapaxes(x[t : t + 3], 0, 1), one)
        expected = dqn.n_step_transition(window, ends[t : t + 3].T, one_cfg.gamma)
        got = jax.tree_util.tree_map(lambda x, t=t: x[t * N : (t + 1) * N], three)
        for a, b in zip(jax.tree_util.tree_leaves(expected), jax.tree_util.tree_leaves(got), strict=True):
            np.testing.assert_allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), rtol=1e-6)
    d = np.asarray(three.discount)
    assert np.isclose(d, 0.9**3).any() and (d == 0).any()  # full windows and ended episodes


@pytest.mark.parametrize("masked", [False, True])
def test_loss_uses_online_argmax_and_target_value(masked, collected):
    cfg, _, data, _, _ = collected
    cfg = dataclasses.replace(cfg, action_mask=masked, demo_weight=0.0)
    batch = jax.tree_util.tree_map(lambda x: jnp.asarray(x.reshape(-1, *x.shape[2:])[:16]), data)
    # Random next-state masks (each with its first action), so that masking changes the argmax.
    bits = jax.random.bits(jax.random.key(5), (16,), jnp.uint32) & jnp.uint32(2**25 - 1) | jnp.uint32(1)
    batch = batch.replace(next_mask=bits)
    net = networks.from_config(cfg)
    online, target = (networks.init_params(cfg, jax.random.key(k)) for k in (10, 11))
    loss, _ = jax.jit(dqn.make_loss(cfg))(online, target, batch, 0.0)

    def by_hand(argmax_params, value_params, use_mask=masked):
        expand = lambda o: observations.expand(cfg.observation, o)  # noqa: E731
        q = net.apply(online, expand(batch.obs))
        nxt = expand(batch.next_obs)
        qa, qv = net.apply(argmax_params, nxt), net.apply(value_params, nxt)
        if use_mask:
            qa = jnp.where(packing.unpack_actions(batch.next_mask, 25), qa, -jnp.inf)
        best = jnp.argmax(qa, -1)
        y = cfg.reward_scale * batch.reward + batch.discount * qv[jnp.arange(16), best]
        return float(optax.huber_loss(q[jnp.arange(16), batch.action], y).mean())

    assert float(loss) == pytest.approx(by_hand(online, target), rel=1e-5)
    assert float(loss) != pytest.approx(by_hand(target, online), rel=1e-3)  # swapped: caught
    assert float(loss) != pytest.approx(by_hand(target, target), rel=1e-3)  # plain DQN: caught
    assert float(loss) != pytest.approx(by_hand(online, target, not masked), rel=1e-3)  # mask ignored


@pytest.mark.slow
def test_target_schedule_hard_and_soft():
    """The target equals online right after every multiple of target_period (tau 1), moves by
    tau (0.1) then, and is unchanged in between."""
    for tau in (1.0, 0.1):
        cfg = dqn.DQNConfig(
            **{**SMALL, "learning_starts": N, "explore_feasible": 0.0},
            grad_steps_per_iter=1,
            target_period=3,
            tau=tau,
        )
        state = jax.jit(dqn.make_init(cfg))(jax.random.key(4))
        iteration = jax.jit(dqn.make_iteration(cfg))
        before = state
        for _ in range(8):
            state, _ = iteration(before)
            k = int(state.grad_steps)
            if k == int(before.grad_steps):
                continue
            if k % 3 == 0:
                expected = jax.tree_util.tree_map(
                    lambda o, t, tau=tau: tau * o + (1 - tau) * t, state.params, before.target_params
                )
                for a, b in zip(
                    jax.tree_util.tree_leaves(state.target_params), jax.tree_util.tree_leaves(expected)
                ):
                    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6, atol=1e-7)
            else:
                for a, b in zip(
                    jax.tree_util.tree_leaves(state.target_params),
                    jax.tree_util.tree_leaves(before.target_params),
                ):
                    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
            before = state
        assert int(state.grad_steps) >= 6


def test_paper_config_keeps_the_papers_problem():
    """configs/paper.yaml: the map observation, no mask, -10 for infeasible picks, plain Double
    DQN with one-step returns, gamma 1, tau 1, Table I's rates, the paper's CNN width."""
    cfg = config_lib.build(config_lib.load_yaml("configs/paper.yaml"))
    assert (cfg.observation, cfg.action_mask, cfg.charge_relocation, cfg.n_step) == ("map", False, False, 1)
    assert (cfg.q_network, cfg.bootstrap, cfg.demo_weight, cfg.demo_weight_end) == ("cnn", "argmax", 0.0, 0.0)
    assert (cfg.gamma, cfg.tau, cfg.learning_rate, cfg.idle_reward) == (1.0, 1.0, 1e-4, 0.0)
    assert (cfg.size, cfg.env_steps_per_iter, cfg.features, cfg.explore_feasible) == (200, 5, (64, 64), 0.0)
    assert dqn.make_env(cfg).default_params.infeasible_reward == -10.0


@pytest.mark.slow
def test_masked_feature_agent_learns_to_agree_with_greedy():
    """A short masked, feature-observing run on 15x15 mazes: its argmax agrees with the greedy
    planner far more often than the own-cluster base rate (the share of decisions where greedy
    picks cluster 12), and more than at its start."""
    cfg = small_config(
        32,
        150,
        buffer_size=4096,
        learning_starts=256,
        batch_size=64,
        grad_steps_per_iter=2,
        learning_rate=1e-3,
        target_period=25,
        epsilon_start=0.5,
        epsilon_end=0.05,
        epsilon_decay_steps=32 * 60,
        observation="features",
        action_mask=True,
        charge_relocation=True,
        n_step=3,
        gamma=0.99,
        q_network="cluster",
        cluster_width=16,
        demo_weight=1.0,
        demo_weight_end=1.0,
        max_rounds=60,
    )
    _, metrics = jax.jit(dqn.make_train(cfg), compiler_options=OPTIMISED)(jax.random.key(0))
    agree = np.asarray(metrics["agree"])
    # The base rate along the greedy planner's own walks in the same MDP.
    env = dqn.make_env(cfg)
    s0 = jax.jit(dqn.make_init(cfg))(jax.random.key(0))

    @jax.jit
    def greedy_walk(state):
        def body(state, _):
            plan = state.plan
            action = plan.greedy_action[:, 0]
            _, state, *_ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(jax.random.key(0), 32), state, action, s0.env_params
            )
            return state, (action == 12, ~plan.dead_end[:, 0])

        return jax.lax.scan(body, state, None, 60)[1]

    own, decided = (np.asarray(x) for x in greedy_walk(s0.env_state))
    base = float(own[decided].mean())  # about 0.9 at 15x15: the nearest frontier is usually close
    first, last = agree[:5].mean(), agree[-20:].mean()
    assert last > first + 0.1, (first, last)
    assert 1 - last < 0.6 * (1 - base), (last, base)  # most of the own-cluster policy's misses fixed


@pytest.mark.slow
def test_paper_mode_trains_as_before():
    """The paper's options (map, no mask, one-step, -10, plain Double DQN) train bit for bit as
    before the options were added: actions, losses and parameters of a tiny run recorded from
    commit 7aa7f50 (the last one without them)."""
    cfg = small_config(
        4, 12, buffer_size=64, learning_starts=8,
        batch_size=8, features=(2, 4), max_rounds=5, gamma=1.0, tau=1.0, target_period=3,
        explore_feasible=0.0, epsilon_start=1.0, epsilon_end=0.0, epsilon_decay_steps=40, learning_rate=1e-3,
    )  # fmt: skip
    s, m = jax.jit(dqn.make_train(cfg))(jax.random.key(5))
    actions = [
        8, 2, 11, 5, 10, 16, 13, 1, 3, 14, 15, 17, 10, 18, 20, 15, 17, 14, 17, 20, 17, 17, 17, 17, 3, 17,
        10, 6, 17, 19, 16, 17, 14, 0, 17, 17, 15, 6, 6, 10, 10, 6, 6, 10, 16, 12, 16, 10,
    ]  # fmt: skip
    np.testing.assert_array_equal(np.asarray(s.buffer.data.action[:48]), actions)
    assert float(jnp.sum(s.buffer.data.reward)) == -407.0
    params = [-0.03181586414575577, 2.6555910110473633, -0.04667796939611435, 0.5695804953575134,
              -0.026069898158311844, -33.23191833496094]  # fmt: skip
    np.testing.assert_allclose(
        [float(jnp.sum(x)) for x in jax.tree_util.tree_leaves(s.params)], params, rtol=1e-5
    )
    loss = [0.05817823484539986, 0.1340094953775406, 0.28641632199287415, 0.3570963740348816,
            0.3790242373943329, 0.35493189096450806, 0.13299483060836792, 0.18040792644023895,
            0.3080289363861084, 0.2472207248210907, 0.4206300377845764]  # fmt: skip
    np.testing.assert_allclose(np.asarray(m["loss"])[1:], loss, rtol=1e-5)
