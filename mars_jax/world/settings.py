"""A world's settings: which are static (they fix shapes: ``EnvConfig`` fields) and which are
shares that may be traced (``EnvParams`` fields), and the one check every share gets."""

from __future__ import annotations

import jax
import numpy as np

# The generators' static settings beside ``world`` and ``size`` (``worlds.check`` / ``generate``).
STATIC = ("width", "thickness", "room_depth", "room_min_side", "door_width", "cave_steps")
# Their shares in [0, 1] (``worlds.generate``): maze loops, floor plans' extra doors and open
# walls, the caves' first WALL share.
SHARES = ("loop_fraction", "extra_doors", "open_plan", "cave_fill")


def of(source, names: tuple[str, ...]) -> dict:
    """{name: source.name} for ``names``: an ``EnvConfig``'s ``STATIC`` settings or an
    ``EnvParams``' ``SHARES``, as keyword arguments for ``worlds.check`` / ``generate``."""
    return {n: getattr(source, n) for n in names}


def check_share(value, what: str) -> None:
    """Raise ValueError unless a concrete ``value`` is a number in [0, 1] (traced values pass);
    the message starts with ``what``."""
    if isinstance(value, jax.core.Tracer):
        return
    v = np.asarray(value)
    if v.shape != () or not np.issubdtype(v.dtype, np.number) or not 0.0 <= float(v) <= 1.0:
        raise ValueError(f"{what} must be a number in [0, 1], got {value!r}")
