"""Plain NumPy / Python versions of the world functions, written independently of the JAX code.

They are what a competent user would write without JAX (a heap for Prim's, a deque for BFS,
NumPy fancy indexing for LiDAR), and serve as the tests' oracle and the benchmarks' baseline.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from functools import cache

import numpy as np

UNKNOWN, FREE, WALL = 0, 1, 2
COVERAGE_STEPS = 20  # coverage levels 5%, 10%, ..., 100% (mars_jax.envs.swarm_metrics.STEPS)


# --------------------------------------------------------------------------- maze


def prim_tree(right: np.ndarray, down: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Randomised Prim's from the centre maze cell on the given edge weights.

    right: [n, n-1] weights of the walls between (i, j) and (i, j+1); down: [n-1, n].
    Returns the opened walls (bool[n, n-1], bool[n-1, n]).
    """
    n = right.shape[0]
    open_r = np.zeros(right.shape, bool)
    open_d = np.zeros(down.shape, bool)
    in_tree = np.zeros((n, n), bool)
    right_l, down_l = right.tolist(), down.tolist()

    def push_edges(heap, i, j):
        if j + 1 < n and not in_tree[i][j + 1]:
            heapq.heappush(heap, (right_l[i][j], "r", i, j, i, j + 1))
        if j > 0 and not in_tree[i][j - 1]:
            heapq.heappush(heap, (right_l[i][j - 1], "r", i, j - 1, i, j - 1))
        if i + 1 < n and not in_tree[i + 1][j]:
            heapq.heappush(heap, (down_l[i][j], "d", i, j, i + 1, j))
        if i > 0 and not in_tree[i - 1][j]:
            heapq.heappush(heap, (down_l[i - 1][j], "d", i - 1, j, i - 1, j))

    c = n // 2
    in_tree[c, c] = True
    heap: list = []
    push_edges(heap, c, c)
    while heap:
        _, kind, ei, ej, vi, vj = heapq.heappop(heap)
        if in_tree[vi, vj]:
            continue
        in_tree[vi, vj] = True
        (open_r if kind == "r" else open_d)[ei, ej] = True
        push_edges(heap, vi, vj)
    return open_r, open_d


def render(open_r: np.ndarray, open_d: np.ndarray, size: int, width: int = 1, thickness: int = 1):
    """Grid int8[size, size] of FREE/WALL from opened walls (same layout as mars_jax.world.maze)."""
    n = open_r.shape[0]
    grid = np.full((size, size), WALL, np.int8)
    pitch = width + thickness

    def block(i, j):
        return thickness + i * pitch, thickness + j * pitch

    for i in range(n):
        for j in range(n):
            r, c = block(i, j)
            grid[r : r + width, c : c + width] = FREE
            if j + 1 < n and open_r[i, j]:
                grid[r : r + width, c + width : c + pitch] = FREE
            if i + 1 < n and open_d[i, j]:
                grid[r + width : r + pitch, c : c + width] = FREE
    return grid


# --------------------------------------------------------------------------- LiDAR


@cache
def ray_offsets(num_rays: int, max_range: float) -> list[np.ndarray]:
    """Per ray, the (row, col) offsets of the cells it crosses, in order.

    Computed by sorting the ray's grid-line crossings (not by stepping), then taking the cell
    that holds the midpoint of each piece between consecutive crossings.
    """
    rays = []
    for k in range(num_rays):
        a = 2 * math.pi * (k + 0.5) / num_rays
        dy, dx = math.sin(a), math.cos(a)
        ts = [0.0]
        for d in (dx, dy):
            if abs(d) > 1e-15:
                m = 1
                while (m - 0.5) / abs(d) < max_range:
                    ts.append((m - 0.5) / abs(d))
                    m += 1
        ts = sorted(ts) + [max_range]
        cells = []
        for t0, t1 in zip(ts[:-1], ts[1:]):
            if t1 <= t0:
                continue
            tm = 0.5 * (t0 + t1)
            cell = (math.floor(0.5 + tm * dy), math.floor(0.5 + tm * dx))
            if not cells or cells[-1] != cell:
                cells.append(cell)
        rays.append(np.array(cells, np.int64))
    return rays


def lidar_scan(truth: np.ndarray, pos, num_rays: int = 64, max_range: float = 10) -> np.ndarray:
    """One scan from ``pos``: int8[H, W] with revealed FREE/WALL codes, UNKNOWN elsewhere."""
    return lidar_reveal(np.zeros_like(truth), truth, pos, num_rays, max_range)


@cache
def _ray_arrays(num_rays: int, max_range: float):
    rays = ray_offsets(num_rays, max_range)
    m = max(len(r) for r in rays)
    offs = np.zeros((num_rays, m, 2), np.int64)
    valid = np.zeros((num_rays, m), bool)
    for k, r in enumerate(rays):
        offs[k, : len(r)] = r
        offs[k, len(r) :] = r[-1]
        valid[k, : len(r)] = True
    return offs, valid


def lidar_reveal(grid: np.ndarray, truth: np.ndarray, pos, num_rays: int = 64, max_range: float = 10):
    """Write one scan from ``pos`` into ``grid`` in place (and return it); all rays at once."""
    h, w = truth.shape
    offs, valid = _ray_arrays(num_rays, max_range)
    rr, cc = offs[..., 0] + pos[0], offs[..., 1] + pos[1]
    inside = (rr >= 0) & (rr < h) & (cc >= 0) & (cc < w)
    codes = np.where(inside, truth[np.clip(rr, 0, h - 1), np.clip(cc, 0, w - 1)], WALL)
    wall = codes == WALL
    before = np.cumsum(wall, axis=1) - wall  # walls strictly before each cell on its ray
    keep = valid & inside & (before == 0)
    grid[rr[keep], cc[keep]] = codes[keep]
    return grid


# --------------------------------------------------------------------------- BFS

_NEIGHBOURS = ((-1, 0), (0, -1), (0, 1), (1, 0))  # also the trace-back preference, as in mars_jax.world.paths


def bfs_distances(free: np.ndarray, source, max_dist: int | None = None) -> np.ndarray:
    """Deque BFS over FREE cells; int32[H, W] distances, -1 unreachable or beyond max_dist."""
    h, w = free.shape
    dist = np.full((h, w), -1, np.int32)
    sr, sc = int(source[0]), int(source[1])
    if not free[sr, sc]:
        return dist
    dist[sr, sc] = 0
    queue = deque([(sr, sc)])
    free_l = free.tolist()
    dist_l = dist.tolist()
    while queue:
        r, c = queue.popleft()
        d = dist_l[r][c]
        if max_dist is not None and d >= max_dist:
            continue
        for dr, dc in _NEIGHBOURS:
            nr, nc = r + dr, c + dc
            if 0 <= nr < h and 0 <= nc < w and free_l[nr][nc] and dist_l[nr][nc] < 0:
                dist_l[nr][nc] = d + 1
                queue.append((nr, nc))
    return np.array(dist_l, np.int32)


def nearest_target(free: np.ndarray, target: np.ndarray, source, max_dist: int | None = None):
    """Deque BFS with early exit: (found, (row, col), dist) of the nearest FREE target cell.

    Ties at the same distance go to the first cell in row-major order; the BFS stops once the
    layer at that distance is complete.
    """
    h, w = free.shape
    sr, sc = int(source[0]), int(source[1])
    if not free[sr, sc]:
        return False, (sr, sc), -1
    free_l, target_l = free.tolist(), target.tolist()
    seen = [[False] * w for _ in range(h)]
    seen[sr][sc] = True
    layer, d = [(sr, sc)], 0
    while layer:
        hits = [cell for cell in layer if target_l[cell[0]][cell[1]]]
        if hits:
            return True, min(hits), d
        if max_dist is not None and d >= max_dist:
            break
        nxt = []
        for r, c in layer:
            for dr, dc in _NEIGHBOURS:
                nr, nc = r + dr, c + dc
                if 0 <= nr < h and 0 <= nc < w and free_l[nr][nc] and not seen[nr][nc]:
                    seen[nr][nc] = True
                    nxt.append((nr, nc))
        layer, d = nxt, d + 1
    return False, (sr, sc), -1


def frontier(grid: np.ndarray) -> np.ndarray:
    """FREE cells with an UNKNOWN 4-neighbour."""
    unknown = np.pad(grid == UNKNOWN, 1)
    near = unknown[:-2, 1:-1] | unknown[2:, 1:-1] | unknown[1:-1, :-2] | unknown[1:-1, 2:]
    return (grid == FREE) & near


# --------------------------------------------------------------------------- environment
#
# The environment of mars_jax.envs in plain NumPy / Python, one agent decision at a time.


def crop(grid: np.ndarray, center, size: int, fill) -> np.ndarray:
    half = size // 2
    out = np.full((size, size), fill, grid.dtype)
    h, w = grid.shape
    r0, c0 = int(center[0]) - half, int(center[1]) - half
    rs, re, cs, ce = max(r0, 0), min(r0 + size, h), max(c0, 0), min(c0 + size, w)
    if rs < re and cs < ce:
        out[rs - r0 : re - r0, cs - c0 : ce - c0] = grid[rs:re, cs:ce]
    return out


def trace_back(dist: np.ndarray, goal) -> list[tuple[int, int]]:
    """Cells from the BFS source to ``goal`` following decreasing distance."""
    cell = (int(goal[0]), int(goal[1]))
    d = int(dist[cell])
    path = [cell]
    h, w = dist.shape
    while d > 0:
        for dr, dc in _NEIGHBOURS:
            r, c = cell[0] + dr, cell[1] + dc
            if 0 <= r < h and 0 <= c < w and dist[r, c] == d - 1:
                cell, d = (r, c), d - 1
                break
        path.append(cell)
    return path[::-1]


class ReferencePlan:
    """Local plan of one agent: cluster goals, feasibility, dead end, greedy goal."""

    def __init__(self, grid: np.ndarray, pos, window=45, per_side=5, box=63, bound=96):
        self.pos = (int(pos[0]), int(pos[1]))
        self.box = box
        self.field = bfs_distances(crop(grid == FREE, pos, box, False), (box // 2, box // 2), bound)
        front_box = frontier(crop(grid, pos, box, WALL))
        off = (box - window) // 2
        dist = self.field[off : off + window, off : off + window]
        front = front_box[off : off + window, off : off + window]
        c = window // per_side
        top = (self.pos[0] - window // 2, self.pos[1] - window // 2)
        self.feasible, self.goal, self.frontier, self.goal_dist = [], [], [], []
        best_front = None
        for a in range(per_side * per_side):
            r0, c0 = (a // per_side) * c, (a % per_side) * c
            cells = [
                (dist[r, q], r, q) for r in range(r0, r0 + c) for q in range(c0, c0 + c) if dist[r, q] >= 0
            ]
            fronts = [x for x in cells if front[x[1], x[2]]]
            pick = min(fronts) if fronts else (min(cells) if cells else None)
            self.feasible.append(bool(cells))
            self.frontier.append(bool(fronts))
            self.goal.append((top[0] + pick[1], top[1] + pick[2]) if pick else self.pos)
            self.goal_dist.append(int(pick[0]) if pick else -1)
            if fronts and (best_front is None or min(fronts) < best_front[0]):
                best_front = (min(fronts), a)
        self.dead_end = best_front is None
        if best_front is None:
            self.greedy_goal, self.greedy_action = (top[0], top[1]), 0
        else:
            (_, r, q), self.greedy_action = best_front
            self.greedy_goal = (top[0] + r, top[1] + q)

    def path(self, goal) -> list[tuple[int, int]]:
        origin = (self.pos[0] - self.box // 2, self.pos[1] - self.box // 2)
        cells = trace_back(self.field, (goal[0] - origin[0], goal[1] - origin[1]))
        return [(r + origin[0], c + origin[1]) for r, c in cells]


def global_path(grid: np.ndarray, pos, max_path: int):
    """Path to the nearest frontier cell of the whole map (None if none is reachable)."""
    free = grid == FREE
    found, cell, _ = nearest_target(free, frontier(grid), pos)
    if not found:
        return None
    return trace_back(bfs_distances(free, pos), cell)[: max_path + 1]


class ReferenceSwarm:
    """Algorithm 1 with k agents (mars_jax.envs.swarm.SwarmEnv), state as plain NumPy arrays."""

    def __init__(
        self,
        truth,
        starts,
        *,
        window=45,
        per_side=5,
        box=63,
        bound=96,
        max_path=None,
        stride=1,
        memory=32,
        comm_range=10.0,
        coverage=0.8,
        max_rounds=2000,
        new_squares="swarm",
        step_cost="total",
        stop="swarm",
        sharing="maps",
    ):
        self.truth = np.asarray(truth).copy()
        self.k = len(starts)
        self.window, self.per_side, self.box, self.bound, self.stride = window, per_side, box, bound, stride
        self.max_path = max_path or max(4 * self.truth.shape[0], bound)
        self.memory, self.comm_range, self.threshold, self.max_rounds = (
            memory,
            comm_range,
            coverage,
            max_rounds,
        )
        self.readings = (new_squares, step_cost, stop)
        self.sharing = sharing
        self.pos = [(int(r), int(c)) for r, c in starts]
        self.maps = [lidar_scan(self.truth, p) for p in self.pos]
        first_scan = [int((m != UNKNOWN).sum()) for m in self.maps]
        self.visited: list[list] = [[] for _ in range(self.k)]
        self.last_new = [0] * self.k
        self.rendezvous()
        self.swarm = np.max(np.stack(self.maps), axis=0)
        self.round = 0
        self.mates = np.zeros((self.k, self.k, 2), int)  # agent i's row j: where it knows j to stand
        self.mates_turn = np.full((self.k, self.k), -1)  # ... and the turn it was known (-1: never)
        self.share(0)
        self.metrics = {
            name: [0] * self.k
            for name in (
                "reward",
                "steps",
                "decisions",
                "global_calls",
                "fallbacks",
                "infeasible",
                "new_squares",
                "new_own",
            )
        }
        self.metrics["first_scan"] = first_scan
        self.metrics["coverage_makespan"] = [-1] * COVERAGE_STEPS
        self.reach_levels()

    def reach_levels(self):
        """Every coverage level (k / COVERAGE_STEPS of the FREE cells) the swarm map reaches for
        the first time gets the makespan now."""
        free = self.truth == FREE
        known, total = int((free & (self.swarm != UNKNOWN)).sum()), int(free.sum())
        at = self.metrics["coverage_makespan"]
        for level in range(COVERAGE_STEPS):
            if at[level] < 0 and known * COVERAGE_STEPS >= (level + 1) * total:
                at[level] = max(self.metrics["steps"])

    def share(self, turn: int):
        """After a turn: each agent knows where it stands; with ``"radio"`` every position is told
        to everyone, with ``"intents"`` agents within range tell each other theirs and then take,
        entry by entry, the freshest of the tables in range (the lowest agent index on ties)."""
        pos = np.array(self.pos, float)
        near = [
            [np.sum((pos[i] - pos[j]) ** 2) <= self.comm_range**2 for j in range(self.k)]
            for i in range(self.k)
        ]
        for i in range(self.k):
            for j in range(self.k):
                if i == j or self.sharing == "radio" or (self.sharing == "intents" and near[i][j]):
                    self.mates[i, j] = self.pos[j]
                    self.mates_turn[i, j] = turn
        if self.sharing == "intents":
            mates, rounds = self.mates.copy(), self.mates_turn.copy()
            for i in range(self.k):
                for b in range(self.k):
                    best = max((j for j in range(self.k) if near[i][j]), key=lambda j: (rounds[j, b], -j))
                    self.mates[i, b], self.mates_turn[i, b] = mates[best, b], rounds[best, b]

    def coverage(self) -> float:
        free = self.truth == FREE
        return float((free & (self.swarm != UNKNOWN)).sum() / free.sum())

    def explored(self, grid=None) -> bool:
        """``grid`` (default: the swarm map) knows >= threshold * total FREE cells, in float32
        as the JAX environment compares."""
        free = self.truth == FREE
        grid = self.swarm if grid is None else grid
        known = np.float32((free & (grid != UNKNOWN)).sum())
        return bool(known >= np.float32(self.threshold) * np.float32(free.sum()))

    def ended(self) -> bool:
        """The stop reading: the swarm map, or every agent's own map, is explored."""
        if self.readings[2] == "own":
            return all(self.explored(m) for m in self.maps)
        return self.explored()

    def rendezvous(self):
        pos = np.array(self.pos, float)
        old = [m.copy() for m in self.maps]
        for i in range(self.k):
            for j in range(self.k):
                if np.sum((pos[i] - pos[j]) ** 2) <= self.comm_range**2:
                    self.maps[i] = np.maximum(self.maps[i], old[j])

    def walk(self, i, path) -> int:
        """Cells new to the swarm map (``self.new_own``: to agent i's own map)."""
        steps = len(path) - 1
        own_before = int((self.maps[i] != UNKNOWN).sum())
        for s in range(1, steps + 1):
            if s % self.stride == 0 or s == steps:
                lidar_reveal(self.maps[i], self.truth, path[s])
        self.new_own = int((self.maps[i] != UNKNOWN).sum()) - own_before
        before = int((self.swarm != UNKNOWN).sum())
        self.swarm = np.maximum(self.swarm, self.maps[i])
        return int((self.swarm != UNKNOWN).sum()) - before

    def turn(self, i, action) -> float:
        if self.explored(self.maps[i] if self.readings[2] == "own" else None):
            return 0.0
        plan = ReferencePlan(self.maps[i], self.pos[i], self.window, self.per_side, self.box, self.bound)
        greedy = action < 0
        if plan.dead_end:
            path = global_path(self.maps[i], self.pos[i], self.max_path)
            if path is None:
                return 0.0
            self.metrics["global_calls"][i] += 1
        else:
            feasible = greedy or plan.feasible[action]
            use_greedy = greedy or not feasible
            if not feasible:
                self.metrics["fallbacks"][i] += 1
                self.metrics["infeasible"][i] += 1
            elif self.last_new[i] == 0:
                if self.pos[i] in self.visited[i][-self.memory :]:
                    use_greedy = True
                    if not greedy:
                        self.metrics["fallbacks"][i] += 1
                else:
                    self.visited[i].append(self.pos[i])
            else:
                self.visited[i] = []
            path = plan.path(plan.greedy_goal if use_greedy else plan.goal[action])
        new = self.walk(i, path)
        steps = len(path) - 1
        self.pos[i] = path[-1]
        self.last_new[i] = new
        self.rendezvous()
        makespan = max(self.metrics["steps"])
        self.metrics["steps"][i] += steps
        cost = max(self.metrics["steps"]) - makespan if self.readings[1] == "makespan" else steps
        reward = float((self.new_own if self.readings[0] == "own" else new) - cost)
        self.metrics["reward"][i] += reward
        self.metrics["new_squares"][i] += new
        self.metrics["new_own"][i] += self.new_own
        self.metrics["decisions"][i] += 1
        self.reach_levels()
        return reward

    def play_round(self, actions):
        rewards = []
        for i, a in enumerate(actions):
            rewards.append(self.turn(i, int(a)))
            self.share(self.round * self.k + i + 1)  # turns counted over the maze (0: its start)
        self.round += 1
        terminated = self.ended()
        return rewards, terminated, (not terminated) and self.round >= self.max_rounds


class ReferenceExploration(ReferenceSwarm):
    """The single-agent training MDP (mars_jax.envs.exploration.ExplorationEnv, train mode), one maze."""

    def __init__(self, truth, start, idle_reward=0.0, charge_relocation=False, **kwargs):
        super().__init__(truth, [start], **kwargs)
        self.idle_reward = idle_reward
        self.charge_relocation = charge_relocation

    def step(self, action: int) -> dict:
        plan = ReferencePlan(self.maps[0], self.pos[0], self.window, self.per_side, self.box, self.bound)
        feasible = plan.feasible[action]
        new = steps = 0
        if feasible:
            path = plan.path(plan.goal[action])
            new, steps = self.walk(0, path), len(path) - 1
            self.pos[0] = path[-1]
        reward = float(new - steps) if feasible else -10.0
        idle = feasible and steps == 0
        if idle:
            reward = float(self.idle_reward)
        explored = self.explored()
        after = ReferencePlan(self.maps[0], self.pos[0], self.window, self.per_side, self.box, self.bound)
        dead_end = after.dead_end and not explored
        reachable = True
        relocation = 0
        if dead_end:
            path = global_path(self.maps[0], self.pos[0], self.max_path)
            reachable = path is not None
            if reachable:
                relocation = self.walk(0, path) - (len(path) - 1)
                self.pos[0] = path[-1]
        if self.charge_relocation:
            reward += relocation
        self.last_new[0] = new
        self.round += 1
        maze_over = self.explored() or (dead_end and not reachable)
        terminated = maze_over if self.charge_relocation else (explored or dead_end)
        truncated = not terminated and self.round >= self.max_rounds
        return dict(
            reward=reward,
            feasible=feasible,
            idle=idle,
            new_squares=new,
            steps=steps,
            dead_end=dead_end,
            relocation_reward=float(relocation),
            terminated=terminated,
            truncated=truncated,
            maze_done=maze_over or truncated,
        )


def cluster_features(grid: np.ndarray, pos, plan: ReferencePlan, window=45, per_side=5, bound=96, radius=10):
    """mars_jax.envs.observations.cluster_features, cell by cell: float64[per_side**2, 12]."""
    c = window // per_side
    half = window // 2
    top = (pos[0] - half, pos[1] - half)
    win = crop(grid, pos, window, WALL)
    off = (plan.box - window) // 2
    dist = plan.field[off : off + window, off : off + window]
    front = frontier(win) & (dist >= 0)
    fronts = [plan.goal_dist[a] for a in range(per_side**2) if plan.frontier[a]]
    nearest = min(fronts) if fronts else None
    wide = crop(grid, pos, window + 2 * radius, WALL)
    centre = (per_side - 1) / 2
    rows = []
    for a in range(per_side**2):
        r0, c0 = (a // per_side) * c, (a % per_side) * c
        block = win[r0 : r0 + c, c0 : c0 + c]
        g = plan.goal[a]
        gr, gc = g[0] - top[0] + radius, g[1] - top[1] + radius
        near = (wide[gr - radius : gr + radius + 1, gc - radius : gc + radius + 1] == UNKNOWN).sum()
        feasible = plan.feasible[a]
        rows.append(
            [
                float(feasible),
                float(plan.frontier[a]),
                plan.goal_dist[a] / bound if feasible else 0.0,
                (plan.goal_dist[a] - nearest) / bound if plan.frontier[a] else 1.0,
                (block == UNKNOWN).mean(),
                (block == FREE).mean(),
                (block == WALL).mean(),
                front[r0 : r0 + c, c0 : c0 + c].mean(),
                near / (2 * radius + 1) ** 2 if feasible else 0.0,
                (a // per_side - centre) / centre,
                (a % per_side - centre) / centre,
                (grid != UNKNOWN).mean(),
            ]
        )
    return np.array(rows)
