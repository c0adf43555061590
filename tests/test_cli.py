"""The shared command-line toolkit: list parsing, one error class, and no JAX behind --help."""

import subprocess
import sys
from pathlib import Path

import pytest

from mars_jax.infra import cli

ROOT = Path(__file__).resolve().parent.parent


def test_int_list_parses_and_names_the_flag():
    assert cli.int_list("50, 100,200", "--sizes", 15) == [50, 100, 200]
    for text, message in [
        ("50,x", "--sizes must be comma-separated integers"),
        ("", "--sizes is empty"),
        ("10,50", "--sizes values must be at least 15"),
        ("50,50", "--sizes has a repeated value"),
    ]:
        with pytest.raises(cli.UsageError, match=message):
            cli.int_list(text, "--sizes", 15)


def test_config_and_checkpoint_errors_are_usage_errors():
    from mars_jax.learn import checkpoint, config

    assert issubclass(config.ConfigError, cli.UsageError)
    assert issubclass(checkpoint.CheckpointError, cli.UsageError)


@pytest.mark.parametrize("script", ["train.py", "eval.py"])
def test_help_loads_no_jax(script):
    """``--help`` answers without importing JAX (the CLIs import it only to do the work)."""
    code = (
        "import runpy, sys\n"
        f"sys.argv = [{script!r}, '--help']\n"
        "try:\n"
        f"    runpy.run_path({script!r}, run_name='__main__')\n"
        "except SystemExit:\n"
        "    pass\n"
        "print('jax loaded' if 'jax' in sys.modules else 'no jax')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip().endswith("no jax"), out.stdout[-300:]
