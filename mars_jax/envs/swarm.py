"""``SwarmEnv``: k agents following the paper's Algorithm 1, one ``step`` a round, gymnax-style
``reset(key, params) -> (obs, state)`` and ``step(key, state, actions, params) -> (obs, state,
rewards, done, info)``, with automatic reset when a maze ends. ``jax.vmap`` it over keys and
states to run many mazes at once.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from mars_jax.envs import (
    planners,
    rendezvous,
    rewards,
    swarm_metrics,
    teammates,
    walking,
)
from mars_jax.envs.base import BaseEnv, agent_at, with_agent
from mars_jax.envs.types import AgentState, EnvParams, EnvState, Metrics, SwarmInfo
from mars_jax.world import maps


class _Choice(NamedTuple):
    """An agent's decision in Algorithm 1 (``SwarmEnv._choose``)."""

    agent: AgentState  # with the loop check's memory updated
    goal: jax.Array  # int32[2] the local goal (unused at a dead end)
    dead_end: jax.Array  # bool: no frontier in the window (the global planner moves it)
    fallback: jax.Array  # bool: the action was replaced by the greedy goal (infeasible or a loop)
    infeasible: jax.Array  # bool: the action's cluster was infeasible


class SwarmEnv(BaseEnv):
    """k agents, Algorithm 1 (deploy mode): one ``step`` is one round, agents act in turn.

    ``actions`` int32[k] are cluster indices (or ``GREEDY``); an infeasible or looping choice is
    replaced by the greedy local planner, a dead end calls the greedy global planner, and the
    maze ends when the swarm knows ``params.coverage`` of its FREE cells (or after
    ``params.max_rounds`` rounds). Rewards float32[k] are each agent's Eq. 1 reward this round.
    ``EnvConfig.new_squares`` / ``step_cost`` / ``stop`` choose other readings of Eq. 1 and of
    the stop (docs/rules.md has the defaults); ``params.comm_range`` sets the rendez-vous range.
    """

    def reset(self, key: jax.Array, params: EnvParams | None = None):
        params = params or self.default_params
        state = self.new_maze(key, params)
        return self.observe(state), state

    def with_plans(self, state: EnvState) -> EnvState:
        """``state`` carrying every agent's local plan at the start of a round, so that the
        observation, the policy's masks and the round share one plan per agent: ``observe``,
        ``frontier_mask`` and the others read it, and ``play_round`` plays it.

        When a plan is still valid at its agent's turn: a plan is a function of the agent's
        map and cell. The cell changes only in the agent's own turn, and the map only by its own
        walk or by a rendez-vous, which merges the maps of agents within ``comm_range`` after
        each turn. So agent i's round-start plan is valid at its turn unless, after one of the
        turns before it in this round, some teammate was within range of it (the merge may
        have added cells); then ``turn`` plans again (only there: ``planners.replan``). With
        one agent the plan is always valid. ``play_round`` hands the state back without it."""
        return state.replace(plan=self.local_plans(state.replace(plan=None)))

    def own_explored(self, agent_maps: jax.Array, state: EnvState, params: EnvParams) -> jax.Array:
        """bool[...]: each map (``agent_maps`` int8[..., L, L]) knows the coverage threshold of the
        maze's FREE cells (a map holds only true cells, so its FREE cells are known FREE cells)."""
        known = jnp.sum(agent_maps == maps.FREE, axis=(-2, -1), dtype=jnp.int32)
        return self.explored(known, state.free_total, params)

    def turn(self, state: EnvState, i: jax.Array, action: jax.Array, params: EnvParams, stale=None):
        """Agent ``i`` decides and moves (Algorithm 1's loop body). Returns (state, reward).

        The plan is the state's (``with_plans``) unless ``stale[i]`` (bool[k]: the agent may
        have merged maps since it was made) or the state carries none; then it plans now."""
        cfg = self.cfg
        agent: AgentState = agent_at(state.agents, i)
        if cfg.stop == "own":
            explored = self.own_explored(agent.map, state, params)
        else:
            explored = self.explored(state.free_known, state.free_total, params)
        if state.plan is None:
            plan = planners.local_plan(agent.map, agent.pos, cfg)
        elif stale is None:  # the round's plan (``with_plans``)
            plan = agent_at(state.plan, i)
        else:  # the round's plan unless a rendez-vous since may have changed the agent's map
            plan = planners.replan(stale[i], agent.map, agent.pos, agent_at(state.plan, i), cfg)
        choice = self._choose(agent, plan, action)
        path, steps, acts = self._route(choice, plan, explored)
        agent = choice.agent
        # The agent's maps are walked in place in the swarm's stacks (none set back below).
        a = state.agents
        moved = walking.walk(
            state.truth,
            a.map,
            a.scanned,
            state.swarm_map,
            path,
            steps,
            cfg,
            cfg.num_agents > 1,
            i,
            one_map=cfg.num_agents == 1,  # one agent: its map is U
        )
        m = state.metrics
        walked = m.steps.at[i].add(steps)
        growth = walked.max() - m.steps.max()  # of the swarm's makespan
        reward = jnp.where(acts, rewards.swarm_move(cfg, moved, steps, growth), 0.0)
        agent = agent.replace(
            map=None,  # walked in place in the stacks
            scanned=None,
            pos=jnp.where(acts, path[steps], agent.pos),
            last_new=jnp.where(acts, moved.new, agent.last_new),
        )
        agents = with_agent(a.replace(map=None, scanned=None), i, agent)
        agents = agents.replace(
            map=rendezvous.rendezvous(moved.agent_map, agents.pos, params.comm_range), scanned=moved.scanned
        )
        if cfg.num_agents > 1:
            near = rendezvous.in_range(agents.pos, params.comm_range) if cfg.sharing == "intents" else None
            mates, mates_turn = teammates.update(
                agents.mates,
                agents.mates_turn,
                agents.pos,
                near,
                teammates.stamp(state.round, i, cfg.num_agents),
                cfg.sharing,
            )
            agents = agents.replace(mates=mates, mates_turn=mates_turn)
        free_known = state.free_known + moved.new_free
        reached = swarm_metrics.reached(m.coverage_makespan, free_known, state.free_total, walked.max())
        metrics = self._count(m, i, acts, choice, moved, reward, walked, reached)
        state = state.replace(agents=agents, swarm_map=moved.swarm_map, free_known=free_known)
        return state.replace(metrics=metrics), reward

    @staticmethod
    def _count(m: Metrics, i, acts, choice: _Choice, moved, reward, walked, reached) -> Metrics:
        """``m`` after agent ``i``'s turn: its reward, steps, decision and what the move did."""
        one = acts.astype(jnp.int32)
        return Metrics(
            reward=m.reward.at[i].add(reward),
            steps=walked,
            decisions=m.decisions.at[i].add(one),
            global_calls=m.global_calls.at[i].add(one * choice.dead_end),
            fallbacks=m.fallbacks.at[i].add(one * choice.fallback),
            infeasible=m.infeasible.at[i].add(one * choice.infeasible),
            new_squares=m.new_squares.at[i].add(moved.new),
            new_own=m.new_own.at[i].add(moved.new_own),
            first_scan=m.first_scan,
            coverage_makespan=reached,
        )

    @staticmethod
    def _choose(agent: AgentState, plan: planners.LocalPlan, action: jax.Array) -> _Choice:
        """Algorithm 1's choice of goal: the action's cluster, or the greedy local goal for
        GREEDY, an infeasible action or a loop (the fallbacks); and the loop check's memory."""
        greedy = action < 0
        a = jnp.clip(action, 0, plan.feasible.shape[0] - 1)
        dead_end = plan.dead_end
        feasible = greedy | plan.feasible[a]
        quiet = agent.last_new == 0
        looping = ~dead_end & feasible & quiet & planners.was_here(agent, agent.pos)
        use_greedy = greedy | ~feasible | looping
        # The loop check's memory: append when the last move found nothing, clear when it did.
        remembered = planners.remember(agent, agent.pos)
        keep = ~dead_end & feasible & quiet & ~looping
        agent = jax.tree_util.tree_map(lambda new, old: jnp.where(keep, new, old), remembered, agent)
        agent = agent.replace(num_visited=jnp.where(~dead_end & feasible & ~quiet, 0, agent.num_visited))
        return _Choice(
            agent=agent,
            goal=jnp.where(use_greedy, plan.greedy_goal, plan.goal[a]),
            dead_end=dead_end,
            fallback=~greedy & ~dead_end & (~feasible | looping),
            infeasible=~greedy & ~dead_end & ~plan.feasible[a],
        )

    def _route(self, choice: _Choice, plan: planners.LocalPlan, explored: jax.Array):
        """(path, steps, acts): the local path to the chosen goal, or at a dead end the greedy
        global planner's; no steps once the maze is explored or no frontier is reachable."""
        cfg, dead_end, pos = self.cfg, choice.dead_end, choice.agent.pos
        local_path, local_steps = planners.local_path(plan, choice.goal, cfg)
        source = jnp.where(dead_end, pos, -1)  # no search unless needed
        global_path, global_steps, reachable = planners.greedy_global(choice.agent.map, source, cfg)
        path = jnp.where(dead_end, global_path, local_path)
        acts = ~explored & (~dead_end | reachable)
        steps = jnp.where(acts, jnp.where(dead_end, global_steps, local_steps), 0)
        return path, steps, acts

    def ended(self, state: EnvState, params: EnvParams) -> jax.Array:
        """bool: the maze is explored in the config's ``stop`` reading (U's coverage, or every
        agent's own map's)."""
        if self.cfg.stop == "own":
            return jnp.all(self.own_explored(state.agents.map, state, params))
        return self.explored(state.free_known, state.free_total, params)

    def play_round(self, state: EnvState, actions: jax.Array, params: EnvParams):
        """One round without automatic reset: (state, rewards float32[k], terminated, truncated)."""
        actions = jnp.asarray(actions, jnp.int32)
        k = self.cfg.num_agents
        others = ~jnp.eye(k, dtype=bool)

        def body(i, carry):
            s, agent_rewards, stale = carry
            s, r = self.turn(s, i, actions[i], params, stale)
            # Agents within range of a teammate after this turn merged maps: their plans may be stale.
            met = jnp.any(rendezvous.in_range(s.agents.pos, params.comm_range) & others, axis=1)
            return s, agent_rewards.at[i].set(r), stale | met

        if k == 1:  # a static index: the agent's arrays are updated in place, not sliced and set
            state, reward = self.turn(state, 0, actions[0], params)
            agent_rewards = reward[None]
        else:
            init = (state, jnp.zeros(k, jnp.float32), jnp.zeros(k, bool))
            state, agent_rewards, _ = jax.lax.fori_loop(0, k, body, init)
        state = state.replace(round=state.round + 1, plan=None)
        terminated = self.ended(state, params)
        truncated = ~terminated & (state.round >= params.max_rounds)
        return state, agent_rewards, terminated, truncated

    def step(self, key: jax.Array, state: EnvState, actions: jax.Array, params: EnvParams | None = None):
        params = params or self.default_params
        state, agent_rewards, terminated, truncated = self.play_round(state, actions, params)
        coverage = self.coverage(state)
        done = terminated | truncated
        info = SwarmInfo(terminated, truncated, coverage, state.round, state.metrics)
        state = self._auto_reset(done, state, params)
        return self.observe(state), state, agent_rewards, done, info
