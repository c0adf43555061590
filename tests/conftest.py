"""Shared fixtures: compiled functions and maze batches are built once per test session."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from mars_jax import maze


@pytest.fixture(scope="session")
def mazes():
    """A function (size, count, loop_fraction) -> np.int8[count, size, size], memoised."""
    cache: dict = {}

    def get(size: int, count: int = 16, loop_fraction: float = 0.0, seed: int = 0):
        key = (size, count, loop_fraction, seed)
        if key not in cache:
            keys = jax.random.split(jax.random.key(seed), count)
            cache[key] = np.asarray(maze.generate_batch(keys, size, loop_fraction=loop_fraction))
        return cache[key]

    return get


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(1234)
