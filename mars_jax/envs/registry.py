"""``mars_jax.make(name, **overrides)``: environments by name.

Names: ``Exploration-{size}-v0`` (the single-agent training MDP), ``Swarm-{size}-k{k}-v0``
(Algorithm 1 with k agents) for sizes 50, 100, 200 and k in 1, 2, 3, 5, 8, in the paper's
mazes; ``Exploration-{world}-{size}-v0`` and ``Swarm-{world}-{size}-k{k}-v0`` in the generated
worlds ``maze``, ``rooms`` (floor plans) and ``caves`` (a bank of the user's maps is
``world="bank"`` with ``EnvParams.maze_bank``, ``world.bank.load_bank``); any other
``EnvConfig`` field can be overridden (``make("Swarm-100-k5-v0", comm_range=...)`` is a params
field: pass those to ``env.default_params.replace``).
"""

from __future__ import annotations

import difflib

from mars_jax.envs.exploration import ExplorationEnv
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvConfig

GENERATED_WORLDS = ("maze", "rooms", "caves")
REGISTRY: dict[str, tuple[type, dict]] = {}
for _size in (50, 100, 200):
    for _world in ("", *GENERATED_WORLDS):
        _name, _w = (f"{_world}-", dict(world=_world)) if _world else ("", {})
        REGISTRY[f"Exploration-{_name}{_size}-v0"] = (
            ExplorationEnv,
            dict(size=_size, num_agents=1, train=True, **_w),
        )
        for _k in (1, 2, 3, 5, 8):
            REGISTRY[f"Swarm-{_name}{_size}-k{_k}-v0"] = (
                SwarmEnv,
                dict(size=_size, num_agents=_k, train=False, **_w),
            )


def make(name: str, **overrides):
    """The registered environment ``name`` with ``EnvConfig`` fields overridden."""
    if name not in REGISTRY:
        close = difflib.get_close_matches(name, REGISTRY, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"unknown environment {name!r}{hint} (see mars_jax.envs.registry.REGISTRY)")
    cls, kwargs = REGISTRY[name]
    fields = set(EnvConfig.__dataclass_fields__)
    unknown = sorted(set(overrides) - fields)
    if unknown:
        close = difflib.get_close_matches(unknown[0], fields, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"unknown EnvConfig field {unknown[0]!r}{hint}")
    return cls(EnvConfig(**{**kwargs, **overrides}))
