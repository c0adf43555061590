"""Shared fixtures: compiled functions and maze batches are built once per test session."""

from __future__ import annotations

import os
from pathlib import Path

# The tests compile far more than they run, so XLA's CPU backend compiles for speed of compiling:
# optimisation level 0 and the older loop emitters instead of the fusion emitters. Compiling
# ExplorationEnv's step on 15x15 mazes: 7.7 s at the defaults, 6.2 s at level 0, 2.9 s with
# both (AMD EPYC, 2 cores, 2026-12-20); every test passes the same. Set before JAX loads; the
# subprocesses the tests start inherit it (benchmarks run by hand do not).
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from mars_jax.world import maze  # noqa: E402

# XLA's persistent compilation cache, shared by the xdist workers and the subprocesses the tests
# start (train.py runs, the SIGKILL test, the two-device run): the same tiny configs compile once
# per machine instead of once per process. Compiled programs are keyed by their HLO and the JAX
# version, so results are unchanged; a clean clone (CI) starts empty.
_CACHE = Path(__file__).resolve().parent.parent / ".pytest_cache" / "jax-compilation"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_CACHE))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update(
    "jax_persistent_cache_min_compile_time_secs",
    float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]),
)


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
