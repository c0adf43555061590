"""What the command lines share (``train.py``, ``eval.py``, ``python -m mars_jax.evaluate.evaluation``,
``benchmarks/``): one-line usage errors, exit codes, comma-separated integer lists.

Imports nothing heavy (no JAX), so ``--help`` and bad flags answer at once. Every error of bad
input (a flag, a config file, a checkpoint path) is a ``UsageError``: ``config.ConfigError``
and ``checkpoint.CheckpointError`` are ones too, so a CLI catches one class.
"""

from __future__ import annotations

import argparse
import sys

EXIT_OK = 0
EXIT_USAGE = 2  # bad input: one line on stderr, nothing written
EXIT_DIVERGED = 3  # training: NaN or inf in the loss or the parameters
EXIT_INTERRUPTED = 130  # Ctrl-C: what finished is kept


class UsageError(ValueError):
    """Bad input: printed as one line, exit code ``EXIT_USAGE``."""


class Parser(argparse.ArgumentParser):
    """``argparse`` whose errors raise ``UsageError`` (one line, no usage dump)."""

    def error(self, message: str):
        raise UsageError(message)


def int_list(text: str, flag: str, minimum: int = 1) -> list[int]:
    """Comma-separated integers, each at least ``minimum``, no repeats; ``UsageError`` naming
    ``flag`` otherwise."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"{flag} must be comma-separated integers, got {text!r}") from None
    if not values:
        raise UsageError(f"{flag} is empty")
    if min(values) < minimum:
        raise UsageError(f"{flag} values must be at least {minimum}, got {text!r}")
    if len(set(values)) != len(values):
        raise UsageError(f"{flag} has a repeated value: {text!r}")
    return values


def fail(prog: str, error: BaseException | str) -> int:
    """Print ``prog: error: ...`` on stderr; returns ``EXIT_USAGE``."""
    print(f"{prog}: error: {error}", file=sys.stderr)
    return EXIT_USAGE
