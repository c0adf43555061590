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
    """Grid int8[size, size] of FREE/WALL from opened walls (same layout as mars_jax.maze)."""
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

_MOVES = ((-1, 0), (0, -1), (0, 1), (1, 0))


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
        for dr, dc in _MOVES:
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
            for dr, dc in _MOVES:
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
