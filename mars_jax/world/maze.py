"""Random, fully explorable mazes grown from the centre (randomised Prim's, computed in parallel).

The maze lives on a lattice of ``n x n`` maze cells, each a ``width x width`` block of FREE
cells, separated by walls ``thickness`` cells thick. Neighbouring maze cells are joined by
opening the wall between them. The opened walls form a spanning tree of the lattice: the one
randomised Prim's algorithm grows from the centre cell on random distinct edge weights. Prim's
from any start returns the minimum spanning tree (MST) of those weights, which Boruvka's
algorithm finds in O(log n) data-parallel rounds; that is what runs here. A fraction
``loop_fraction`` of the remaining walls between maze cells is then opened to add loops.

Sizes off the lattice are padded with WALL on the bottom and right; the border is WALL.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from mars_jax.world.maps import CELL_DTYPE, FREE, WALL
from mars_jax.world.settings import check_share

MIN_SIZE = 15


class Lattice(NamedTuple):
    """Static geometry of a maze of a given size (all Python ints)."""

    size: int
    width: int
    thickness: int
    n: int  # maze cells per side
    used: int  # rows/cols covered by the lattice; the rest is padding

    @property
    def num_edges(self) -> int:
        return 2 * self.n * (self.n - 1)


def lattice(size: int, width: int = 1, thickness: int = 1) -> Lattice:
    """Validate the static maze parameters and return the lattice geometry.

    Raises ValueError naming the bad parameter.
    """
    for name, value in (("size", size), ("corridor width", width), ("wall thickness", thickness)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise ValueError(f"maze {name} must be an integer, got {value!r}")
    if size < MIN_SIZE:
        raise ValueError(f"maze size must be at least {MIN_SIZE}, got {size}")
    if width < 1:
        raise ValueError(f"maze corridor width must be at least 1, got {width}")
    if thickness < 1:
        raise ValueError(f"maze wall thickness must be at least 1, got {thickness}")
    n = (size - thickness) // (width + thickness)
    if n < 2:
        raise ValueError(
            f"maze size {size} is too small for corridor width {width} and wall thickness "
            f"{thickness}: it fits fewer than 2 maze cells per side"
        )
    return Lattice(int(size), int(width), int(thickness), int(n), int(thickness + n * (width + thickness)))


_NO_EDGE = 0xFFFFFFFF


def _mix32(x: jax.Array) -> jax.Array:
    """A bijection of uint32 (the MurmurHash3 finaliser)."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x85EBCA6B)
    x = x ^ (x >> 13)
    x = x * jnp.uint32(0xC2B2AE35)
    return x ^ (x >> 16)


def edge_weights(key: jax.Array, n: int) -> tuple[jax.Array, jax.Array]:
    """Random distinct edge weights of the n x n lattice, from ``key``.

    Returns (right uint32[n, n-1], down uint32[n-1, n]): ``right[i, j]`` weighs the wall between
    maze cells (i, j) and (i, j+1), ``down[i, j]`` the one between (i, j) and (i+1, j). The
    weights are a keyed bijection of the edge ids, hence distinct; their order is pseudo-random.
    Edge ids, as used by references: right edges row-major first, then down edges row-major.
    """
    k = jax.random.bits(key, (2,), jnp.uint32)
    ids = jnp.arange(2 * n * (n - 1), dtype=jnp.uint32)
    w = _mix32(_mix32(ids ^ k[0]) ^ k[1])
    nh = n * (n - 1)
    return w[:nh].reshape(n, n - 1), w[nh:].reshape(n - 1, n)


def _mst_batch(right: jax.Array, down: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Boruvka's MST for a batch of lattices, run as one graph: weights [B, n, n-1], [B, n-1, n]."""
    b, n = right.shape[0], right.shape[1]
    num = b * n * n
    ids = jnp.arange(num, dtype=jnp.int32)
    no_edge = jnp.uint32(_NO_EDGE)

    def pad(x, side, value):
        # side: (axis, before) -> pad one row/column on that side so x lines up with the nodes.
        axis, before = side
        cfg = [(0, 0)] * 3
        cfg[axis] = (1, 0) if before else (0, 1)
        return jnp.pad(x, cfg, constant_values=value)

    # The four neighbours of a node: right, left, down, up.
    sides = ((2, False), (2, True), (1, False), (1, True))

    def round_(state):
        comp, tree_r, tree_d, _ = state
        cross_r = comp[:, :, :-1] != comp[:, :, 1:]
        cross_d = comp[:, :-1, :] != comp[:, 1:, :]
        w_r, w_d = jnp.where(cross_r, right, no_edge), jnp.where(cross_d, down, no_edge)
        nbr = (comp[:, :, 1:], comp[:, :, :-1], comp[:, 1:, :], comp[:, :-1, :])
        cand_w = jnp.stack([pad(w, s, no_edge) for w, s in zip((w_r, w_r, w_d, w_d), sides)])
        cand_ok = jnp.stack([pad(c, s, False) for c, s in zip((cross_r, cross_r, cross_d, cross_d), sides)])
        cand_c = jnp.stack([pad(c, s, 0) for c, s in zip(nbr, sides)])
        direction = jnp.argmin(cand_w, axis=0)
        node_best = jnp.min(cand_w, axis=0)
        flat = comp.reshape(-1)
        # Lightest edge leaving each component (a component is named by its root node).
        comp_best = jnp.full(num, no_edge).at[flat].min(node_best.reshape(-1))
        owner = jnp.any(cand_ok, axis=0) & (node_best == comp_best[flat].reshape(comp.shape))
        target = jnp.take_along_axis(cand_c, direction[None], 0)[0]
        parent = ids.at[jnp.where(owner, comp, num).reshape(-1)].set(target.reshape(-1), mode="drop")
        # Distinct weights: the only cycles are pairs that chose the same edge; the smaller roots.
        parent = jnp.where((parent[parent] == ids) & (ids < parent), ids, parent)

        def jump(s):
            p, _ = s
            pp = p[p]
            return pp, jnp.any(pp != p)

        parent, _ = jax.lax.while_loop(lambda s: s[1], jump, (parent, True))
        chosen = [owner & (direction == k) for k in range(4)]
        tree_r = tree_r | chosen[0][:, :, :-1] | chosen[1][:, :, 1:]
        tree_d = tree_d | chosen[2][:, :-1, :] | chosen[3][:, 1:, :]
        comp = parent[flat].reshape(comp.shape)
        return comp, tree_r, tree_d, jnp.sum(comp.reshape(-1) == ids)

    init = (
        ids.reshape(b, n, n),
        jnp.zeros((b, n, n - 1), bool),
        jnp.zeros((b, n - 1, n), bool),
        jnp.int32(num),
    )
    _, tree_r, tree_d, _ = jax.lax.while_loop(lambda s: s[3] > b, round_, init)
    return tree_r, tree_d


@jax.custom_batching.custom_vmap
def minimum_spanning_tree(right: jax.Array, down: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The MST of the n x n lattice for distinct weights (see ``edge_weights``).

    Boruvka's algorithm: every component joins along its lightest outgoing edge, then pointer
    jumping names the merged components; at most ceil(log2(n*n)) rounds. Returns the tree edges
    (right bool[n, n-1], down bool[n-1, n]); exactly n*n - 1 are True. Under ``jax.vmap`` the
    batch runs as one disjoint graph (a custom batching rule), which is much faster than
    batching each scatter.
    """
    tree_r, tree_d = _mst_batch(right[None], down[None])
    return tree_r[0], tree_d[0]


@minimum_spanning_tree.def_vmap
def _mst_vmap(axis_size, in_batched, right, down):
    right_b, down_b = in_batched
    if not right_b:
        right = jnp.broadcast_to(right, (axis_size, *right.shape))
    if not down_b:
        down = jnp.broadcast_to(down, (axis_size, *down.shape))
    lead = right.shape[:-2]
    tree_r, tree_d = _mst_batch(right.reshape(-1, *right.shape[-2:]), down.reshape(-1, *down.shape[-2:]))
    return (tree_r.reshape(*lead, *tree_r.shape[1:]), tree_d.reshape(*lead, *tree_d.shape[1:])), (True, True)


def render(open_right: jax.Array, open_down: jax.Array, lat: Lattice) -> jax.Array:
    """Draw a maze from its open walls (bool[n, n-1], bool[n-1, n]): int8[size, size] FREE/WALL."""
    n, w, t = lat.n, lat.width, lat.thickness
    coarse = jnp.zeros((2 * n + 1, 2 * n + 1), bool)
    coarse = coarse.at[1::2, 1::2].set(True)
    coarse = coarse.at[1::2, 2:-1:2].set(open_right)
    coarse = coarse.at[2:-1:2, 1::2].set(open_down)
    reps = np.array([t if i % 2 == 0 else w for i in range(2 * n + 1)])
    fine = jnp.repeat(coarse, reps, axis=0, total_repeat_length=lat.used)
    fine = jnp.repeat(fine, reps, axis=1, total_repeat_length=lat.used)
    pad = lat.size - lat.used
    fine = jnp.pad(fine, ((0, pad), (0, pad)), constant_values=False)
    return jnp.where(fine, FREE, WALL).astype(CELL_DTYPE)


@functools.partial(jax.jit, static_argnames=("size", "width", "thickness"))
def _generate(key, loop_fraction, size, width, thickness):
    lat = lattice(size, width, thickness)
    k_weights, k_right, k_down = jax.random.split(key, 3)
    tree_r, tree_d = minimum_spanning_tree(*edge_weights(k_weights, lat.n))
    loops_r = jax.random.uniform(k_right, tree_r.shape) < loop_fraction
    loops_d = jax.random.uniform(k_down, tree_d.shape) < loop_fraction
    return render(tree_r | loops_r, tree_d | loops_d, lat)


def generate(
    key: jax.Array,
    size: int,
    width: int = 1,
    thickness: int = 1,
    loop_fraction: float | jax.Array = 0.0,
) -> jax.Array:
    """A random maze int8[size, size] of FREE (1) and WALL (2) cells.

    Args:
      key: PRNG key; the same key gives the same maze.
      size: side L of the square grid (static, >= 15).
      width: corridor width in cells (static, >= 1).
      thickness: wall thickness in cells (static, >= 1).
      loop_fraction: chance that each wall between two maze cells left closed by the tree is
        opened, adding loops (0: a perfect maze, 1: every wall between maze cells open). May be
        traced; a concrete value outside [0, 1] raises ValueError.

    Pure and jit-compiled; ``jax.vmap(lambda k: generate(k, size))(keys)`` batches it, and so
    does ``generate_batch(keys, size)``.
    """
    return _generate(key, _checked(size, width, thickness, loop_fraction), size, width, thickness)


def generate_batch(
    keys: jax.Array,
    size: int,
    width: int = 1,
    thickness: int = 1,
    loop_fraction: float | jax.Array = 0.0,
) -> jax.Array:
    """Mazes int8[B, size, size] for a batch of keys [B]; equals stacking ``generate`` calls."""
    return _generate_batch(keys, _checked(size, width, thickness, loop_fraction), size, width, thickness)


def _checked(size: int, width: int, thickness: int, loop_fraction) -> jax.Array:
    """Validate the maze parameters (ValueError naming the bad one); loop_fraction as float32."""
    lattice(size, width, thickness)
    check_share(loop_fraction, "maze: loop_fraction")
    return jnp.asarray(loop_fraction, jnp.float32)


@functools.partial(jax.jit, static_argnames=("size", "width", "thickness"))
def _generate_batch(keys, loop_fraction, size, width, thickness):
    return jax.vmap(lambda k: _generate(k, loop_fraction, size, width, thickness))(keys)


def sample_free_cell(key: jax.Array, grid: jax.Array) -> jax.Array:
    """A uniformly random FREE cell of ``grid`` as int32[2] (row, col). Pure; vmaps."""
    flat = (grid == FREE).reshape(-1)
    logits = jnp.where(flat, 0.0, -jnp.inf)
    idx = jax.random.categorical(key, logits)
    return jnp.stack([idx // grid.shape[1], idx % grid.shape[1]]).astype(jnp.int32)
