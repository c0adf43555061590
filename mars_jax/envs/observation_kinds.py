"""The names of the observation kinds (``EnvConfig.observation``) and what a configuration must
satisfy to use one. JAX-free and importing nothing of mars_jax: ``EnvConfig`` checks its kind here,
and ``observations.KIND`` (one record per kind: shapes, dtypes, bounds and functions) is keyed by
these names.
"""

from __future__ import annotations

KINDS = ("map", "distance", "features", "team")
DISTANCE_BYTE = 255  # the ``"distance"`` kind's path lengths are bytes, 255 meaning unreachable


def check_kind(kind: str) -> None:
    """Raise ``ValueError`` unless ``kind`` is one of ``KINDS``."""
    if kind not in KINDS:
        raise ValueError(f"observation must be one of {KINDS}, got {kind!r}")


def check_config(kind: str, path_bound: int) -> None:
    """Raise ``ValueError`` naming the problem if ``kind`` cannot be observed with these settings."""
    check_kind(kind)
    if kind == "distance" and path_bound >= DISTANCE_BYTE:
        raise ValueError(
            f"the distance observation holds path lengths in a byte: path_bound must be below "
            f"{DISTANCE_BYTE}, got {path_bound}"
        )
