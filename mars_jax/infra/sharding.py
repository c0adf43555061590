"""The env batch spread over devices: a 1-D mesh with axis ``"env"``.

Arrays batched over envs (the env states and observations of a ``RunnerState``, the episodes of
an evaluation) are split along their leading axis; parameters, optimiser state, the replay
buffer, PRNG keys and counters are replicated. ``jit``'s SPMD partitioner then steps each
device's envs where they live, and the gradient step splits the sampled batch over the same axis,
so the batch-mean gradient is an all-reduce (the devices' gradients averaged) and every device
applies the same update. The program is the one that runs on one device: results agree up to
the order of floating-point sums.

Multi-process (``mars_jax.infra.distributed``, ``train.py --distributed``): the mesh spans every
process's devices and each process steps the envs on its own; ``eval.py --distributed`` gives
each process its share of the episodes instead (``evaluation.timed_rollout``'s ``part``).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

ENV_AXIS = "env"


def make_mesh(num_devices: int | None = None, local: bool = False) -> Mesh:
    """A mesh over the first ``num_devices`` of ``jax.devices()`` (default: all of them; with
    ``local``, this process's devices only: ``jax.local_devices()``)."""
    devices = jax.local_devices() if local else jax.devices()
    n = len(devices) if num_devices is None else num_devices
    if not 1 <= n <= len(devices):
        raise ValueError(f"devices must be between 1 and {len(devices)} (the devices JAX sees), got {n}")
    return Mesh(np.asarray(devices[:n]), (ENV_AXIS,))


def batched(mesh: Mesh) -> NamedSharding:
    """Split along the leading (env or episode) axis."""
    return NamedSharding(mesh, PartitionSpec(ENV_AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, PartitionSpec())


def check_divisible(name: str, value: int, mesh: Mesh) -> None:
    n = mesh.devices.size
    if value % n:
        raise ValueError(f"{name} ({value}) must be divisible by the number of devices ({n})")


def runner_shardings(state: Any, mesh: Mesh) -> Any:
    """A pytree like ``state`` (a ``dqn.RunnerState``, concrete or abstract) of shardings: env
    states, observations and the pending n-step transitions split over envs, everything else
    replicated."""
    rep = replicated(mesh)
    env = batched(mesh)
    out = jax.tree_util.tree_map(lambda _: rep, state)
    split = lambda tree: jax.tree_util.tree_map(lambda _: env, tree)  # noqa: E731
    return out.replace(
        env_state=split(state.env_state),
        obs=split(state.obs),
        pending=split(state.pending),
        pending_end=env,
    )


def shard_batch(tree: Any, mesh: Mesh) -> Any:
    """``jax.device_put`` of every leaf split along its leading axis."""
    return jax.device_put(tree, batched(mesh))
