"""The functional environments: ``ExplorationEnv`` (the paper's single-agent training MDP) and
``SwarmEnv`` (k agents following Algorithm 1), gymnax-style ``reset`` / ``step``.

Both are pure: ``reset(key, params) -> (obs, state)`` and
``step(key, state, action, params) -> (obs, state, reward, done, info)``, with automatic reset
when a maze ends. ``jax.vmap`` them over keys and states to run many mazes at once.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from mars_jax import (
    batching,
    coverage,
    lidar,
    maps,
    maze,
    moves,
    observations,
    planners,
    rewards,
    spaces,
    teammates,
)
from mars_jax.types import AgentState, EnvConfig, EnvParams, EnvState, Metrics, StepInfo, SwarmInfo

GREEDY = -1  # an action that asks for the greedy local planner (greedy-1 / greedy-k)


def _index(tree, i):
    """Agent ``i`` of a pytree stacked over agents (leading axis k)."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def _set(tree, i, value):
    """``tree`` with agent ``i`` replaced by ``value``."""
    return jax.tree_util.tree_map(lambda x, v: x.at[i].set(v), tree, value)


def _per_agent(fn, *args):
    """``fn`` of each agent (``args`` stacked over k agents, or None), stacked again: one call
    per agent rather than ``jax.vmap`` over them. Under the envs' ``vmap`` an inner ``vmap``
    would batch the searches' own batching rules (``batching.whole_batch``) as plain code, and
    the local plans of a batch of envs then cost about 4x (a probe at 16 x 100x100: 3.0 against
    0.8 ms); one call per agent keeps each batched over the envs by its rule."""
    k = jax.tree_util.tree_leaves(args)[0].shape[0]
    outs = [fn(*jax.tree_util.tree_map(lambda x, i=i: x[i], args)) for i in range(k)]
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *outs)


def init_agents(truth: jax.Array, starts: jax.Array, cfg: EnvConfig) -> AgentState:
    """Agents at ``starts`` int32[k, 2] with their first scan in their maps."""
    k = starts.shape[0]
    empty = jnp.zeros_like(truth)
    first = jax.vmap(lambda p: lidar.reveal(empty, truth, p, cfg.num_rays, cfg.lidar_range))(starts)
    return AgentState(
        pos=starts.astype(jnp.int32),
        map=first,
        visited=jnp.zeros((k, cfg.loop_memory, 2), jnp.int32),
        num_visited=jnp.zeros(k, jnp.int32),
        last_new=jnp.zeros(k, jnp.int32),
        mates=jnp.zeros((k, k, 2), jnp.int32),  # set by new_maze (``teammates.initial``)
        mates_turn=jnp.full((k, k), -1, jnp.int32),
        scanned=jax.vmap(lambda p: jnp.zeros(truth.shape, jnp.uint8).at[p[0], p[1]].set(1))(starts),
    )


def zero_metrics(k: int) -> Metrics:
    """Every counter of ``Metrics`` at zero for ``k`` agents (no coverage level reached)."""
    zi = jnp.zeros(k, jnp.int32)
    return Metrics(jnp.zeros(k, jnp.float32), zi, zi, zi, zi, zi, zi, zi, zi, coverage.unreached())


class _Base:
    """Shared machinery: configuration, maze draws, observations, spaces."""

    def __init__(self, cfg: EnvConfig | None = None, **overrides):
        if cfg is None:
            cfg = EnvConfig(**overrides)
        elif overrides:
            cfg = dataclasses.replace(cfg, **overrides)
        self.cfg = cfg

    @property
    def default_params(self) -> EnvParams:
        return EnvParams()

    def params_with_maze_bank(
        self, key: jax.Array, num_mazes: int, params: EnvParams | None = None
    ) -> EnvParams:
        """Params whose resets draw from ``num_mazes`` pre-generated mazes (cheap auto-resets)."""
        params = params or self.default_params
        bank = maze.generate_batch(
            jax.random.split(key, num_mazes),
            self.cfg.size,
            self.cfg.width,
            self.cfg.thickness,
            params.loop_fraction,
        )
        return params.replace(maze_bank=bank)

    def draw_maze(self, key: jax.Array, params: EnvParams) -> jax.Array:
        if params.maze_bank is None:
            return maze.generate(key, self.cfg.size, self.cfg.width, self.cfg.thickness, params.loop_fraction)
        return params.maze_bank[jax.random.randint(key, (), 0, params.maze_bank.shape[0])]

    def new_maze(
        self, key: jax.Array, params: EnvParams, truth: jax.Array | None = None, starts=None
    ) -> EnvState:
        """A fresh maze (or the given one) with k agents at random FREE cells (or ``starts``)."""
        k_maze, k_start, k_next = jax.random.split(key, 3)
        k = self.cfg.num_agents
        if truth is None:
            truth = self.draw_maze(k_maze, params)
        if starts is None:  # agent i's start depends on i, not on k: every k shares the first starts
            keys = jax.vmap(lambda i: jax.random.fold_in(k_start, i))(jnp.arange(k))
            starts = jax.vmap(maze.sample_free_cell, in_axes=(0, None))(keys, truth)
        agents = init_agents(truth, starts, self.cfg)
        first_scan = jnp.sum(agents.map != maps.UNKNOWN, axis=(1, 2), dtype=jnp.int32)
        agents = agents.replace(map=moves.rendezvous(agents.map, agents.pos, params.comm_range))
        if k > 1:
            near = moves.in_range(agents.pos, params.comm_range)
            mates, mates_turn = teammates.initial(agents.pos, near, self.cfg.sharing)
            agents = agents.replace(mates=mates, mates_turn=mates_turn)
        else:
            agents = agents.replace(mates=agents.pos[:, None, :], mates_turn=jnp.zeros((1, 1), jnp.int32))
        swarm_map = jnp.max(agents.map, axis=0)
        free = truth == maps.FREE
        free_total = jnp.sum(free, dtype=jnp.int32)
        free_known = jnp.sum(free & (swarm_map != maps.UNKNOWN), dtype=jnp.int32)
        metrics = zero_metrics(k)
        at_start = coverage.reached(metrics.coverage_makespan, free_known, free_total, jnp.int32(0))
        metrics = metrics.replace(first_scan=first_scan, coverage_makespan=at_start)
        return EnvState(
            truth=truth,
            swarm_map=swarm_map,
            agents=agents,
            free_total=free_total,
            free_known=free_known,
            metrics=metrics,
            round=jnp.int32(0),
            key=k_next,
        )

    def _auto_reset(self, done: jax.Array, state: EnvState, params: EnvParams) -> EnvState:
        """``state``, or where ``done`` a new maze drawn with ``state.key``, without a carried plan
        (under ``jax.vmap`` only the items whose maze ended draw one: ``batching.where_needed``)."""
        fresh = lambda key, p: _Base.new_maze(self, key, p)  # noqa: E731
        return batching.where_needed(fresh, done, state.replace(plan=None), state.key, params)

    def view(
        self,
        grid: jax.Array,
        pos: jax.Array,
        plan: planners.LocalPlan | None,
        team: teammates.Team | None = None,
    ) -> jax.Array:
        """One agent's observation (``observations.observe``) from its map, cell, local plan and,
        for ``"team"``, what it knows of its teammates (None: nothing)."""
        c = self.cfg
        return observations.observe(
            c.observation, grid, pos, plan, c.window, c.clusters_per_side, c.path_bound, c.lidar_range, team
        )

    def observe(self, state: EnvState) -> jax.Array:
        """[k, *observation_shape]: each agent's observation of kind ``cfg.observation``
        (``observations``: int8 cell codes, uint8 codes and path lengths, or float32 features;
        ``"team"`` reads each agent's table at the round's start, ``teammates.teams``)."""
        kind = observations.kind(self.cfg.observation)
        plans = self.local_plans(state) if kind.needs_plan else None
        a = state.agents
        if kind.needs_team and self.cfg.num_agents > 1:
            team = teammates.teams(a.mates, a.mates_turn, state.round)
            return _per_agent(self.view, a.map, a.pos, plans, team)
        return _per_agent(self.view, a.map, a.pos, plans)

    def local_plans(self, state: EnvState) -> planners.LocalPlan:
        """Every agent's ``planners.local_plan`` (leading axis k): the one the state carries
        (``ExplorationEnv``) or planned now."""
        if state.plan is not None:
            return state.plan
        plan = lambda g, p: planners.local_plan(g, p, self.cfg)  # noqa: E731
        return _per_agent(plan, state.agents.map, state.agents.pos)

    def action_mask(self, state: EnvState) -> jax.Array:
        """bool[k, A]: feasible cluster actions of each agent."""
        return self.local_plans(state).feasible

    def move_mask(self, state: EnvState) -> jax.Array:
        """bool[k, A]: feasible cluster actions whose goal is not the agent's own cell (they move it)."""
        plan = self.local_plans(state)
        return plan.feasible & jnp.any(plan.goal != state.agents.pos[:, None, :], axis=-1)

    def frontier_mask(self, state: EnvState) -> jax.Array:
        """bool[k, A]: cluster actions whose goal is a reachable frontier cell. A move there
        reveals at least one cell, so masking to these removes both stalls of the training MDP
        (the infeasible pick and the 0-step move); the mask is empty exactly at a dead end."""
        return self.local_plans(state).frontier

    def coverage(self, state: EnvState) -> jax.Array:
        """float32: fraction of the maze's FREE cells known to the swarm (tracked, O(1))."""
        return state.free_known / jnp.maximum(state.free_total, 1)

    @staticmethod
    def explored(free_known: jax.Array, free_total: jax.Array, params: EnvParams) -> jax.Array:
        """The coverage threshold is reached (compared in float32: known >= threshold * total)."""
        return free_known.astype(jnp.float32) >= jnp.float32(params.coverage) * free_total.astype(jnp.float32)

    def action_space(self, params: EnvParams | None = None) -> spaces.Discrete:
        return spaces.Discrete(self.cfg.num_actions)

    @property
    def observation_shape(self) -> tuple[int, ...]:
        return observations.shape(self.cfg.observation, self.cfg.window, self.cfg.clusters_per_side)

    def observation_space(self, params: EnvParams | None = None) -> spaces.Box:
        """``"map"``: int8 cell codes in [0, 2]; ``"distance"``: uint8 in [0, 255] (codes in
        [0, 2], path lengths up to ``path_bound`` or 255: the box bounds both channels alike, so
        its ``sample`` is not a realistic observation); ``"features"``: float32 in [-1, 1]."""
        kind = observations.kind(self.cfg.observation)
        return spaces.Box(*kind.bounds, self.observation_shape, kind.dtype)


class _Choice(NamedTuple):
    """An agent's decision in Algorithm 1 (``SwarmEnv._choose``)."""

    agent: AgentState  # with the loop check's memory updated
    goal: jax.Array  # int32[2] the local goal (unused at a dead end)
    dead_end: jax.Array  # bool: no frontier in the window (the global planner moves it)
    fallback: jax.Array  # bool: the action was replaced by the greedy goal (infeasible or a loop)
    infeasible: jax.Array  # bool: the action's cluster was infeasible


class SwarmEnv(_Base):
    """k agents, Algorithm 1 (deploy mode): one ``step`` is one round, agents act in turn.

    ``actions`` int32[k] are cluster indices (or ``GREEDY``); an infeasible or looping choice is
    replaced by the greedy local planner, a dead end calls the greedy global planner, and the
    maze ends when the swarm knows ``params.coverage`` of its FREE cells (or after
    ``params.max_rounds`` rounds). Rewards float32[k] are each agent's Eq. 1 reward this round.
    ``EnvConfig.new_squares`` / ``step_cost`` / ``stop`` choose other readings of Eq. 1 and of
    the stop (SPEC's are the defaults); ``params.comm_range`` sets the rendez-vous range.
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
        agent: AgentState = _index(state.agents, i)
        if cfg.stop == "own":
            explored = self.own_explored(agent.map, state, params)
        else:
            explored = self.explored(state.free_known, state.free_total, params)
        if state.plan is None:
            plan = planners.local_plan(agent.map, agent.pos, cfg)
        elif stale is None:  # the round's plan (``with_plans``)
            plan = _index(state.plan, i)
        else:  # the round's plan unless a rendez-vous since may have changed the agent's map
            plan = planners.replan(stale[i], agent.map, agent.pos, _index(state.plan, i), cfg)
        choice = self._choose(agent, plan, action)
        path, steps, acts = self._route(choice, plan, explored)
        agent = choice.agent
        # The agent's maps are walked in place in the swarm's stacks (none set back below).
        a = state.agents
        moved = moves.walk(
            state.truth, a.map, a.scanned, state.swarm_map, path, steps, cfg, cfg.num_agents > 1, i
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
        agents = _set(a.replace(map=None, scanned=None), i, agent)
        agents = agents.replace(
            map=moves.rendezvous(moved.agent_map, agents.pos, params.comm_range), scanned=moved.scanned
        )
        if cfg.num_agents > 1:
            near = moves.in_range(agents.pos, params.comm_range) if cfg.sharing == "intents" else None
            mates, mates_turn = teammates.update(
                agents.mates,
                agents.mates_turn,
                agents.pos,
                near,
                teammates.stamp(state.round, i, cfg.num_agents),
                cfg.sharing,
            )
            agents = agents.replace(mates=mates, mates_turn=mates_turn)
        one = acts.astype(jnp.int32)
        free_known = state.free_known + moved.new_free
        reached = coverage.reached(m.coverage_makespan, free_known, state.free_total, walked.max())
        metrics = Metrics(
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
        state = state.replace(agents=agents, swarm_map=moved.swarm_map, free_known=free_known)
        return state.replace(metrics=metrics), reward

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
            met = jnp.any(moves.in_range(s.agents.pos, params.comm_range) & others, axis=1)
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


class _LocalMove(NamedTuple):
    """What the training MDP's local move did (``ExplorationEnv._local_move``)."""

    feasible: jax.Array  # bool: the action's cluster was feasible
    idle: jax.Array  # bool: feasible with 0 steps (the goal was the agent's own cell)
    steps: jax.Array  # int32
    new: jax.Array  # int32 new squares
    reward: jax.Array  # float32 Eq. 1 (or idle_reward)
    walk: moves.Walk  # the maps after the walk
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


class ExplorationEnv(_Base):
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
        agent = _index(state.agents, 0).replace(
            map=reloc.agent_map, scanned=reloc.scanned, pos=reloc.pos, last_new=move.new
        )
        return state.replace(
            agents=_set(state.agents, 0, agent),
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
        agent: AgentState = _index(state.agents, 0)
        plan: planners.LocalPlan = _index(state.plan, 0)  # planned when this state was made
        feasible = plan.feasible[action]
        path, steps = planners.local_path(plan, plan.goal[action], cfg)
        steps = jnp.where(feasible, steps, 0)
        walked = moves.walk(state.truth, agent.map, agent.scanned, state.swarm_map, path, steps, cfg)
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
        walked = moves.walk(state.truth, w.agent_map, w.scanned, w.swarm_map, path, steps, cfg)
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
        reached = coverage.reached(
            m.coverage_makespan, move.free_known, free_total, (m.steps + move.steps).max()
        )
        reached = coverage.reached(reached, reloc.free_known, free_total, steps.max())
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
