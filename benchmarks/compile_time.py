"""How long the trainer takes to trace and compile: what train.py, eval.py and every test pay
before their first step. The test suite is bound by it, so this is also the yardstick that says
whether a slow suite is the code or a slow stretch of the machine (run it beside a suite's time).

    python benchmarks/compile_time.py --configs tiny,default --repeats 3

``tiny`` is the tests' training config (15x15 mazes, 4 envs, a 2/4-filter CNN, 6 iterations),
``default`` the shipped config (``configs/default.yaml``). Each is traced, lowered and compiled
``--repeats`` times from a fresh function, with XLA's persistent compilation cache off; the
medians are reported. ``--xla-flags tests`` compiles at the tests' XLA flags (optimisation level
0, no fusion emitters; ``tests/conftest.py``), ``default`` at XLA's defaults. The flags must be
set before JAX starts, so the script sets them and runs itself again when they differ.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TEST_FLAGS = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"
CONFIGS = ("tiny", "default")
TINY = dict(
    size=15, num_envs=4, total_steps=24, maze_bank=4, buffer_size=64, learning_starts=8, batch_size=8,
    features=(2, 4), max_rounds=40,
)  # fmt: skip
MARKER = "MARS_COMPILE_TIME_CHILD"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="benchmarks/compile_time.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--configs", default="tiny", help=f"comma-separated, of: {', '.join(CONFIGS)}")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--xla-flags", choices=("tests", "default"), default="tests")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "compile_time.json"))
    return p


def check_args(args: argparse.Namespace) -> list[str]:
    """The configs; a one-line ``SystemExit`` at the first problem."""
    names = [c.strip() for c in args.configs.split(",") if c.strip()]
    bad = [c for c in names if c not in CONFIGS]
    if not names or bad:
        known = ", ".join(CONFIGS)
        raise SystemExit(f"compile_time.py: error: --configs takes {known}, got {args.configs!r}")
    if args.repeats < 1:
        raise SystemExit(f"compile_time.py: error: --repeats must be at least 1, got {args.repeats}")
    if Path(args.out).is_dir():
        raise SystemExit(f"compile_time.py: error: --out {args.out} is a folder")
    return names


def config_of(name: str):
    from mars_jax.learn import config as config_lib
    from mars_jax.learn import dqn

    if name == "tiny":
        return dqn.DQNConfig(**TINY)
    return config_lib.build(config_lib.load_yaml(ROOT / "configs" / "default.yaml"))


def time_one(name: str, repeats: int) -> dict:
    """Median seconds to trace + lower and to compile ``make_train(config)`` (fresh each time)."""
    import jax

    from mars_jax.learn import dqn

    cfg = config_of(name)
    traced, compiled = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        lowered = jax.jit(dqn.make_train(cfg)).trace(jax.random.key(0)).lower()
        mid = time.perf_counter()
        lowered.compile()
        traced.append(mid - start)
        compiled.append(time.perf_counter() - mid)
    return dict(
        config=name,
        size=cfg.size,
        num_envs=cfg.num_envs,
        trace_lower_s=statistics.median(traced),
        compile_s=statistics.median(compiled),
        stablehlo_lines=len(lowered.as_text().splitlines()),
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        names = check_args(args)
    except SystemExit as e:
        print(e, file=sys.stderr)
        return 2
    flags = TEST_FLAGS if args.xla_flags == "tests" else ""
    if os.environ.get(MARKER) != "1" and os.environ.get("XLA_FLAGS", "") != flags:
        env = {**os.environ, "XLA_FLAGS": flags, MARKER: "1"}
        return subprocess.run([sys.executable, __file__, *(argv or sys.argv[1:])], env=env).returncode
    import jax

    sys.path.insert(0, str(ROOT))
    from benchmarks.common import machine, markdown_table, write_json

    cached = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)  # every compile for real
    try:
        rows = [time_one(n, args.repeats) for n in names]
    finally:
        jax.config.update("jax_enable_compilation_cache", cached)
    payload = {"machine": machine(), "xla_flags": flags, "repeats": args.repeats, "rows": rows}
    write_json(args.out, payload)
    cols = [("config", "config"), ("size", "L"), ("num_envs", "envs"), ("trace_lower_s", "trace + lower s")]
    cols += [("compile_s", "compile s"), ("stablehlo_lines", "StableHLO lines")]
    print(markdown_table(rows, cols))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
