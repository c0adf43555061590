"""State, parameters and static configuration of the exploration environments."""

from __future__ import annotations

import dataclasses
import difflib
from typing import Any, NamedTuple

import chex
import jax
from flax import struct

from mars_jax.envs import observation_kinds
from mars_jax.envs.rule_variants import COMM_RANGE, READINGS, SHARING
from mars_jax.world import lidar, maps, paths, settings, worlds


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static settings: anything that fixes an array shape or a loop bound (hashable).

    world: the family of worlds (``world.worlds.WORLDS``): ``"maze"`` (the paper's), ``"rooms"``
    (floor plans), ``"caves"`` or ``"bank"`` (the user's maps in ``EnvParams.maze_bank``);
    size: side L of the world; width / thickness: corridor width (mazes) and wall thickness
    (mazes and rooms); room_depth / room_min_side / door_width: the floor plans' partition
    depth, smallest room side and door width; cave_steps: the caves' smoothing steps;
    num_agents: k; window / clusters_per_side: the local map (45, 5 -> 25 actions of 9x9);
    num_rays / lidar_range: the LiDAR; scan_stride: scan every n-th cell of a path;
    search_box / path_bound: local feasibility and goals use BFS inside this box around the
    agent, over paths of at most ``path_bound`` steps; global_bound: longest global-planner
    path (default 4 * size, at least path_bound; a longer one is walked in pieces, one decision
    each); loop_memory: ring buffer of positions for the loop check;
    train: the paper's training MDP (no fallbacks) rather than Algorithm 1's deployment;
    observation: what ``observe`` returns, one of ``observation_kinds.KINDS``
    (``observations.KIND``): ``"map"``, the paper's local map; ``"distance"``, the map with a
    BFS path-length channel; ``"features"``, per-cluster planner features.

    Readings of the swarm's rules (``SwarmEnv``; with one agent every reading coincides):
    new_squares: Eq. 1's new squares are new to the swarm map U (``"swarm"``, the default) or to the
    agent's own map G_i (``"own"``); step_cost: Eq. 1's steps are each agent's own
    (``"total"``, the default: the swarm pays every step) or the growth of the swarm's makespan that the
    move causes (``"makespan"``: the swarm's reward is its new squares minus the most any agent
    walked); stop: the maze ends when U reaches the coverage (``"swarm"``, the default) or each agent
    stops when its own G_i does and the maze ends when all have (``"own"``). The first two change
    only what a move earns, not what the agents do (the loop check keeps counting new squares
    in U), so one rollout gives every reward reading (``Metrics.new_squares``, ``new_own``).
    sharing: what teammates tell each other besides maps (``readings.SHARING``: ``"maps"``, the default;
    ``"intents"``; ``"radio"``; ``mars_jax.envs.teammates``).
    """

    size: int = 50
    width: int = 1
    thickness: int = 1
    world: str = "maze"
    room_depth: int = 4
    room_min_side: int = 6
    door_width: int = 2
    cave_steps: int = 4
    num_agents: int = 1
    window: int = maps.WINDOW_SIZE
    clusters_per_side: int = maps.CLUSTERS_PER_SIDE
    num_rays: int = lidar.NUM_RAYS
    lidar_range: int = lidar.MAX_RANGE
    scan_stride: int = 1
    search_box: int = 63
    path_bound: int = 96
    global_bound: int | None = None
    loop_memory: int = 32
    train: bool = True
    observation: str = "map"
    new_squares: str = "swarm"
    step_cost: str = "total"
    stop: str = "swarm"
    sharing: str = "maps"

    def __post_init__(self):
        # raises ValueError naming the problem
        worlds.check(self.world, self.size, **settings.of(self, settings.STATIC))
        checks = [
            (self.num_agents >= 1, f"num_agents must be at least 1, got {self.num_agents}"),
            (self.window % 2 == 1, f"window must be odd, got {self.window}"),
            (
                self.clusters_per_side >= 1 and self.window % self.clusters_per_side == 0,
                f"window {self.window} must split into {self.clusters_per_side} clusters per side",
            ),
            (self.scan_stride >= 1, f"scan_stride must be at least 1, got {self.scan_stride}"),
            (
                self.search_box % 2 == 1 and self.search_box >= self.window,
                f"search_box must be odd and at least the window ({self.window}), got {self.search_box}",
            ),
            (self.path_bound >= 1, f"path_bound must be at least 1, got {self.path_bound}"),
            (
                paths.field_bound(self.search_box, self.path_bound) <= paths.MAX_FIELD_DISTANCE,
                f"local distance fields hold path lengths up to {paths.MAX_FIELD_DISTANCE}: with "
                f"search_box {self.search_box}, path_bound must be at most that, got {self.path_bound}",
            ),
            (self.loop_memory >= 1, f"loop_memory must be at least 1, got {self.loop_memory}"),
        ]
        checks += [
            (
                getattr(self, name) in choices,
                f"{name} must be one of {', '.join(choices)}, got {getattr(self, name)!r}",
            )
            for name, choices in READINGS.items()
        ]
        if self.sharing not in SHARING:
            close = difflib.get_close_matches(str(self.sharing), SHARING, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            checks.append((False, f"sharing must be one of {', '.join(SHARING)}, got {self.sharing!r}{hint}"))
        for ok, message in checks:
            if not ok:
                raise ValueError(message)
        lidar.ray_table(self.num_rays, self.lidar_range)
        observation_kinds.check_config(self.observation, self.path_bound)

    @property
    def num_actions(self) -> int:
        return self.clusters_per_side**2

    @property
    def own_cluster(self) -> int:
        """The cluster action that holds the agent (the window's centre: 12 of the 5x5 grid)."""
        c = self.clusters_per_side // 2
        return c * self.clusters_per_side + c

    @property
    def max_path(self) -> int:
        # Local paths share the buffer, so it holds at least ``path_bound`` steps.
        return max(self.global_bound or 4 * self.size, self.path_bound)

    @property
    def lattice_maze(self) -> bool:
        """A maze of width 1 and thickness 1: the exact maze-cell search applies (other worlds
        use the general BFS, ``paths.local_distances``)."""
        return self.world == "maze" and self.width == 1 and self.thickness == 1


@struct.dataclass
class EnvParams:
    """What may vary per run without recompiling (all traced).

    coverage: fraction of FREE cells known to the swarm that ends the maze (0.8 in the paper);
    comm_range: Euclidean distance (cells) within which agents merge maps; max_rounds: rounds
    (swarm) or decisions (single agent) before the maze is truncated; infeasible_reward: the
    reward of an infeasible action (-10); idle_reward: in the training MDP, the reward of a
    feasible action whose goal is the agent's own cell (a move of 0 steps: 0 by Eq. 1; the
    training notes in docs/training.md say what -10 did); charge_relocation: in the training MDP, a
    move that reaches a dead end also earns the greedy global planner's walk (its new squares
    minus its steps) and does not end the local episode (it bootstraps from where the planner
    takes the agent), so that the training return equals the evaluation reward (False: the
    paper's local episodes); loop_fraction: maze loops; extra_doors / open_plan: the floor
    plans' chances of a second door in a wall / of a wall left out; cave_fill: the caves'
    starting share of WALL.
    """

    coverage: float = 0.8
    comm_range: float = COMM_RANGE
    max_rounds: int = 2000
    infeasible_reward: float = -10.0
    idle_reward: float = 0.0
    charge_relocation: bool = False
    loop_fraction: float = 0.0
    extra_doors: float = 0.0
    open_plan: float = 0.0
    cave_fill: float = 0.45
    maze_bank: chex.Array | None = None  # int8[M, L, L]: resets draw from these (else generate)

    @property
    def max_steps_in_episode(self) -> int:
        """gymnax's name for the step limit: ``max_rounds`` (one field, so the two never differ)."""
        return self.max_rounds


@struct.dataclass
class AgentState:
    """One agent (leading axis k in a swarm)."""

    pos: chex.Array  # int32[2] (row, col)
    map: chex.Array  # int8[L, L] its global map G_i
    visited: chex.Array  # int32[M, 2] positions since the last move that found new squares
    num_visited: chex.Array  # int32 positions appended since then (ring buffer of M slots)
    last_new: chex.Array  # int32 new squares found by the last move
    # Where it knows each teammate to stand (itself included) and the turn it was known
    # (``teammates.stamp``; -1: never): ``mars_jax.envs.teammates``, kept under ``EnvConfig.sharing``.
    mates: chex.Array  # int32[k, 2]
    mates_turn: chex.Array  # int32[k]
    # uint8[L, L] 1 where this agent has scanned from (a rescan finds nothing); uint8, not bool:
    # XLA on CPU copied the batch's bool maps about 10x slower than bytes (docs/benchmarks.md,
    # environment throughput).
    scanned: chex.Array


@struct.dataclass
class Metrics:
    """Per-agent counters over the current maze (each int32[k] or float32[k])."""

    reward: chex.Array
    steps: chex.Array
    decisions: chex.Array
    global_calls: chex.Array
    fallbacks: chex.Array
    infeasible: chex.Array
    new_squares: chex.Array  # cells the agent's moves made known in the swarm map U
    new_own: chex.Array  # cells its moves made known in its own map G_i (not counting rendez-vous)
    first_scan: chex.Array  # int32[k] cells its first scan revealed (``coverage.overlap``)
    # Swarm-level, not per agent: int32[coverage.STEPS], the makespan after the move that first
    # took U to 5%, 10%, ..., 100% of the FREE cells (-1: not yet; ``coverage.reached``).
    coverage_makespan: chex.Array


class LocalPlan(NamedTuple):
    """What an agent's local map offers (``planners.local_plan``; grid coordinates throughout)."""

    feasible: jax.Array  # bool[A]: the cluster holds a FREE cell reachable within the bound
    frontier: jax.Array  # bool[A]: ... and a reachable frontier cell (its goal is one): the action mask
    goal: jax.Array  # int32[A, 2]: nearest reachable frontier cell of the cluster, else FREE cell
    goal_dist: jax.Array  # int32[A]: path length to the goal (-1 where infeasible)
    dead_end: jax.Array  # bool: no reachable frontier cell in the window
    greedy_goal: jax.Array  # int32[2]: nearest reachable frontier cell of the window
    greedy_action: jax.Array  # int32: its cluster
    field: jax.Array  # int16[S, S] (paths.FIELD_DTYPE): BFS distances in the search box, -1 unreachable
    origin: jax.Array  # int32[2]: grid coordinates of field[0, 0]


@struct.dataclass
class EnvState:
    """The whole environment: ground truth, swarm map, agents, counters."""

    truth: chex.Array  # int8[L, L]
    swarm_map: chex.Array  # int8[L, L] union of what any agent has seen (U)
    agents: AgentState  # stacked over k
    metrics: Metrics
    free_total: chex.Array  # int32 FREE cells of the maze
    free_known: chex.Array  # int32 of them known to the swarm (coverage = free_known / free_total)
    round: chex.Array  # int32 rounds (or decisions) so far in this maze
    key: chex.Array  # PRNG key used for the next reset
    # ExplorationEnv (training MDP): the agent's local plan at its current cell, planned when
    # the state was made and handed on to the next decision (leading axis 1). SwarmEnv: None, or
    # within a round the plans of its start (``SwarmEnv.with_plans``; k on the leading axis).
    plan: LocalPlan | None = None


class _Record:
    """A step record read like gymnax's info dict: ``info["terminated"]`` is ``info.terminated``."""

    def __getitem__(self, name: str):
        if name not in self.__dataclass_fields__:
            raise KeyError(name)
        return getattr(self, name)

    def as_dict(self) -> dict[str, Any]:
        """The record as a plain dict (what gymnax's wrappers write into)."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


@struct.dataclass
class StepInfo(_Record):
    """What ``ExplorationEnv.step`` says of a transition (its ``info``; scalars per env).

    terminated / truncated: the local episode ended (coverage, a dead end in the paper's MDP, no
    reachable frontier) or hit ``max_rounds``; maze_done: the maze ended and a new one follows;
    feasible / idle: the action's cluster was feasible / a move of 0 steps; new_squares / steps:
    the move's (not the relocation's); dead_end: the move ended at one (the global planner then
    walks on); relocation_reward: that walk's Eq. 1 (0 elsewhere); coverage: of the maze played;
    metrics: its counters after the step; final_observation / final_mask / final_greedy_action:
    s' of the transition, its frontier mask and the greedy planner's cluster there (-1 at a dead
    end): after the move, before the relocation and any new maze, or with
    ``charge_relocation`` after the relocation while the maze goes on."""

    terminated: chex.Array
    truncated: chex.Array
    maze_done: chex.Array
    feasible: chex.Array
    idle: chex.Array
    new_squares: chex.Array
    steps: chex.Array
    dead_end: chex.Array
    relocation_reward: chex.Array
    coverage: chex.Array
    metrics: Metrics
    final_observation: chex.Array
    final_mask: chex.Array
    final_greedy_action: chex.Array


@struct.dataclass
class SwarmInfo(_Record):
    """What ``SwarmEnv.step`` says of a round (its ``info``): the maze ended (terminated) or hit
    ``max_rounds`` (truncated), the swarm's coverage, the round and the counters after it."""

    terminated: chex.Array
    truncated: chex.Array
    coverage: chex.Array
    round: chex.Array
    metrics: Metrics
