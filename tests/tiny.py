"""The tiny training config the train.py tests share (15x15 mazes, 4 envs, a 2/4-filter CNN):
one compilation serves every test that uses it (the other keys only steer the host loop)."""

# For the few tests that run long (short learning runs): XLA's optimisation level 1 for that one
# program, against conftest's level 0 for the rest. test_dqn's learning run of 150 iterations
# (compile + run, two runs each, AMD EPYC, 2 cores, 2026-12-21): level 0 20.0 + 14.7 and
# 14.6 + 17.0 s, level 1 26.8 + 5.5 and 20.5 + 4.9 s, level 3 34.6 + 5.9 and 26.2 + 5.1 s; the
# same infeasible rates at every level.
OPTIMISED = {"xla_backend_optimization_level": 1}

TINY = {
    "size": 15,
    "num_envs": 4,
    "total_steps": 4 * 6,
    "maze_bank": 4,
    "buffer_size": 64,
    "learning_starts": 8,
    "batch_size": 8,
    "features": [2, 4],
    "log_every": 2,
    "checkpoint_every": 2,
    "max_rounds": 40,
}


def small_config(num_envs: int, iterations: int, **overrides):
    """A ``dqn.DQNConfig`` on 15x15 mazes, ``num_envs`` envs with a bank of as many mazes,
    running ``iterations`` iterations of one env step each (``overrides`` set the rest)."""
    from mars_jax.learn import dqn

    return dqn.DQNConfig(
        size=15, num_envs=num_envs, total_steps=num_envs * iterations, maze_bank=num_envs, **overrides
    )
