"""``ExplorationEnv``: the paper's single-agent training MDP, gymnax-style ``reset`` / ``step``
with automatic reset when a maze ends (the step and what a move earns: ``ExplorationEnv.step``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mars_jax.envs import (
    planners,
    rewards,
    swarm_metrics,
    walking,
)
from mars_jax.envs.base import BaseEnv, agent_at, with_agent
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import AgentState, EnvConfig, EnvParams, EnvState, Metrics, StepInfo
from mars_jax.world import batching


class _LocalMove(NamedTuple):
    """What the training MDP's local move did (``ExplorationEnv._local_move``)."""

    feasible: jax.Array  # bool: the action's cluster was feasible
    idle: jax.Array  # bool: feasible with 0 steps (the goal was the agent's own cell)
    steps: jax.Array  # int32
    new: jax.Array  # int32 new squares
    reward: jax.Array  # float32 Eq. 1 (or idle_reward)
    walk: walking.Walk  # the maps after the walk
    free_known: jax.Array  # int32 FREE cells known to the swarm after it
    pos: jax.Array  # int32[2] where the agent stands after it
    explored: jax.Array  # bool: the coverage is reached
    plan: planners.LocalPlan  # the local plan there
    obs: jax.Array  # the observation there
    dead_end: jax.Array  # bool: no frontier in the window (and the maze goes on)


class _Ends(NamedTuple):
    """How a transition of the training MDP ends (``ExplorationEnv._ends``)."""

    terminated: jax.Array  # bool
    truncated: jax.Array  # bool
    maze_done: jax.Array  # bool: the maze ended (a new one follows)


class _Relocation(NamedTuple):
    """The global planner's walk after a dead end (``ExplorationEnv._relocate_at_dead_end``)."""

    agent_map: jax.Array
    scanned: jax.Array
    swarm_map: jax.Array
    free_known: jax.Array
    pos: jax.Array
    steps: jax.Array  # int32: 0 where there was no dead end
    new: jax.Array
    reachable: jax.Array  # bool: a frontier cell was reachable


class ExplorationEnv(BaseEnv):
    """The paper's single-agent training MDP (``num_agents`` must be 1).

    ``step(key, state, action)`` with an int32 cluster action: an infeasible action earns
    ``params.infeasible_reward`` and the agent stays; a feasible one walks to the cluster's goal
    and earns new_squares - steps; a move of 0 steps (the goal is the agent's own cell: an
    "idle" move, ``info["idle"]``) earns ``params.idle_reward`` (default 0, Eq. 1 as written).
    A dead end after the move ends the local episode (``terminated``); the greedy global
    planner then moves the agent on before the next observation. With
    ``params.charge_relocation`` the planner's walk is charged to this transition instead and
    the episode goes on (``terminated`` only when the maze ends), so a maze's return is its
    evaluation reward. Reaching ``params.coverage`` ends the maze (``terminated``) and a new
    maze follows; ``params.max_rounds`` decisions in one maze truncate it (``truncated``).

    The state carries the local plan of the next decision (``EnvState.plan``): the plan after
    the move, made again only where the global planner moved the agent on or a new maze began
    (``planners.replan``), and used by the step, the observation and the masks; a state edited
    by hand needs ``with_plan``. With ``train=False`` the step follows Algorithm 1 instead (fallbacks,
    as ``SwarmEnv``; no plan is carried). Observations are ``observation_space()``'s;
    rewards and flags are scalars. ``info`` is a ``types.StepInfo`` record (read like gymnax's
    dict: ``info["terminated"]`` is ``info.terminated``). ``info.final_observation`` / ``final_mask`` are
    s' of the transition and its ``frontier_mask`` (``info["final_greedy_action"]``: the greedy
    local planner's cluster there, -1 at a dead end): after the move, before the relocation and
    before any new maze; with ``charge_relocation``, after the relocation while the maze goes on.
    """

    def __init__(self, cfg: EnvConfig | None = None, **overrides):
        super().__init__(cfg, **overrides)
        if self.cfg.num_agents != 1:
            raise ValueError(f"ExplorationEnv has one agent, got num_agents={self.cfg.num_agents}")
        self._swarm = SwarmEnv(self.cfg)

    def with_plan(self, state: EnvState) -> EnvState:
        """``state`` carrying the local plan at its agent's cell (train mode; unchanged otherwise)."""
        if not self.cfg.train:
            return state
        plan = planners.local_plan(state.agents.map[0], state.agents.pos[0], self.cfg)
        return state.replace(plan=jax.tree_util.tree_map(lambda x: x[None], plan))

    def new_maze(self, key, params, truth=None, starts=None) -> EnvState:
        return self.with_plan(super().new_maze(key, params, truth, starts).replace(plan=None))

    def reset(self, key: jax.Array, params: EnvParams | None = None):
        params = params or self.default_params
        state = self.new_maze(key, params)
        return self.observe(state)[0], state

    def step(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams | None = None):
        params = params or self.default_params
        if not self.cfg.train:
            obs, state, reward, done, info = self._swarm.step(key, state, jnp.reshape(action, (1,)), params)
            return obs[0], state, reward[0], done, info
        action = jnp.clip(jnp.asarray(action, jnp.int32), 0, self.cfg.num_actions - 1)
        move = self._local_move(state, action, params)
        reloc = self._relocate_at_dead_end(state, move)
        relocation = rewards.relocation(reloc.new, reloc.steps)
        charge = jnp.asarray(params.charge_relocation, bool)
        reward = move.reward + jnp.where(charge & move.dead_end, relocation, 0.0)
        ends = self._ends(state, move, reloc, charge, params)
        coverage = reloc.free_known / jnp.maximum(state.free_total, 1)  # of this maze
        state = self._moved(state, move, reloc, relocation)
        metrics = state.metrics  # the maze's counters, before any new maze
        state = self._auto_reset(ends.maze_done, state, params)
        obs, state, plan = self._next_decision(state, move, move.dead_end | ends.maze_done)
        go_on = charge & move.dead_end & ~ends.maze_done  # s' is the next decision
        final = lambda after_walk_on, after_move: jnp.where(go_on, after_walk_on, after_move)  # noqa: E731
        info = StepInfo(
            terminated=ends.terminated,
            truncated=ends.truncated,
            maze_done=ends.maze_done,
            feasible=move.feasible,
            idle=move.idle,
            new_squares=move.new,
            steps=move.steps,
            dead_end=move.dead_end,
            relocation_reward=jnp.where(move.dead_end, relocation, 0.0),
            coverage=coverage,
            metrics=metrics,
            final_observation=final(obs, move.obs),
            final_mask=final(plan.frontier, move.plan.frontier),
            final_greedy_action=final(planners.expert(plan), planners.expert(move.plan)),
        )
        return obs, state, reward, ends.terminated | ends.truncated, info

    def _ends(self, state: EnvState, move: _LocalMove, reloc: _Relocation, charge, params) -> _Ends:
        """How the transition ends: the paper's local episode at the coverage or a dead end
        (with ``charge`` only when the maze ends: the coverage after the relocation, or no
        frontier reachable), truncated at ``max_rounds`` decisions."""
        maze_over = self.explored(reloc.free_known, state.free_total, params) | (
            move.dead_end & ~reloc.reachable
        )
        terminated = jnp.where(charge, maze_over, move.explored | move.dead_end)
        truncated = ~terminated & (state.round + 1 >= params.max_rounds)
        return _Ends(terminated, truncated, maze_over | truncated)

    def _moved(self, state: EnvState, move: _LocalMove, reloc: _Relocation, relocation) -> EnvState:
        """``state`` after the move and any relocation: the agent, the maps, the counters."""
        agent = agent_at(state.agents, 0).replace(
            map=reloc.agent_map, scanned=reloc.scanned, pos=reloc.pos, last_new=move.new
        )
        return state.replace(
            agents=with_agent(state.agents, 0, agent),
            swarm_map=reloc.swarm_map,
            free_known=reloc.free_known,
            metrics=self._count(state.metrics, move, reloc, relocation, state.free_total),
            round=state.round + 1,
        )

    def _next_decision(self, state: EnvState, move: _LocalMove, relocated: jax.Array):
        """(obs, state carrying its plan, plan) of the next decision: those after the move,
        unless the global planner moved the agent on or a new maze began (``relocated``: only
        those items plan and observe again, ``batching.where_needed``)."""
        grid, pos = state.agents.map[0], state.agents.pos[0]
        plan = planners.replan(relocated, grid, pos, move.plan, self.cfg)
        state = state.replace(plan=jax.tree_util.tree_map(lambda x: x[None], plan))
        obs = batching.where_needed(self.view, relocated, move.obs, grid, pos, plan)
        return obs, state, plan

    def _local_move(self, state: EnvState, action: jax.Array, params: EnvParams) -> _LocalMove:
        """The agent walks to cluster ``action``'s goal (an infeasible action stays), scanning."""
        cfg = self.cfg
        agent: AgentState = agent_at(state.agents, 0)
        plan: planners.LocalPlan = agent_at(state.plan, 0)  # planned when this state was made
        feasible = plan.feasible[action]
        path, steps = planners.local_path(plan, plan.goal[action], cfg)
        steps = jnp.where(feasible, steps, 0)
        walked = walking.walk(
            state.truth, agent.map, agent.scanned, state.swarm_map, path, steps, cfg, one_map=True
        )  # one agent: its map is U
        free_known = state.free_known + walked.new_free
        idle = feasible & (steps == 0)  # the goal is the agent's own cell: it does not move
        reward = rewards.training_move(feasible, idle, walked.new, steps, params)
        pos = jnp.where(feasible, path[steps], agent.pos)
        explored = self.explored(free_known, state.free_total, params)
        after = planners.local_plan(walked.agent_map, pos, cfg)
        return _LocalMove(
            feasible=feasible,
            idle=idle,
            steps=steps,
            new=walked.new,
            reward=reward,
            walk=walked,
            free_known=free_known,
            pos=pos,
            explored=explored,
            plan=after,
            obs=self.view(walked.agent_map, pos, after),  # s' before any relocation or new maze
            dead_end=after.dead_end & ~explored,
        )

    def _relocate_at_dead_end(self, state: EnvState, move: _LocalMove) -> _Relocation:
        """At a dead end the greedy global planner walks the agent on (elsewhere: no walk)."""
        cfg, dead_end = self.cfg, move.dead_end
        path, steps, reachable = planners.greedy_global(
            move.walk.agent_map, jnp.where(dead_end, move.pos, -1), cfg
        )
        steps = jnp.where(dead_end, steps, 0)
        w = move.walk
        walked = walking.walk(
            state.truth, w.agent_map, w.scanned, w.swarm_map, path, steps, cfg, one_map=True
        )
        return _Relocation(
            agent_map=walked.agent_map,
            scanned=walked.scanned,
            swarm_map=walked.swarm_map,
            free_known=move.free_known + walked.new_free,
            pos=jnp.where(dead_end & reachable, path[steps], move.pos),
            steps=steps,
            new=walked.new,
            reachable=reachable,
        )

    @staticmethod
    def _count(m: Metrics, move: _LocalMove, reloc: _Relocation, relocation, free_total) -> Metrics:
        """The maze's counters after one transition (a move and any relocation; ``free_total``
        the maze's FREE cells)."""
        steps = m.steps + move.steps + reloc.steps
        # Levels the move reached get the makespan after it; those the relocation reached, after that.
        reached = swarm_metrics.reached(
            m.coverage_makespan, move.free_known, free_total, (m.steps + move.steps).max()
        )
        reached = swarm_metrics.reached(reached, reloc.free_known, free_total, steps.max())
        return Metrics(
            reward=m.reward + move.reward + relocation,
            steps=steps,
            decisions=m.decisions + 1,
            global_calls=m.global_calls + move.dead_end.astype(jnp.int32),
            fallbacks=m.fallbacks,
            infeasible=m.infeasible + (~move.feasible).astype(jnp.int32),
            new_squares=m.new_squares + move.new + reloc.new,
            new_own=m.new_own + move.new + reloc.new,  # one agent: G_i is U
            first_scan=m.first_scan,
            coverage_makespan=reached,
        )
