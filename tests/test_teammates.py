"""What teammates tell each other (mars_jax.envs.teammates) and the coordinated baseline
(policies.coordinated), by hand."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mars_jax.envs import policies, teammates
from mars_jax.envs.base import GREEDY
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvConfig, LocalPlan
from mars_jax.world import maps

L = 45


def corridor():
    truth = np.full((L, L), maps.WALL, np.int8)
    truth[22, 1:44] = maps.FREE
    return jnp.asarray(truth)


@pytest.mark.parametrize(
    "sharing,gap,told",
    [("intents", 5, True), ("intents", 25, False), ("radio", 25, True), ("maps", 5, False)],
    ids=["intents-meet", "intents-apart", "radio-apart", "maps-meet"],
)
def test_two_agents_tables_at_the_start(sharing, gap, told):
    """Two agents in the corridor ``gap`` cells apart (rendez-vous range 10): with ``intents``
    they tell each other where they stand when in range and not otherwise, the radio tells them
    at any range, the default ``maps`` never; each always knows itself (round 0)."""
    env = SwarmEnv(size=L, num_agents=2, sharing=sharing)
    starts = jnp.array([[22, 5], [22, 5 + gap]], jnp.int32)
    state = env.new_maze(jax.random.key(0), env.default_params, corridor(), starts)
    mates, rounds = np.asarray(state.agents.mates), np.asarray(state.agents.mates_turn)
    for i in range(2):
        assert rounds[i, i] == 0 and tuple(mates[i, i]) == tuple(np.asarray(starts[i]))
        other = 1 - i
        assert (rounds[i, other] == 0) == told
        if told:
            assert tuple(mates[i, other]) == tuple(np.asarray(starts[other]))


def test_a_meeting_passes_on_the_tables_and_a_pair_out_of_range_learns_nothing():
    """Three agents: 0 knew 2 at (1, 1) at turn 3; at turn 7, 0 and 1 meet (2 is out of range):
    both learn each other's position now and 1 learns 0's entry about 2, with its turn; 2
    learns nothing but itself."""
    mates = jnp.zeros((3, 3, 2), jnp.int32).at[0, 2].set(jnp.array([1, 1]))
    rounds = jnp.full((3, 3), -1, jnp.int32).at[0, 2].set(3)
    pos = jnp.array([[10, 10], [10, 14], [40, 40]], jnp.int32)
    near = jnp.array([[1, 1, 0], [1, 1, 0], [0, 0, 1]], bool)
    mates, rounds = teammates.update(mates, rounds, pos, near, jnp.int32(7), "intents")
    mates, rounds = np.asarray(mates), np.asarray(rounds)
    np.testing.assert_array_equal(rounds, [[7, 7, 3], [7, 7, 3], [-1, -1, 7]])
    assert tuple(mates[1, 0]) == (10, 10) and tuple(mates[0, 1]) == (10, 14)
    assert tuple(mates[1, 2]) == (1, 1)  # passed on from 0's table
    assert tuple(mates[2, 2]) == (40, 40)
    radio = np.asarray(
        teammates.update(jnp.zeros((3, 3, 2), jnp.int32), jnp.full((3, 3), -1), pos, near, 9, "radio")[1]
    )
    assert (radio == 9).all()


def _plan(frontier, goal_dist, goals):
    a = 25
    f = np.zeros(a, bool)
    d = np.full(a, -1, np.int32)
    g = np.zeros((a, 2), np.int32)
    if frontier:
        f[frontier], d[frontier], g[frontier] = True, goal_dist, goals
    first = frontier[0] if frontier else 0
    return LocalPlan(
        feasible=jnp.asarray(f)[None],
        frontier=jnp.asarray(f)[None],
        goal=jnp.asarray(g)[None],
        goal_dist=jnp.asarray(d)[None],
        dead_end=jnp.asarray([not f.any()]),
        greedy_goal=jnp.asarray(g[first])[None],
        greedy_action=jnp.asarray([first], jnp.int32),
        field=jnp.zeros((1, 1, 1), jnp.int16),
        origin=jnp.zeros((1, 2), jnp.int32),
    )


def test_coordinated_choice_on_a_hand_made_plan():
    """Agent 0 at (20, 20) has frontier clusters 11 (goal (20, 10), 10 steps) and 13 (goal
    (20, 32), 12 steps). Teammate 1 stands at (20, 7): 3 cells from goal 11, so with weight 1 and
    radius 10 cluster 11 scores 10 + 7 = 17 against 12 + 0: the agent leaves that side to its
    teammate. Not told of the teammate, or with weight 0, it takes the nearest (11); at a dead
    end, GREEDY."""
    env = SwarmEnv(size=L, num_agents=2)
    plan = _plan([11, 13], [10, 12], [[20, 10], [20, 32]])
    plan = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, x]), plan)  # agent 1's: the same
    pos = jnp.array([[20, 20], [20, 7]], jnp.int32)

    def state(known: bool):
        rounds = jnp.array([[0, 0 if known else -1], [0, 0]], jnp.int32)
        agents = SimpleNamespace(pos=pos, mates=jnp.stack([pos, pos]), mates_turn=rounds)
        return SimpleNamespace(plan=plan, agents=agents)

    act = lambda w, s: np.asarray(policies.coordinated(env, w, 10.0)(None, s))  # noqa: E731
    assert act(1.0, state(True))[0] == 13
    assert act(1.0, state(False))[0] == 11 and act(0.0, state(True))[0] == 11
    push = teammates.repulsion(plan.goal[0], pos, jnp.array([False, True]), 10.0)
    assert float(push[11]) == pytest.approx(7.0) and float(push[13]) == 0.0
    dead = SimpleNamespace(
        plan=jax.tree_util.tree_map(lambda x: jnp.concatenate([x, x]), _plan([], [], [])),
        agents=state(True).agents,
    )
    assert (act(1.0, dead) == GREEDY).all()


def test_unknown_sharing_names_the_closest():
    with pytest.raises(ValueError, match="did you mean 'radio'"):
        EnvConfig(sharing="radoi")


def test_tables_are_stamped_by_turn_so_a_merge_keeps_the_newest():
    """Entries heard within one round are told apart (``teammates.stamp``): after round 0 of
    three agents on the radio, every entry carries the last turn's stamp, 3. And a merge keeps
    the newest entry: 0 heard of 2 at P at turn 1; at turn 3, 2 stands at Q next to 1 (who is
    next to 0, not 2): 1 sees Q and 0 takes Q from 1, not its own older P."""
    env = SwarmEnv(size=L, num_agents=3, sharing="radio")
    starts = jnp.array([[22, 3], [22, 20], [22, 40]], jnp.int32)
    state = env.new_maze(jax.random.key(0), env.default_params, corridor(), starts)
    after, *_ = jax.jit(env.play_round)(state, jnp.full(3, GREEDY, jnp.int32), env.default_params)
    np.testing.assert_array_equal(np.asarray(after.agents.mates_turn), np.full((3, 3), 3))
    assert int(teammates.stamp(jnp.int32(2), jnp.int32(1), 3)) == 2 * 3 + 1 + 1
    mates = jnp.zeros((3, 3, 2), jnp.int32).at[0, 2].set(jnp.array([10, 30]))  # P
    turns = jnp.full((3, 3), -1, jnp.int32).at[0, 2].set(1)
    pos = jnp.array([[10, 10], [10, 18], [10, 26]], jnp.int32)  # 2 now at Q = (10, 26)
    near = jnp.array([[1, 1, 0], [1, 1, 1], [0, 1, 1]], bool)
    mates, turns = teammates.update(mates, turns, pos, near, jnp.int32(3), "intents")
    assert tuple(np.asarray(mates[1, 2])) == (10, 26) and tuple(np.asarray(mates[0, 2])) == (10, 26)
    assert int(turns[0, 2]) == 3
