"""What a trained wavefront model learnt, read on held-out states: its gate and frontier score per
kind of cell, and where it disagrees with greedy.

    python experiments/wavefront_inspect.py checkpoints/map runs/map-v3/s1/model
    python experiments/wavefront_inspect.py checkpoints/map --states 2048 --out /tmp/inspect.json

A stuck seed of the map-only learner (``configs/map.yaml`` before its gate prior) had a gate
that did not tell walls from free cells, so its path lengths ran through walls; this is the
script that showed it. States are ``map_probe.py``'s (walks of fresh 50x50 mazes with greedy's
cluster and 20% random frontier clusters, dead ends left out), the same for every model: the
models' agreement with greedy's cluster; among the states where greedy leaves the agent's own
cluster, the same agreement; the mean gate (the network's passability, 0 to 1) on UNKNOWN,
FREE and WALL cells; the mean frontier score on frontier cells, other FREE cells and the rest.
JSON to ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import machine, markdown_table, write_json  # noqa: E402
from experiments import map_probe  # noqa: E402
from mars_jax.learn import checkpoint, networks  # noqa: E402
from mars_jax.world import maps  # noqa: E402

OWN = 12  # the agent's own cluster


def readings(model: str, codes: np.ndarray, greedy: np.ndarray, mask: np.ndarray, batch: int = 512) -> dict:
    """One model's numbers on states ``codes`` int8[N, 45, 45] (greedy's cluster, the mask)."""
    cfg, params, _ = checkpoint.load_model(model)
    if cfg.q_network != "wavefront":
        raise ValueError(f"{model} is a {cfg.q_network} network, not a wavefront one")
    net = networks.from_config(cfg)

    @jax.jit
    def parts(x):
        q, inter = net.apply(params, x, capture_intermediates=True)
        inter = inter["intermediates"]
        gate_logit = inter["gate"]["__call__"][0][..., 0]
        front = inter["frontier"]["__call__"][0][..., 0]
        if cfg.wavefront_code_skip:  # the code path's share of each logit
            gate_logit = gate_logit + inter["gate_code"]["__call__"][0][..., 0]
            front = front + inter["frontier_code"]["__call__"][0][..., 0]
        return q, jax.nn.sigmoid(gate_logit), front

    q, gate, front = (
        np.concatenate(x) for x in zip(*(parts(codes[i : i + batch]) for i in range(0, len(codes), batch)))
    )
    pick = np.where(mask, q, -np.inf).argmax(-1)
    frontier = np.asarray(jax.vmap(maps.frontier)(jnp.asarray(codes)))
    away = greedy != OWN
    cells = {"unknown": codes == maps.UNKNOWN, "free": codes == maps.FREE, "wall": codes == maps.WALL}
    other_free = (codes == maps.FREE) & ~frontier
    return {
        "model": model,
        "agreement": float(np.mean(pick == greedy)),
        "agreement_greedy_leaves": float(np.mean(pick[away] == greedy[away])),
        **{f"gate_{k}": float(gate[v].mean()) for k, v in cells.items()},
        "frontier_score_frontier": float(front[frontier].mean()),
        "frontier_score_other_free": float(front[other_free].mean()),
        "frontier_score_not_free": float(front[codes != maps.FREE].mean()),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="experiments/wavefront_inspect.py", description=__doc__.split("\n\n")[0])
    p.add_argument("models", nargs="+", help="model directories (model.json + params)")
    p.add_argument("--states", type=int, default=8192, help="held-out states (before dead ends are left out)")
    p.add_argument("--seed", type=int, default=202)
    p.add_argument("--out", default="experiments/results/wavefront_inspect.json")
    args = p.parse_args(argv)
    missing = [m for m in args.models if not (Path(m) / "model.json").is_file()]
    if missing or args.states < 1:
        what = f"no model at {missing[0]}" if missing else f"--states must be positive, got {args.states}"
        print(f"wavefront_inspect.py: error: {what}", file=sys.stderr)
        return 2
    data = map_probe.collector(50, args.states)(jax.random.key(args.seed))
    codes, greedy, mask = map_probe.take(data, np.asarray(data[3]))
    try:
        rows = [readings(m, codes, greedy, mask) for m in args.models]
    except ValueError as e:
        print(f"wavefront_inspect.py: error: {e}", file=sys.stderr)
        return 2
    write_json(
        args.out,
        {"benchmark": "wavefront_inspect", "machine": machine(), "states": len(greedy), "rows": rows},
    )
    print(markdown_table(rows, [(k, k) for k in rows[0]]))
    print(f"\n{len(greedy)} states; wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
