"""The Double DQN pieces: targets, Polyak, epsilon, the replay buffer, the network, and a few
jitted iterations on 15x15 mazes (finite loss, parameters move, no retracing)."""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from tiny import OPTIMISED, small_config

from mars_jax.learn import dqn, networks, replay
from mars_jax.world import packing


def test_double_dqn_target_by_hand():
    reward = jnp.array([1.0, 2.0, -10.0, 0.5])
    terminal = jnp.array([False, True, False, False])  # row 2 truncated-or-running: bootstraps
    discount = 0.9 * (1.0 - terminal.astype(jnp.float32))
    q_online = jnp.array([[0.0, 5.0, 1.0], [9.0, 0.0, 0.0], [0.0, 0.0, 3.0], [2.0, 2.0, 1.0]])
    q_target = jnp.array([[7.0, -1.0, 4.0], [1.0, 1.0, 1.0], [0.5, 0.25, 2.0], [3.0, 8.0, 0.0]])
    y = dqn.double_dqn_targets(reward, discount, q_online, q_target, reward_scale=0.5)
    # argmax online: 1, 0, 2, 0 (first of the tie) -> target values -1, (terminal), 2, 3
    expected = [0.5 * 1.0 + 0.9 * -1.0, 0.5 * 2.0, 0.5 * -10.0 + 0.9 * 2.0, 0.5 * 0.5 + 0.9 * 3.0]
    np.testing.assert_allclose(y, expected, rtol=1e-6)
    # Double DQN differs from plain DQN (max of the target) on row 0: 4.0 would be used there.
    assert float(y[0]) != pytest.approx(0.5 + 0.9 * 4.0)
    # A mask limits the online argmax: row 0 without action 1 takes action 2 (online 1.0 > 0.0),
    # row 3 with only action 2 takes it; an empty mask (row 1) is irrelevant when terminal.
    mask = jnp.array([[True, False, True], [False, False, False], [True, True, True], [False, False, True]])
    y = dqn.double_dqn_targets(reward, discount, q_online, q_target, 0.5, mask)
    np.testing.assert_allclose(y, [0.5 + 0.9 * 4.0, 1.0, -5.0 + 1.8, 0.25 + 0.9 * 0.0], rtol=1e-6)


def test_large_margin_loss_by_hand():
    q = jnp.array([[1.0, 3.0, 2.0], [1.0, 3.0, 2.0], [0.0, 0.0, 5.0], [4.0, 0.0, 0.0]])
    expert = jnp.array([1, 2, 2, -1])
    # Row 0: the expert's is the best by more than the margin: max(1 + .5, 3, 2 + .5) - 3 = 0.
    # Row 1: max(1.5, 3.5, 2) - 2 = 1.5. Row 2: max(.5, .5, 5) - 5 = 0. Row 3: no expert: 0.
    np.testing.assert_allclose(dqn.large_margin_loss(q, expert, 0.5), [0.0, 1.5, 0.0, 0.0])
    # Masked: action 1 is out of row 1's mask, so only 1 + .5 competes: max(1.5, 2) - 2 = 0.
    mask = jnp.array([[True] * 3, [True, False, True], [True] * 3, [True] * 3])
    np.testing.assert_allclose(dqn.large_margin_loss(q, expert, 0.5, mask), [0.0, 0.0, 0.0, 0.0])


def _window(rewards, discounts, ends, gamma):
    """A one-env window of one-step transitions whose obs / next_obs name their time step."""
    n = len(rewards)
    t = jnp.arange(n)
    one = replay.Transition(
        obs={"t": t},
        action=t.astype(jnp.int32),
        reward=jnp.asarray(rewards, jnp.float32),
        discount=jnp.asarray(discounts, jnp.float32),
        next_obs={"t": t + 100},
        next_mask=(t + 1000).astype(jnp.uint32),
        mask=t.astype(jnp.uint32),
        expert=t.astype(jnp.int32),
        next_expert=(t + 10).astype(jnp.int32),
    )
    batch = jax.tree_util.tree_map(lambda x: x[None], one)
    out = dqn.n_step_transition(batch, jnp.asarray(ends)[None], gamma)
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[0], out)


def test_n_step_transition_by_hand():
    g = 0.5
    # No end in the window: r0 + g r1 + g^2 r2, bootstrap from s'_2 with g^2 * d_2 = g^3.
    out = _window([1.0, 2.0, 4.0], [g, g, g], [False, False, False], g)
    assert out.reward == 1 + g * 2 + g * g * 4 and out.discount == g**3
    assert out.next_obs["t"] == 102 and out.next_mask == 1002 and out.next_expert == 12
    assert out.obs["t"] == 0 and out.action == 0 and out.mask == 0 and out.expert == 0
    # A terminal at step 1: the return stops there and does not bootstrap (d_1 = 0).
    out = _window([1.0, 2.0, 4.0], [g, 0.0, g], [False, True, False], g)
    assert out.reward == 1 + g * 2 and out.discount == 0.0 and out.next_obs["t"] == 101
    # A truncation at step 0: r0 only, bootstrapping from s'_0 (final_observation) with d_0.
    out = _window([1.0, 2.0, 4.0], [g, g, g], [True, False, False], g)
    assert out.reward == 1.0 and out.discount == g and out.next_obs["t"] == 100
    # n = 1 is the one-step transition itself.
    out = _window([3.0], [0.0], [True], g)
    assert out.reward == 3.0 and out.discount == 0.0 and out.next_obs["t"] == 100


def test_polyak():
    online = {"w": jnp.array([1.0, 2.0]), "b": jnp.array(4.0)}
    target = {"w": jnp.array([3.0, -2.0]), "b": jnp.array(0.0)}
    one = dqn.polyak(online, target, 1.0)
    half = dqn.polyak(online, target, 0.5)
    np.testing.assert_array_equal(one["w"], online["w"])
    np.testing.assert_array_equal(one["b"], online["b"])
    np.testing.assert_allclose(half["w"], [2.0, 0.0])
    np.testing.assert_allclose(half["b"], 2.0)


def test_epsilon_schedule():
    cfg = dqn.DQNConfig(epsilon_start=1.0, epsilon_end=0.1, epsilon_decay_steps=1000)
    eps = dqn.epsilon_schedule(cfg)
    np.testing.assert_allclose([eps(0), eps(500), eps(1000), eps(10_000)], [1.0, 0.55, 0.1, 0.1], rtol=1e-6)


def _slots(start: int, n: int) -> dict:
    ids = jnp.arange(start, start + n)
    return {
        "obs": packing.pack_codes(jnp.broadcast_to((ids % 3).astype(jnp.int8)[:, None, None], (n, 5, 5))),
        "action": ids.astype(jnp.int32),
        "reward": ids.astype(jnp.float32),
    }


def test_buffer_wraps_around():
    buf = replay.init(10, jax.tree_util.tree_map(lambda x: x[0], _slots(0, 1)))
    buf = replay.add(buf, _slots(0, 4))
    assert int(buf.size) == 4 and int(buf.pointer) == 4
    buf = replay.add(buf, _slots(4, 4))
    buf = replay.add(buf, _slots(8, 4))  # ids 8, 9 fill the end; 10, 11 overwrite slots 0, 1
    assert int(buf.size) == 10 and int(buf.pointer) == 2
    np.testing.assert_array_equal(buf.data["action"], [10, 11, 2, 3, 4, 5, 6, 7, 8, 9])
    stored = packing.unpack_codes(buf.data["obs"])
    np.testing.assert_array_equal(stored[:, 0, 0], np.array([10, 11, 2, 3, 4, 5, 6, 7, 8, 9]) % 3)
    with pytest.raises(ValueError, match="does not fit"):
        replay.add(buf, _slots(0, 11))


@pytest.mark.parametrize("window", [2, 3, 5, 45])
def test_pack_unpack_round_trip(window):
    codes = jax.random.randint(jax.random.key(window), (7, window, window), 0, 4).astype(jnp.int8)
    packed = packing.pack_codes(codes)
    assert packed.dtype == jnp.uint8 and packed.shape == (7, -(-window * window // 4))
    np.testing.assert_array_equal(packing.unpack_codes(packed), codes)
    # By hand: codes 1, 2, 0, 3 in one byte are 1 + 2 * 4 + 0 * 16 + 3 * 64 = 201.
    np.testing.assert_array_equal(packing.pack_codes(jnp.array([[1, 2], [0, 3]], jnp.int8)), [201])


def test_mask_bits_round_trip():
    mask = jax.random.bernoulli(jax.random.key(3), 0.4, (50, 25))
    bits = packing.pack_actions(mask)
    assert bits.dtype == jnp.uint32
    np.testing.assert_array_equal(packing.unpack_actions(bits, 25), mask)
    assert int(packing.pack_actions(jnp.array([True, False, True]))) == 5
    assert int(packing.pack_actions(jnp.ones(25, bool))) == 2**25 - 1


def test_buffer_samples_only_written_slots():
    buf = replay.add(replay.init(64, jax.tree_util.tree_map(lambda x: x[0], _slots(0, 1))), _slots(100, 7))
    batch = replay.sample(buf, jax.random.key(0), 2000)
    seen = set(np.asarray(batch["action"]).tolist())
    assert seen == set(range(100, 107))  # every written one, nothing else (slots 7.. are zeros)
    np.testing.assert_array_equal(batch["reward"], np.asarray(batch["action"], np.float32))


def test_network_shapes_and_implementations_agree():
    obs = jax.random.randint(jax.random.key(1), (6, 45, 45), 0, 3).astype(jnp.int8)  # cell codes
    a = networks.QNetwork(features=(8, 12), implementation="im2col")
    b = networks.QNetwork(features=(8, 12), implementation="xla")
    params = a.init(jax.random.key(0), obs[:1])
    other = b.init(jax.random.key(0), obs[:1])
    assert jax.tree_util.tree_structure(params) == jax.tree_util.tree_structure(other)
    qa, qb = a.apply(params, obs), b.apply(params, obs)
    assert qa.shape == (6, 25) and qa.dtype == jnp.float32
    np.testing.assert_allclose(qa, qb, rtol=1e-4, atol=1e-5)
    # 45 -> 43 (3x3, stride 1) -> 21 (3x3, stride 2): the dense head sees 21 * 21 * 12 features.
    assert params["params"]["Dense_0"]["kernel"].shape == (21 * 21 * 12, 25)


def test_cluster_network_grid_layers_as_convolution_equal_the_patches():
    """``GridConv``'s two implementations share one parameter tree and initialisation (a Dense
    over 3x3 patches: the shipped model's) and agree to float rounding, the shipped model's
    greedy actions included."""
    from mars_jax.learn import checkpoint

    obs = jax.random.uniform(jax.random.key(3), (64, 25, 12), minval=-1.0, maxval=1.0)
    conv, cols = (networks.ClusterQNetwork(width=16, implementation=i) for i in ("xla", "im2col"))
    params = conv.init(jax.random.key(0), obs[:1])
    chex.assert_trees_all_equal(params, cols.init(jax.random.key(0), obs[:1]))
    assert params["params"]["grid_0"]["kernel"].shape == (9 * 16, 16)
    np.testing.assert_allclose(conv.apply(params, obs), cols.apply(params, obs), rtol=1e-5, atol=1e-5)
    model = Path(__file__).resolve().parent.parent / "checkpoints" / "default"
    cfg, shipped, _ = checkpoint.load_model(model)
    net = networks.from_config(cfg)
    assert net.implementation == "xla"
    q = net.apply(shipped, obs)
    q_cols = dataclasses.replace(net, implementation="im2col").apply(shipped, obs)
    np.testing.assert_allclose(q, q_cols, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(np.argmax(q, -1), np.argmax(q_cols, -1))
    with pytest.raises(ValueError, match="implementation must be one of"):
        networks.ClusterQNetwork(implementation="fft").init(jax.random.key(0), obs[:1])


def test_grid_conv_gradient_equals_autodiff_of_the_convolution():
    """``grid_conv``'s own gradient (patches for the kernel, a flipped convolution for the input)
    equals JAX's autodiff of the plain convolution and of the patches' product, outside a loop
    and inside ``lax.scan`` (where the trainer's gradient steps run)."""
    x = jax.random.normal(jax.random.key(0), (7, 5, 5, 6))
    kernel = jax.random.normal(jax.random.key(1), (3, 3, 6, 4))
    weight = jax.random.normal(jax.random.key(2), (7, 5, 5, 4))  # a loss that weighs every output
    plain = lambda x, k: networks._same_conv(x, k)
    cols = lambda x, k: (
        networks.patches(jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0))), 3, 1) @ k.reshape(-1, 4)
    )

    def grads(conv):
        return jax.grad(lambda x, k: jnp.sum(weight * jnp.tanh(conv(x, k))), argnums=(0, 1))

    def in_scan(conv):
        def body(carry, _):
            return carry, grads(conv)(*carry)

        return lambda x, k: jax.tree_util.tree_map(lambda g: g[-1], jax.lax.scan(body, (x, k), None, 2)[1])

    ours = jax.jit(grads(networks.grid_conv))(x, kernel)
    np.testing.assert_allclose(networks.grid_conv(x, kernel), plain(x, kernel), rtol=1e-6, atol=1e-6)
    for reference in (grads(plain), grads(cols), in_scan(plain)):
        for a, b in zip(ours, jax.jit(reference)(x, kernel), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    for a, b in zip(jax.jit(in_scan(networks.grid_conv))(x, kernel), ours, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6)
    # The whole network's gradient: the convolution's equals the patches' (one parameter tree).
    obs = jax.random.uniform(jax.random.key(3), (32, 25, 12), minval=-1.0, maxval=1.0)
    conv_net, cols_net = (networks.ClusterQNetwork(width=16, implementation=i) for i in ("xla", "im2col"))
    params = conv_net.init(jax.random.key(0), obs[:1])
    loss = lambda net: jax.grad(lambda p: jnp.sum(jnp.sin(net.apply(p, obs))))
    chex.assert_trees_all_close(loss(conv_net)(params), loss(cols_net)(params), rtol=1e-4, atol=1e-5)


def test_cell_conv_is_flax_conv_with_grid_conv_gradient():
    """``CellConv`` (the wavefront network's encoders) has ``nn.Conv``'s parameters (same init,
    so earlier models load) and forward numbers, and its gradient is nn.Conv's to rounding."""
    x = jax.random.normal(jax.random.key(0), (3, 9, 9, 4))
    flax_conv, ours = nn.Conv(5, (3, 3), padding="SAME"), networks.CellConv(5)
    params = flax_conv.init(jax.random.key(1), x)
    chex.assert_trees_all_equal(ours.init(jax.random.key(1), x), params)
    np.testing.assert_array_equal(ours.apply(params, x), flax_conv.apply(params, x))
    loss = lambda net: jax.grad(lambda p, x: jnp.sum(jnp.tanh(net.apply(p, x)) ** 2), argnums=(0, 1))
    chex.assert_trees_all_close(loss(ours)(params, x), loss(flax_conv)(params, x), rtol=1e-5, atol=1e-6)


def test_optimizer_clips_the_global_gradient_norm():
    """``dqn.optimizer``: an update on a gradient of norm 1000 equals the update on the same
    gradient scaled to ``max_grad_norm``. (After a first small step, so that Adam's moments have
    a history: a first Adam step alone is nearly blind to the gradient's scale.)"""
    cfg = dqn.DQNConfig(max_grad_norm=10.0)
    tx = dqn.optimizer(cfg)
    params = {"a": jnp.zeros((3, 4)), "b": jnp.zeros(5)}
    direction = {"a": jnp.arange(12.0).reshape(3, 4) - 5.0, "b": jnp.linspace(-2.0, 3.0, 5)}
    norm = optax.global_norm(direction)
    scaled = lambda s: jax.tree_util.tree_map(lambda g: g * (s / norm), direction)
    state = tx.update(jax.tree_util.tree_map(lambda g: 0.01 * jnp.ones_like(g), params), tx.init(params))[1]
    big, clipped, small = (tx.update(scaled(s), state, params)[0] for s in (1000.0, 10.0, 1.0))
    chex.assert_trees_all_close(big, clipped, rtol=1e-5)
    # the check can fail: an unclipped gradient of another norm moves Adam elsewhere
    assert not np.allclose(clipped["a"], small["a"], rtol=1e-2)
    unclipped = optax.adam(cfg.learning_rate)
    u_state = unclipped.update(
        jax.tree_util.tree_map(lambda g: 0.01 * jnp.ones_like(g), params), unclipped.init(params)
    )[1]
    u_big, u_clipped = (unclipped.update(scaled(s), u_state, params)[0] for s in (1000.0, 10.0))
    assert not np.allclose(u_big["a"], u_clipped["a"], rtol=1e-2)


def test_learning_rate_falls_linearly_over_the_gradient_steps_of_its_transitions():
    """``lr_decay_steps`` counts transitions: at 128 envs and 2 gradient steps an iteration,
    12,800 transitions are 200 Adam updates, from learning_rate to learning_rate_end, then flat.
    Adam's first step moves each weight by about the learning rate, so the rate is the one used."""
    cfg = dqn.DQNConfig(num_envs=128, grad_steps_per_iter=2, learning_rate=0.03, learning_rate_end=0.003,
                        lr_decay_steps=12_800)  # fmt: skip
    schedule = dqn.learning_rate(cfg)
    np.testing.assert_allclose([schedule(0), schedule(100), schedule(200), schedule(10_000)],
                               [0.03, 0.0165, 0.003, 0.003], rtol=1e-6)  # fmt: skip
    assert dqn.learning_rate(dqn.DQNConfig(learning_rate=0.03)) == 0.03
    params = {"a": jnp.ones(3)}
    tx = dqn.optimizer(cfg)
    state = tx.init(params)
    for _ in range(200):
        state = tx.update({"a": jnp.ones(3)}, state, params)[1]
    step = tx.update({"a": jnp.ones(3)}, tx.init(params), params)[0]["a"]
    late = tx.update({"a": jnp.ones(3)}, state, params)[0]["a"]
    np.testing.assert_allclose(step, -0.03, rtol=1e-4)
    np.testing.assert_allclose(late, -0.003, rtol=1e-3)


@pytest.mark.parametrize("network", [networks.QNetwork, networks.ClusterQNetwork])
def test_networks_encode_map_and_distance_observations_alike(network):
    """A distance observation whose only reachable cell is the agent's (path length 0) encodes
    to the map observation's float input (one-hot codes and the agent's cell): same Q-values."""
    codes = jax.random.randint(jax.random.key(2), (3, 45, 45), 0, 3).astype(jnp.int8)
    dist = jnp.full((3, 45, 45), 255, jnp.uint8).at[:, 22, 22].set(0)
    as_map, as_dist = network(observation="map"), network(observation="distance")
    params = as_map.init(jax.random.key(0), codes[:1])
    q = as_map.apply(params, codes)
    assert q.shape == (3, 25)
    np.testing.assert_array_equal(q, as_dist.apply(params, jnp.stack([codes.astype(jnp.uint8), dist], -1)))
    with pytest.raises(ValueError, match="'map' observation is int8, got float32"):
        as_map.apply(params, jnp.zeros((1, 45, 45, 4)))


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("size", 10, "size must be an integer >= 15"),
        ("num_envs", 0, "num_envs must be a positive integer"),
        ("gamma", 1.5, "gamma must be a number in"),
        ("learning_rate", -1.0, "learning_rate must be a positive number"),
        ("buffer_size", 8, "buffer_size"),
        ("conv", "fft", "conv must be one of"),
        ("features", (16,), "same, non-zero length"),
        ("tau", 0.0, "tau must be in"),
        ("lr_decay_steps", 1000, "learning_rate_end must be a positive number"),
    ],
)
def test_config_rejects_bad_values(key, value, match):
    with pytest.raises(ValueError, match=match):
        dqn.DQNConfig(**{key: value})


@pytest.fixture(scope="session")
def tiny_run():
    """A compiled 15x15, 8-env configuration and 6 iterations of it (learning from the 3rd)."""
    cfg = small_config(
        8, 6, buffer_size=64, learning_starts=16, batch_size=16, features=(4, 8), target_period=3,
        grad_steps_per_iter=2,  # test_iterations_learn_and_count counts them
    )  # fmt: skip
    init = jax.jit(dqn.make_init(cfg))
    run = jax.jit(chex.assert_max_traces(dqn.make_run(cfg, 3), n=1))
    s0 = init(jax.random.key(0))
    s1, m1 = run(s0)
    s2, m2 = run(s1)
    return cfg, run, s0, s1, s2, m1, m2


def test_iterations_learn_and_count(tiny_run):
    cfg, run, s0, s1, s2, m1, m2 = tiny_run
    assert int(s2.iteration) == 6 and int(s2.env_steps) == 48
    # Learning starts once 16 transitions are in (after the env step of iteration 1):
    # iterations 1..5 take 2 gradient steps each; iteration 0 logs no loss.
    assert int(s2.grad_steps) == 10
    assert np.isnan(np.asarray(m1["loss"][0])) and np.isfinite(np.asarray(m1["loss"][1:])).all()
    assert np.isfinite(np.asarray(m2["loss"])).all()
    moved = jax.tree_util.tree_map(lambda a, b: float(jnp.abs(a - b).max()), s0.params, s2.params)
    assert all(v > 0 for v in jax.tree_util.tree_leaves(moved))
    # target_period 3: the target was last copied at gradient step 9, so it differs from the
    # initial parameters.
    dense = lambda p: p["params"]["Dense_0"]["kernel"]
    assert not np.allclose(dense(s2.target_params), dense(s0.params))
    assert int(s2.buffer.size) == 48 and int(s2.buffer.pointer) == 48
    # The stored observations are the env's own (the first 8 slots are the reset observations).
    np.testing.assert_array_equal(s2.buffer.data.obs["codes"][:8], s0.obs["codes"])


def test_run_does_not_retrace(tiny_run):
    cfg, run, s0, s1, s2, m1, m2 = tiny_run
    run(s2)  # a third call with new values: assert_max_traces(n=1) raises on a retrace
    assert run._cache_size() == 1


@pytest.mark.slow
def test_train_is_pure_and_vmaps_over_seeds():
    cfg = small_config(
        4, 3, buffer_size=16, learning_starts=4, batch_size=4, features=(2, 2), grad_steps_per_iter=1
    )
    train = jax.jit(dqn.make_train(cfg))
    keys = jax.random.split(jax.random.key(7), 2)
    both, metrics = jax.jit(jax.vmap(dqn.make_train(cfg)))(keys)
    one, _ = train(keys[1])
    again, _ = train(keys[1])
    chex.assert_trees_all_equal(one.params, again.params)
    second = jax.tree_util.tree_map(lambda x: x[1], both.params)
    chex.assert_trees_all_close(second, one.params, rtol=1e-5, atol=1e-6)
    assert metrics["loss"].shape == (2, 3)
    kernels = both.params["params"]["Dense_0"]["kernel"]
    assert not np.allclose(kernels[0], kernels[1])


@pytest.mark.slow
def test_explore_feasible_draws_only_feasible_clusters():
    """With epsilon 1 and explore_feasible 1 every action is feasible."""
    cfg = dqn.DQNConfig(
        size=15, num_envs=16, total_steps=16 * 4, buffer_size=64, learning_starts=10**6,
        maze_bank=8, features=(2, 2), epsilon_start=1.0, epsilon_end=1.0, explore_feasible=1.0,
    )  # fmt: skip
    _, m1 = jax.jit(dqn.make_train(cfg))(jax.random.key(3))
    assert float(m1["infeasible"].max()) == 0.0
    # Not for want of infeasible clusters: uniform over the 25 clusters would mostly be infeasible.
    frontier = jax.jit(dqn.make_init(cfg))(jax.random.key(3)).env_state.plan.frontier
    assert float(frontier.mean()) < 0.5


@pytest.mark.slow
def test_short_run_learns_to_avoid_infeasible_actions():
    """Plain epsilon-greedy on 15x15 mazes: the greedy policy's infeasible-action rate in the
    training MDP falls clearly below the untrained network's."""
    from mars_jax.envs import policies

    cfg = small_config(
        32, 150, buffer_size=4096, learning_starts=256, batch_size=64, grad_steps_per_iter=2,
        learning_rate=1e-3, target_period=25, features=(4, 8), epsilon_decay_steps=32 * 100,
        explore_feasible=0.0, max_rounds=60,
    )  # fmt: skip
    init = dqn.make_init(cfg)
    train = dqn.make_train(cfg)
    env = dqn.make_env(cfg)

    @functools.partial(jax.jit, compiler_options=OPTIMISED)
    def before_after(key):
        start = init(key)
        end, metrics = train(key)
        # Both parameter sets through one rollout (vmapped): the program holds one copy of it.
        both = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), start.params, end.params)
        rate = lambda p: policies.train_mode_infeasible_rate(
            env, start.env_params, networks.from_config(cfg), p, jax.random.key(11), 32, 20
        )
        return jax.vmap(rate)(both), metrics

    (before, after), metrics = before_after(jax.random.key(0))
    assert float(before) > 0.5, before
    assert float(after) < 0.5 * float(before), (before, after)
    assert np.isfinite(np.asarray(metrics["loss"][-50:])).all()


def test_n_step_windows_ending_at_their_last_step_or_twice():
    g = 0.5
    # A termination at the window's last step: the whole return, no bootstrap (d_2 = 0).
    out = _window([1.0, 2.0, 4.0], [g, g, 0.0], [False, False, True], g)
    assert out.reward == 1 + g * 2 + g * g * 4 and out.discount == 0.0 and out.next_obs["t"] == 102
    # Two episode ends inside one window (a one-step episode follows the first): the return and
    # the bootstrap stop at the first end, nothing of the second episode leaks in.
    out = _window([1.0, 2.0, 4.0, 8.0], [g, 0.0, 0.0, g], [False, True, True, False], g)
    assert out.reward == 1 + g * 2 and out.discount == 0.0 and out.next_obs["t"] == 101
    assert out.next_mask == 1001 and out.next_expert == 11
    # A truncation then a termination: r0 only, bootstrapping from s'_0 with its d_0 = g.
    out = _window([1.0, 2.0, 4.0], [g, 0.0, g], [True, True, False], g)
    assert out.reward == 1.0 and out.discount == g and out.next_obs["t"] == 100


def _acting(masked: bool, explore_feasible: float = 0.0) -> dqn.DQNConfig:
    return dqn.DQNConfig(size=15, action_mask=masked, explore_feasible=explore_feasible)


# Three envs: frontier clusters {3, 7} and {5}, and a dead end (no frontier cluster); the
# feasible clusters hold them and a few more. Q is highest on a cluster outside each mask.
FRONTIER = np.zeros((3, 25), bool)
FRONTIER[0, [3, 7]] = FRONTIER[1, 5] = True
FEASIBLE = FRONTIER.copy()
FEASIBLE[0, [12, 20]] = FEASIBLE[1, 12] = FEASIBLE[2, [11, 12]] = True
Q = np.zeros((3, 25), np.float32)
Q[:, 24] = 9.0  # outside every mask
Q[0, 7], Q[0, 3] = 2.0, 1.0
Q[1, 5] = -4.0  # the only frontier cluster, however low its value
Q[2, 0] = 5.0


def test_masked_acting_takes_the_argmax_among_frontier_clusters():
    """Epsilon 0: the argmax among the frontier clusters (7, 5), the own cluster (12) at a dead
    end; unmasked, the plain argmax (24 everywhere)."""
    keys = jax.random.split(jax.random.key(0), 4)
    args = (jnp.asarray(Q), jnp.asarray(FRONTIER), jnp.asarray(FEASIBLE), jnp.float32(0.0), keys)
    action, best = dqn.select_actions(_acting(True), *args)
    own = dqn.make_env(_acting(True)).cfg.own_cluster
    assert own == 12
    np.testing.assert_array_equal(action, [7, 5, own])
    np.testing.assert_array_equal(best, [7, 5, own])
    action, best = dqn.select_actions(_acting(False), *args)
    np.testing.assert_array_equal(action, [24, 24, 24])


@pytest.mark.parametrize(
    ("masked", "explore_feasible", "allowed"),
    [
        (True, 0.0, [{3, 7}, {5}, {12}]),  # frontier clusters; the own cluster at a dead end
        (False, 1.0, [{3, 7, 12, 20}, {5, 12}, {11, 12}]),  # feasible clusters
        (False, 0.0, [set(range(25))] * 3),  # the paper's epsilon-greedy: any cluster
    ],
)
def test_exploration_draws_uniformly_from_its_set(masked, explore_feasible, allowed):
    """Epsilon 1 over 3000 draws: every pick is in the env's set and each member is drawn."""
    draws = 3000
    select = jax.jit(
        jax.vmap(
            lambda k: dqn.select_actions(
                _acting(masked, explore_feasible),
                jnp.asarray(Q),
                jnp.asarray(FRONTIER),
                jnp.asarray(FEASIBLE),
                jnp.float32(1.0),
                jax.random.split(k, 4),
            )[0]
        )
    )
    actions = np.asarray(select(jax.random.split(jax.random.key(1), draws)))  # [draws, 3]
    for env, members in enumerate(allowed):
        counts = np.bincount(actions[:, env], minlength=25)
        assert set(np.nonzero(counts)[0]) == members, env
        expected = draws / len(members)
        assert np.all(np.abs(counts[sorted(members)] - expected) < 5 * np.sqrt(expected) + 1), counts


class Lookup(nn.Module):
    """Q(s, a) = scale * s[a, 0]: the first feature of each cluster, so a loss is arithmetic."""

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return obs[..., 0] * self.param("scale", nn.initializers.ones, ())


@dataclasses.dataclass(frozen=True)
class LookupConfig(dqn.DQNConfig):
    """A run whose network is ``Lookup`` (``networks.from_config`` builds it: see below)."""


@pytest.fixture(autouse=True)
def _lookup_networks(monkeypatch):
    """``networks.from_config`` builds ``Lookup`` for a ``LookupConfig``, the real network otherwise."""
    real = networks.from_config
    monkeypatch.setattr(
        networks, "from_config", lambda c: Lookup() if isinstance(c, LookupConfig) else real(c)
    )


def _lookup_batch(q_s, q_next, action, reward, discount, expert, next_expert, mask=None, next_mask=None):
    """A replay batch whose observations' first feature holds the given values (float16-exact)."""

    def obs(values):
        x = np.zeros((len(values), 25, 12), np.float32)
        x[:, :, 0] = values
        return {"features": jnp.asarray(x, jnp.float16)}

    b = len(action)
    bits = lambda m: packing.pack_actions(jnp.ones((b, 25), bool) if m is None else jnp.asarray(m))  # noqa: E731
    return replay.Transition(
        obs=obs(q_s), action=jnp.asarray(action, jnp.int32), reward=jnp.asarray(reward, jnp.float32),
        discount=jnp.asarray(discount, jnp.float32), next_obs=obs(q_next), next_mask=bits(next_mask),
        mask=bits(mask), expert=jnp.asarray(expert, jnp.int32),
        next_expert=jnp.asarray(next_expert, jnp.int32),
    )  # fmt: skip


def _rows(*entries):
    """float32[len(entries), 25]: zeros but ``{action: value}`` per row."""
    out = np.zeros((len(entries), 25), np.float32)
    for i, row in enumerate(entries):
        for a, v in row.items():
            out[i, a] = v
    return out


ONLINE = {"params": {"scale": jnp.float32(1.0)}}
TARGET = {"params": {"scale": jnp.float32(2.0)}}  # Q_target = 2 x Q_online on the same state


def _huber(x):
    return 0.5 * x * x if abs(x) <= 1.0 else abs(x) - 0.5


def test_demonstration_loss_by_hand():
    """Three transitions, Double DQN target and DQfD's margin term (margin 0.8), by hand.

    Row 0: Q(s) = {3: 2, 5: 1}, took 5, expert 3 (already best by more than the margin: 0).
    Row 1: Q(s) = {6: 1.5}, took 6, expert 4 (Q 0): max(1.5 + .8, 0) - 0 = 2.3.
    Row 2: no expert (-1): no margin, and not counted in the mean (2.3 / 2, not / 3).
    Targets: Q_online(s') = {7: 1, 9: 3} in every row, Q_target twice that; r = 4, 0, -2.
    """
    cfg = LookupConfig(size=15, observation="features", q_network="cluster", demo_weight=2.0, demo_margin=0.8)
    q_s = _rows({3: 2.0, 5: 1.0}, {6: 1.5}, {0: 0.5})
    q_next = _rows(*[{7: 1.0, 9: 3.0}] * 3)
    batch = _lookup_batch(q_s, q_next, [5, 6, 0], [4.0, 0.0, -2.0], [0.5, 0.25, 0.0], [3, 4, -1], [7, 7, 9])
    loss_fn = jax.jit(dqn.make_loss(cfg))
    # y = 0.1 r + d * Q_target(s', argmax Q_online(s') = 9) = 0.1 r + d * 6
    y = [0.4 + 0.5 * 6.0, 0.0 + 0.25 * 6.0, -0.2 + 0.0]
    td = np.mean([_huber(1.0 - y[0]), _huber(1.5 - y[1]), _huber(0.5 - y[2])])
    demo = (0.0 + 2.3) / 2
    for weight in (0.0, 2.0, 0.5):
        loss, (q_mean, margin) = loss_fn(ONLINE, TARGET, batch, jnp.float32(weight))
        assert float(margin) == pytest.approx(demo, rel=1e-6)
        assert float(loss) == pytest.approx(td + weight * demo, rel=1e-6)  # added, weighted
        assert float(q_mean) == pytest.approx(1.0, rel=1e-6)  # (1 + 1.5 + 0.5) / 3
    # The term's gradient is its own: on the scale (Q = scale x feature) it is row 1's
    # d(1.5 scale + 0.8 - 0 scale) / 2 = 0.75 (row 0's max is the expert's own Q: 0).
    grad = lambda w: jax.grad(lambda p: loss_fn(p, TARGET, batch, w)[0])(ONLINE)["params"]["scale"]  # noqa: E731
    assert float(grad(jnp.float32(1.0)) - grad(jnp.float32(0.0))) == pytest.approx(1.5 / 2, rel=1e-5)


def test_demonstration_loss_allows_the_expert_under_the_mask():
    """With ``action_mask`` the margin's max runs over the frontier clusters and the expert's,
    even where the mask leaves the expert out: row 0's mask {0} holds only Q -3, so the term
    is max(-3 + .8, Q(a_E) = 0) - 0 = 0 (not -2.2); row 1's mask {1} keeps 6 out: max(1 + .8,
    0) - 0 = 1.8 instead of 2.3. The target's argmax is masked too (row 0: {7} -> 2 x 1)."""
    cfg = LookupConfig(
        size=15, observation="features", q_network="cluster", demo_weight=1.0, action_mask=True
    )
    q_s = _rows({0: -3.0, 5: 1.0}, {1: 1.0, 6: 1.5})
    q_next = _rows({7: 1.0, 9: 3.0}, {7: 1.0, 9: 3.0})
    mask = np.zeros((2, 25), bool)
    mask[0, 0] = mask[1, 1] = True
    next_mask = np.zeros((2, 25), bool)
    next_mask[0, 7] = next_mask[1, [7, 9]] = True
    batch = _lookup_batch(q_s, q_next, [5, 1], [4.0, 0.0], [0.5, 0.5], [4, 4], [7, 7], mask, next_mask)
    loss, (_, margin) = jax.jit(dqn.make_loss(cfg))(ONLINE, TARGET, batch, jnp.float32(1.0))
    assert float(margin) == pytest.approx((0.0 + 1.8) / 2, rel=1e-6)
    y = [0.4 + 0.5 * 2.0, 0.0 + 0.5 * 6.0]
    td = np.mean([_huber(1.0 - y[0]), _huber(1.0 - y[1])])
    assert float(loss) == pytest.approx(td + 0.9, rel=1e-6)


def test_greedy_bootstrap_by_hand():
    """``bootstrap: greedy``: y = 0.1 r + d * Q_target(s', a_E(s')), 0 where s' has no expert
    (-1: a dead end); the online argmax plays no part (row 0's argmax is 9, its expert 7)."""
    cfg = LookupConfig(size=15, observation="features", q_network="cluster", bootstrap="greedy")
    q_s = _rows({5: 1.0}, {6: 1.5}, {0: 0.5})
    # Row 2's s' values every cluster (cluster 0, where a clipped -1 would read, at 1): its
    # target must still not bootstrap.
    q_next = _rows({7: 1.0, 9: 3.0}, {7: 1.0, 9: 3.0}, {0: 1.0, 7: 1.0, 9: 3.0})
    batch = _lookup_batch(q_s, q_next, [5, 6, 0], [4.0, 0.0, -2.0], [0.5, 0.5, 0.5], [3, 4, -1], [7, 9, -1])
    loss, _ = jax.jit(dqn.make_loss(cfg))(ONLINE, TARGET, batch, jnp.float32(0.0))
    y = [0.4 + 0.5 * 2.0, 0.0 + 0.5 * 6.0, -0.2 + 0.0]
    td = np.mean([_huber(1.0 - y[0]), _huber(1.5 - y[1]), _huber(0.5 - y[2])])
    assert float(loss) == pytest.approx(td, rel=1e-6)


def test_demonstration_weight_schedule():
    """Linear from ``demo_weight`` to ``demo_weight_end`` over ``demo_decay_steps`` transitions,
    then constant; 0 decay steps is the end weight from the first transition on (the start
    weight only at 0)."""
    cfg = dqn.DQNConfig(demo_weight=2.0, demo_weight_end=0.5, demo_decay_steps=1000)
    w = dqn.demo_schedule(cfg)
    np.testing.assert_allclose([w(0), w(400), w(1000), w(5000)], [2.0, 1.4, 0.5, 0.5], rtol=1e-6)
    w = dqn.demo_schedule(dataclasses.replace(cfg, demo_decay_steps=0))
    np.testing.assert_allclose([w(0), w(1), w(512)], [2.0, 0.5, 0.5], rtol=1e-6)


@pytest.mark.slow
def test_iteration_weighs_the_demonstrations_by_the_schedule_at_its_transitions():
    """One iteration of a config whose weight falls 3 -> 1 over 32 transitions, from the same
    state but for the transitions counted so far (0 and 32; epsilon constant, so the actions,
    the batch and the margin term are the same): the losses lie (w(8) - w(40)) x margin apart,
    w(8) = 2.5 and w(40) = 1 (the weight at the transitions collected, 8 more each)."""
    cfg = LookupConfig(
        size=15, num_envs=8, maze_bank=8, buffer_size=64, learning_starts=8, batch_size=8,
        grad_steps_per_iter=1, observation="features", q_network="cluster", epsilon_start=1.0,
        epsilon_end=1.0, demo_weight=3.0, demo_weight_end=1.0, demo_decay_steps=32,
    )  # fmt: skip
    state = jax.jit(dqn.make_init(cfg))(jax.random.key(0))
    state = state.replace(params=ONLINE, target_params=TARGET, opt_state=dqn.optimizer(cfg).init(ONLINE))
    iteration = jax.jit(dqn.make_iteration(cfg))
    _, early = iteration(state)
    _, late = iteration(state.replace(env_steps=jnp.int32(32)))
    assert float(early["learned"]) == 1.0 and float(early["demo_loss"]) > 0
    assert float(early["demo_loss"]) == float(late["demo_loss"])
    gap = float(early["loss"] - late["loss"])
    assert gap == pytest.approx(1.5 * float(late["demo_loss"]), rel=1e-5)


def test_wavefront_grows_the_step_to_the_bfs_path_length():
    """``networks.wavefront`` with a 0/1 gate: step^d, d the path length from the centre through
    gated cells (a plain deque BFS), for cells within the iterations; 0 beyond and where walled."""
    from mars_jax.testing import reference

    rng = np.random.default_rng(0)
    free = rng.random((4, 15, 15)) < 0.7
    free[:, 7, 7] = True
    v = np.asarray(networks.wavefront(jnp.asarray(free, jnp.float32), jnp.full(4, 0.9), 12))
    for b in range(4):
        d = reference.bfs_distances(free[b], (7, 7), max_dist=12)
        np.testing.assert_allclose(v[b], np.where(d >= 0, 0.9 ** np.maximum(d, 0), 0.0), rtol=1e-5)
    # one weight per direction: step[n] weighs the value coming from neighbour n (up, down, left, right)
    row = np.zeros((1, 15, 15), np.float32)
    row[0, 7, :] = 1.0
    v = np.asarray(networks.wavefront(jnp.asarray(row), jnp.array([0.1, 0.2, 0.5, 0.8]), 6))[0]
    np.testing.assert_allclose(v[7, 7 + 3], 0.5**3, rtol=1e-6)  # moving right reads the left neighbour
    np.testing.assert_allclose(v[7, 7 - 2], 0.8**2, rtol=1e-6)
    np.testing.assert_allclose(v[7, 13], 0.5**6, rtol=1e-6)  # 6 steps, 6 iterations: reached
    assert v[7, 14] == 0 and v[7, 0] == 0 and v[6].max() == 0  # 7 steps away; walled off


def test_wavefront_network_q_values_are_path_lengths_with_hand_set_weights():
    """Gate 1 on FREE cells and ~0 elsewhere, no frontier score, no bias: cluster a's Q-value is
    log(0.9) times the shortest path from the agent to the cluster's nearest FREE cell."""
    from mars_jax.testing import reference

    codes = jax.random.choice(jax.random.key(3), jnp.array([1, 1, 1, 2], jnp.int8), (2, 45, 45))
    codes = codes.at[:, 22, 22].set(1)
    net = networks.WavefrontQNetwork(iterations=20, hidden=2)
    params = jax.tree_util.tree_map(jnp.zeros_like, net.init(jax.random.key(0), codes[:1]))
    p = params["params"]
    p["gate_cells"]["kernel"] = p["gate_cells"]["kernel"].at[1, 1, 1, 0].set(1.0)  # unit 0: FREE
    p["gate"]["kernel"] = p["gate"]["kernel"].at[0, 0].set(40.0)
    p["gate"]["bias"] = p["gate"]["bias"].at[0].set(-20.0)
    p["step"] = jnp.full(4, 0.9)
    p["scale"] = jnp.ones(())
    q = np.asarray(net.apply(params, codes))
    for b in range(2):
        d = reference.bfs_distances(np.asarray(codes[b]) == 1, (22, 22), max_dist=20)
        per_cluster = np.where(d >= 0, d, 10**6).reshape(5, 9, 5, 9).min(axis=(1, 3)).ravel()
        near = per_cluster < 10**6
        assert near.sum() >= 9
        np.testing.assert_allclose(q[b][near], per_cluster[near] * np.log(0.9), rtol=1e-4, atol=1e-4)
        assert (q[b][~near] < 20 * np.log(0.9) - 5).all()  # no FREE cell within reach scores far lower


def test_wavefront_network_batches_and_comes_from_the_config():
    codes = jax.random.randint(jax.random.key(2), (3, 45, 45), 0, 3).astype(jnp.int8)
    net = networks.WavefrontQNetwork(iterations=6, hidden=4)
    params = net.init(jax.random.key(0), codes[:1])
    q = net.apply(params, codes)
    assert q.shape == (3, 25) and bool(jnp.all(jnp.isfinite(q)))
    np.testing.assert_allclose(q[1:2], net.apply(params, codes[1:2]), rtol=1e-6)
    cfg = dqn.DQNConfig(observation="map", q_network="wavefront", wavefront_iterations=5, wavefront_hidden=3)
    built = networks.from_config(cfg)
    assert isinstance(built, networks.WavefrontQNetwork) and (built.iterations, built.hidden) == (5, 3)
    # one step weight for the four directions: a scalar parameter, the Q-values of four equal ones
    shared = networks.from_config(dataclasses.replace(cfg, wavefront_shared_step=True))
    s_params = shared.init(jax.random.key(0), codes[:1])
    assert s_params["params"]["step"].shape == () and params["params"]["step"].shape == (4,)
    four = jax.tree_util.tree_map(lambda x: x, s_params)
    four["params"]["step"] = jnp.full(4, 0.8)
    s_params["params"]["step"] = jnp.asarray(0.8)
    np.testing.assert_allclose(shared.apply(s_params, codes), built.apply(four, codes), rtol=1e-6)
    with pytest.raises(ValueError, match="q_network wavefront needs a map observation; features"):
        dqn.DQNConfig(observation="features", q_network="wavefront")
    with pytest.raises(ValueError, match="wavefront_iterations must be a positive integer"):
        dqn.DQNConfig(observation="map", q_network="wavefront", wavefront_iterations=0)


def test_wavefront_code_skip_starts_as_the_plain_network_and_alone_gives_path_lengths():
    """``wavefront_code_skip``: zero weights at first (the plain network's Q-values), and with the
    encoders silenced its gate weights on the cell's code make Q log(0.9) times the BFS path length."""
    from mars_jax.testing import reference

    codes = jax.random.choice(jax.random.key(5), jnp.array([1, 1, 1, 2], jnp.int8), (2, 45, 45))
    codes = codes.at[:, 22, 22].set(1)
    cfg = dqn.DQNConfig(observation="map", q_network="wavefront", wavefront_iterations=20, wavefront_hidden=2)
    plain, skip = (
        networks.from_config(cfg),
        networks.from_config(dataclasses.replace(cfg, wavefront_code_skip=True)),
    )
    p_plain, p_skip = plain.init(jax.random.key(0), codes[:1]), skip.init(jax.random.key(0), codes[:1])
    assert p_skip["params"]["gate_code"]["kernel"].shape == (4, 1)
    np.testing.assert_allclose(skip.apply(p_skip, codes), plain.apply(p_plain, codes), rtol=1e-6)
    params = jax.tree_util.tree_map(jnp.zeros_like, p_skip)
    p = params["params"]
    p["gate_code"]["kernel"] = p["gate_code"]["kernel"].at[1, 0].set(40.0)  # channel 1: FREE
    p["gate"]["bias"] = p["gate"]["bias"].at[0].set(-20.0)
    p["step"], p["scale"] = jnp.full(4, 0.9), jnp.ones(())
    q = np.asarray(skip.apply(params, codes))
    for b in range(2):
        d = reference.bfs_distances(np.asarray(codes[b]) == 1, (22, 22), max_dist=20)
        per_cluster = np.where(d >= 0, d, 10**6).reshape(5, 9, 5, 9).min(axis=(1, 3)).ravel()
        near = per_cluster < 10**6
        np.testing.assert_allclose(q[b][near], per_cluster[near] * np.log(0.9), rtol=1e-4, atol=1e-4)


def test_wavefront_gate_prior_and_pool_temperature():
    """``wavefront_gate_prior`` p: the gate's code weights start at -p, +p, -p, 0 (UNKNOWN, FREE,
    WALL, the agent's cell); ``wavefront_pool_temperature`` t: a cluster's Q-value is
    t logsumexp(score / t) over its cells, which tends to the best cell's as t falls."""
    codes = jax.random.randint(jax.random.key(6), (2, 45, 45), 0, 3).astype(jnp.int8)
    cfg = dqn.DQNConfig(observation="map", q_network="wavefront", wavefront_iterations=6, wavefront_hidden=3)
    primed = networks.from_config(
        dataclasses.replace(cfg, wavefront_code_skip=True, wavefront_gate_prior=3.0)
    )
    kernel = primed.init(jax.random.key(0), codes[:1])["params"]["gate_code"]["kernel"]
    np.testing.assert_array_equal(kernel[:, 0], [-3.0, 3.0, -3.0, 0.0])
    plain = networks.from_config(cfg)
    params = plain.init(jax.random.key(0), codes[:1])
    q_max = np.asarray(plain.apply(params, codes))
    for t, tol in ((1.0, None), (0.01, 0.05)):
        soft = networks.from_config(dataclasses.replace(cfg, wavefront_pool_temperature=t))
        q = np.asarray(soft.apply(params, codes))
        assert (q >= q_max - 1e-4).all()  # a logsumexp is at least the max
        if tol is None:
            assert (q - q_max).max() > 0.1  # and at t = 1 above it where cells are near the best
        else:
            np.testing.assert_allclose(q, q_max, atol=tol)
    with pytest.raises(ValueError, match="wavefront_gate_prior starts the code path"):
        dataclasses.replace(cfg, wavefront_gate_prior=2.0)
    with pytest.raises(ValueError, match="wavefront_pool_temperature must be a non-negative number"):
        dataclasses.replace(cfg, wavefront_pool_temperature=-1.0)


def test_wavefront_value_head_shifts_every_q_value_by_one_state_value():
    """``wavefront_value``: the same ranking network (the same initial weights) plus V(s), one
    number per state added to all 25 Q-values, which moves with the map's contents."""
    codes = jax.random.randint(jax.random.key(4), (3, 45, 45), 0, 3).astype(jnp.int8)
    cfg = dqn.DQNConfig(observation="map", q_network="wavefront", wavefront_iterations=6, wavefront_hidden=4)
    plain, valued = (
        networks.from_config(cfg),
        networks.from_config(dataclasses.replace(cfg, wavefront_value=True)),
    )
    p_plain = plain.init(jax.random.key(0), codes[:1])
    p_valued = valued.init(jax.random.key(0), codes[:1])
    assert set(p_valued["params"]) - set(p_plain["params"]) == {"value_cells", "value_hidden", "value"}
    for name, leaf in p_plain["params"].items():  # adding the head leaves the others' initialisation
        chex.assert_trees_all_equal(leaf, p_valued["params"][name])
    shift = np.asarray(valued.apply(p_valued, codes) - plain.apply(p_plain, codes))
    np.testing.assert_allclose(shift, np.broadcast_to(shift[:, :1], shift.shape), atol=1e-5)
    assert np.ptp(shift[:, 0]) > 1e-4  # a state value, not a constant


def test_wavefront_gradient_equals_autodiff_of_the_plain_loop():
    """The wavefront's own backward loop gives JAX's gradient of the same steps written plainly."""

    def plain(gate, step, iterations):
        s = gate.shape[-1]
        v = jnp.broadcast_to(jnp.zeros((s, s)).at[s // 2, s // 2].set(1.0), gate.shape)
        for _ in range(iterations):
            pad = jnp.pad(v, ((0, 0), (1, 1), (1, 1)))
            n = (pad[:, :-2, 1:-1], pad[:, 2:, 1:-1], pad[:, 1:-1, :-2], pad[:, 1:-1, 2:])
            best = jnp.max(jnp.stack([w * x for w, x in zip(step, n)]), axis=0)
            v = jnp.maximum(v, gate * best)
        return v

    keys = jax.random.split(jax.random.key(5), 3)
    gate = jax.random.uniform(keys[0], (2, 11, 11), minval=0.05, maxval=1.0)
    step = jax.random.uniform(keys[1], (4,), minval=0.5, maxval=1.0)
    weights = jax.random.normal(keys[2], (2, 11, 11))
    for loss in (lambda v: jnp.sum(weights * v), lambda v: jnp.sum(weights * jnp.log(v + 1e-12))):
        ours = jax.grad(lambda g, w, f=loss: f(networks.wavefront(g, w, 7)), argnums=(0, 1))(gate, step)
        theirs = jax.grad(lambda g, w, f=loss: f(plain(g, w, 7)), argnums=(0, 1))(gate, step)
        np.testing.assert_allclose(networks.wavefront(gate, step, 7), plain(gate, step, 7), rtol=1e-6)
        for a, b in zip(ours, theirs):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
