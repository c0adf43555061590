"""What both environments share (``BaseEnv``): the configuration, maze draws, observations,
masks and spaces, and the agents' first state. ``SwarmEnv`` (``envs/swarm.py``) and
``ExplorationEnv`` (``envs/exploration.py``) build on it.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from mars_jax.envs import (
    observations,
    planners,
    rendezvous,
    spaces,
    swarm_metrics,
    teammates,
)
from mars_jax.envs.types import AgentState, EnvConfig, EnvParams, EnvState, Metrics
from mars_jax.world import batching, lidar, maps, maze, settings, worlds

GREEDY = -1  # an action that asks for the greedy local planner (greedy-1 / greedy-k)


def agent_at(tree, i):
    """Agent ``i`` of a pytree stacked over agents (leading axis k)."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def with_agent(tree, i, value):
    """``tree`` with agent ``i`` replaced by ``value``."""
    return jax.tree_util.tree_map(lambda x, v: x.at[i].set(v), tree, value)


def per_agent(fn, *args):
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
    return Metrics(jnp.zeros(k, jnp.float32), zi, zi, zi, zi, zi, zi, zi, zi, swarm_metrics.unreached())


_COMPILED: dict = {}


def _compiled(env: BaseEnv) -> tuple:
    """(new_maze, reset, step) of ``env`` under ``jax.jit``, made once for equal envs (the
    first of them: equal envs behave alike), so a second ``SwarmEnv(cfg)`` compiles nothing."""
    if env not in _COMPILED:
        _COMPILED[env] = (jax.jit(env.new_maze), jax.jit(env.reset), jax.jit(env.step))
    return _COMPILED[env]


class BaseEnv:
    """Shared machinery: configuration, maze draws, observations, spaces."""

    def __init__(self, cfg: EnvConfig | None = None, **overrides):
        if cfg is None:
            cfg = EnvConfig(**overrides)
        elif overrides:
            cfg = dataclasses.replace(cfg, **overrides)
        self.cfg = cfg
        # Compiled once per kind of env and argument structure: envs of one class and config
        # share their compiled new_maze / reset / step (``_compiled``). Run op by op, each
        # primitive of a reset compiles apart: a batched reset of 4 x 31x31 mazes with 5 agents
        # costs 12-13 s of compiles against 2.4 s jitted (AMD EPYC, 2 cores). Inside a user's
        # jit they inline.
        self.new_maze, self.reset, self.step = _compiled(self)

    # An env is what its class and config make it: equal envs behave alike, so they share
    # compiled functions (here, ``rollout``'s) and count as one static argument of a jit. A
    # subclass holding more than ``cfg`` overrides both.
    def __eq__(self, other) -> bool:
        return type(self) is type(other) and self.cfg == other.cfg

    def __hash__(self) -> int:
        return hash((type(self), self.cfg))

    @property
    def default_params(self) -> EnvParams:
        return EnvParams()

    def params_with_maze_bank(
        self, key: jax.Array, num_mazes: int, params: EnvParams | None = None
    ) -> EnvParams:
        """Params whose resets draw from ``num_mazes`` pre-generated mazes (cheap auto-resets).
        World "bank" keeps the user's maps that ``params.maze_bank`` holds."""
        params = params or self.default_params
        if self.cfg.world == "bank":
            if params.maze_bank is None:
                raise ValueError("world 'bank' needs maps: EnvParams.maze_bank (world.bank.load_bank)")
            return params
        keys = jax.random.split(key, num_mazes)
        return params.replace(maze_bank=jax.vmap(lambda k: self.generate_world(k, params))(keys))

    def generate_world(self, key: jax.Array, params: EnvParams) -> jax.Array:
        """A new world int8[L, L] of ``cfg.world`` (``world.worlds.generate``)."""
        c = self.cfg
        static, shares = settings.of(c, settings.STATIC), settings.of(params, settings.SHARES)
        return worlds.generate(key, c.world, c.size, **static, **shares)

    def draw_maze(self, key: jax.Array, params: EnvParams) -> jax.Array:
        """The next world: one of ``params.maze_bank`` where there is a bank, else a new one."""
        if params.maze_bank is None:
            if self.cfg.world == "bank":
                raise ValueError("world 'bank' needs maps: EnvParams.maze_bank (world.bank.load_bank)")
            return self.generate_world(key, params)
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
        agents = agents.replace(map=rendezvous.rendezvous(agents.map, agents.pos, params.comm_range))
        if k > 1:
            near = rendezvous.in_range(agents.pos, params.comm_range)
            mates, mates_turn = teammates.initial(agents.pos, near, self.cfg.sharing)
            agents = agents.replace(mates=mates, mates_turn=mates_turn)
        else:
            agents = agents.replace(mates=agents.pos[:, None, :], mates_turn=jnp.zeros((1, 1), jnp.int32))
        swarm_map = jnp.max(agents.map, axis=0)
        free = truth == maps.FREE
        free_total = jnp.sum(free, dtype=jnp.int32)
        free_known = jnp.sum(free & (swarm_map != maps.UNKNOWN), dtype=jnp.int32)
        metrics = zero_metrics(k)
        at_start = swarm_metrics.reached(metrics.coverage_makespan, free_known, free_total, jnp.int32(0))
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
        fresh = lambda key, p: BaseEnv.new_maze(self, key, p)  # noqa: E731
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
            return per_agent(self.view, a.map, a.pos, plans, team)
        return per_agent(self.view, a.map, a.pos, plans)

    def local_plans(self, state: EnvState) -> planners.LocalPlan:
        """Every agent's ``planners.local_plan`` (leading axis k): the one the state carries
        (``ExplorationEnv``) or planned now."""
        if state.plan is not None:
            return state.plan
        plan = lambda g, p: planners.local_plan(g, p, self.cfg)  # noqa: E731
        return per_agent(plan, state.agents.map, state.agents.pos)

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
