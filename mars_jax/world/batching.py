"""Batching rules: a per-item function whose ``vmap`` runs one batched computation
(``whole_batch``), and one computed only for the items of a batch that need it (``where_needed``).

Under ``jax.vmap`` a per-item ``lax.cond`` becomes a select: both branches run for every item.
``where_needed`` carries a batching rule instead, which looks at the whole batch once: nothing
is computed when no item needs it, the needing items are gathered into a fraction of the batch
when they fit (batches of ``MIN_GATHER_BATCH`` or more), and the whole batch is computed
otherwise. Results are exactly the per-item ones.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

COMPACT_FRACTION = 8  # the gathered branch holds batch // 8 items (at least 1)
# Batches under this size have no gathered branch (none or everyone): it would hold one or two
# items, and each branch is a copy of ``fn`` in the compiled program (nested rules multiply them).
# Tracing and compiling the trainer at 4 envs on 15x15 mazes: 24.0 and 25.0 s with it, 18.7 and
# 18.1 s without (StableHLO 17,387 lines against 12,539; AMD EPYC, 2 cores, 2026-12-21).
MIN_GATHER_BATCH = 16
# ``where_needed(..., fine=True)`` adds a smaller gathered branch of batch // 32 items in batches
# of 256 or more (``FINE_BATCH``), for a rare and costly ``fn``: the global planner, which in a
# round of 512 floor plans searches for about 9 agents. Seven searches of 100x100 floor plans
# in a branch of 16 took 1.46 ms against 4.68 ms in one of 64 (AMD EPYC, 2 cores, 2026-12-21).
FINE_FRACTION = 32
FINE_BATCH = 256


def broadcast_unbatched(axis_size: int, in_batched, *args: Any) -> list[Any]:
    """For a batching rule: ``args`` (pytrees) with their unbatched leaves (``in_batched`` False,
    as JAX hands them to the rule) broadcast to a leading axis of ``axis_size``."""

    def full(x, batched):
        return x if batched else jnp.broadcast_to(x, (axis_size, *jnp.shape(x)))

    return [jax.tree_util.tree_map(full, a, b) for a, b in zip(args, in_batched)]


def whole_batch(core: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap ``core`` (array arguments with a leading batch axis -> a pytree of arrays with one)
    as a per-item function whose ``jax.vmap`` calls ``core`` once on the whole batch (unbatched
    arguments are broadcast); an unbatched call runs ``core`` on a batch of one."""

    @jax.custom_batching.custom_vmap
    def single(*args):
        return jax.tree_util.tree_map(lambda x: x[0], core(*(a[None] for a in args)))

    @single.def_vmap
    def _rule(axis_size, in_batched, *args):
        out = core(*broadcast_unbatched(axis_size, in_batched, *args))
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return single


def where_needed(
    fn: Callable[..., Any], need: jax.Array, fallback: Any, *args: Any, fine: bool = False
) -> Any:
    """``fn(*args)`` where ``need`` (bool), else ``fallback`` (a pytree shaped as ``fn``'s result).

    Unbatched it computes ``fn`` and selects. Under ``jax.vmap`` only the items whose ``need``
    is True pay for ``fn`` (see the module docstring); ``fn`` must be a per-item function.
    ``fine`` (static) adds a gathered branch of batch // ``FINE_FRACTION`` items in batches of
    ``FINE_BATCH`` or more (one more copy of ``fn`` in the program).
    """

    @jax.custom_batching.custom_vmap
    def single(need, fallback, *args):
        out = fn(*args)
        return jax.tree_util.tree_map(lambda a, b: jnp.where(need, a, b), out, fallback)

    @single.def_vmap
    def _rule(axis_size, in_batched, need, fallback, *args):
        need, fallback = broadcast_unbatched(axis_size, in_batched[:2], need, fallback)
        leaves, treedef = jax.tree_util.tree_flatten(tuple(args))
        batched = jax.tree_util.tree_leaves(tuple(in_batched[2:]))
        caps = [max(1, axis_size // COMPACT_FRACTION)]
        if fine and axis_size >= FINE_BATCH:
            caps.insert(0, axis_size // FINE_FRACTION)
        count = jnp.sum(need)

        def call(rows: jax.Array | None, size: int):
            """``fn`` on the items ``rows`` (all when None); unbatched arguments stay unbatched."""
            if not any(batched):  # every item computes the same thing
                out = fn(*jax.tree_util.tree_unflatten(treedef, leaves))
                return jax.tree_util.tree_map(lambda o: jnp.broadcast_to(o, (size, *o.shape)), out)
            picked = [x[rows] if b and rows is not None else x for x, b in zip(leaves, batched)]
            per_item = lambda *xs: fn(*jax.tree_util.tree_unflatten(treedef, xs))  # noqa: E731
            return jax.vmap(per_item, in_axes=[0 if b else None for b in batched])(*picked)

        def gathered(cap: int):
            idx = jnp.nonzero(need, size=cap, fill_value=0)[0]
            used = jnp.arange(cap) < count
            out = call(idx, cap)
            at = jnp.where(used, idx, axis_size)  # unused slots drop
            return jax.tree_util.tree_map(lambda base, o: base.at[at].set(o, mode="drop"), fallback, out)

        def everyone():
            out = call(None, axis_size)
            pick = lambda a, b: jnp.where(need.reshape(-1, *(1,) * (a.ndim - 1)), a, b)  # noqa: E731
            return jax.tree_util.tree_map(pick, out, fallback)

        if axis_size < MIN_GATHER_BATCH:
            out = jax.lax.cond(count == 0, lambda: fallback, everyone)
        else:
            # 0: nobody; 1..len(caps): the smallest gathered branch that holds them; then everyone
            branch = jnp.where(count == 0, 0, 1 + sum((count > c).astype(jnp.int32) for c in caps))
            gathers = [lambda c=c: gathered(c) for c in caps]
            out = jax.lax.switch(branch, [lambda: fallback, *gathers, everyone])
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return single(need, fallback, *args)
