"""The paper's comparison (Fig. 4a-c): greedy-1, rl-1, greedy-k and MARS-k on the same mazes.

MARS-k is the planner trained in the swarm (``--swarm-checkpoint``, in the sharing option it was
trained with); MARS-k-alone is the paper's MARS, the single-agent planner (``--checkpoint``) in
k agents; coord-greedy-k the coordinated rule with the same information as MARS-k.

    python eval.py --sizes 50,100,200                     # 32 mazes per size, k = 5, the shipped model
    python eval.py --sizes 50 --episodes 128 --k-sweep 1,2,3,5,8 --render 2 --out results/l50
    python eval.py --sizes 50 --step-cost makespan --new-squares own    # another reading of Eq. 1

Every system plays the same mazes from the same start cells (agent i of every system starts on
the same cell), batched over episodes in one jitted ``lax.while_loop`` per system. Written to
``--out``: results.json and results.csv (mean and 95% interval of every metric), claims.md (our
ratios beside the paper's), fig4a_reward.png, fig4b_time.png, fig4c_agents.png and, with
``--render N``, a PNG and a GIF of the first N mazes per system and size. results.json is
rewritten after every system, so an interrupted run (Ctrl-C) keeps every system that finished.
``--new-squares`` / ``--step-cost`` / ``--comm-range`` / ``--stop`` choose other readings of the
paper's swarm rules (docs/rules.md has the defaults; claims.md names the run's).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import difflib
import json
import os
import shutil
import sys
import time
from pathlib import Path

from mars_jax.envs.rule_variants import DEFAULT_READINGS, READING_HELP, READINGS, SHARING, SHARING_HELP
from mars_jax.infra import cli, distributed
from mars_jax.infra.cli import EXIT_INTERRUPTED, Parser, UsageError, fail

# The paper's claims (the paper's evaluation, docs/rules.md): (label, numerator, denominator, metric, claim).
CLAIMS = [
    ("MARS-k / greedy-1 reward", "MARS-k", "greedy-1", "reward", 1.25),
    ("MARS-k / rl-1 reward", "MARS-k", "rl-1", "reward", 1.45),
    ("MARS-k / greedy-k reward", "MARS-k", "greedy-k", "reward", 0.9),
    ("MARS-k / greedy-k time (compute)", "MARS-k", "greedy-k", "time_per_maze_s", 0.5),
    ("MARS-k / greedy-k time (makespan)", "MARS-k", "greedy-k", "makespan", 0.5),
    ("MARS-k / greedy-1 time (compute)", "MARS-k", "greedy-1", "time_per_maze_s", 0.15),
    ("MARS-k / greedy-1 time (makespan)", "MARS-k", "greedy-1", "makespan", 0.15),
    ("rl-1 / greedy-1 reward", "rl-1", "greedy-1", "reward", 1.25 / 1.45),
]
AGREE = 0.15  # a ratio within 15% of the paper's is reported as agreeing


def _add_rule_flags(p: Parser) -> None:
    """The readings of the swarm rules and the coordinated systems' options."""
    readings = p.add_argument_group(
        "readings of the swarm's rules (docs/rules.md has the defaults; docs/evaluation.md, "
        "'Readings of the swarm figures')"
    )
    for name, help_text in READING_HELP.items():  # readings.py: what each reading means
        kind = {"type": float} if name == "comm_range" else {"choices": READINGS[name]}
        flag = "--" + name.replace("_", "-")
        readings.add_argument(flag, default=DEFAULT_READINGS[name], help=help_text, **kind)
    coord = p.add_argument_group(
        "MARS-k and coord-greedy-k, the coordinated systems (docs/evaluation.md; the others play "
        "the default, maps)"
    )
    coord.add_argument(
        "--sharing",
        default=None,
        help=f"what teammates tell each other, one of {', '.join(SHARING)}: {SHARING_HELP} "
        "(default: the swarm model's, which MARS-k must play in)",
    )
    coord.add_argument(
        "--coord-weight", type=float, default=1.0, help="its repulsion's weight (steps per cell)"
    )
    coord.add_argument("--coord-radius", type=float, default=10.0, help="its repulsion's radius (cells)")


def _add_world_flags(p: Parser) -> None:
    """--worlds, --maps and --systems: where the systems play, and which."""
    p.add_argument(
        "--worlds",
        default=None,
        help="world families, comma-separated: maze (the paper's), rooms (floor plans), caves, bank "
        "(the --maps); several write a folder each and worlds.md (default: maze, or bank with --maps)",
    )
    p.add_argument(
        "--maps",
        default=None,
        metavar="PATH",
        help="your own maps for world bank: a map_server YAML (with its PGM/PNG), a PGM, PNG or .npy "
        "occupancy grid, a folder of them, or several joined by commas; resampled to each size",
    )
    p.add_argument(
        "--systems",
        default=None,
        help="play only these systems, comma-separated, by name or label (greedy-k or greedy-5; "
        "greedy-1, the base of every ratio, always plays); default: all",
    )


def build_parser() -> Parser:
    p = Parser(prog="eval.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="50,100,200", help="maze sides, comma-separated (>= 15)")
    _add_world_flags(p)
    p.add_argument("--episodes", type=int, default=32, help="mazes per size (every system sees the same)")
    p.add_argument("--agents", type=int, default=5, help="k of greedy-k and MARS-k")
    p.add_argument("--k-sweep", default="1,2,3,5,8", help="k values of MARS-k for Fig. 4c ('' for none)")
    p.add_argument(
        "--checkpoint", default="checkpoints/default", help="the single-agent model (rl-1, MARS-k-alone)"
    )
    p.add_argument(
        "--swarm-checkpoint", default="checkpoints/swarm", help="the model trained in the swarm (MARS-k)"
    )
    p.add_argument("--coverage", type=float, default=0.8, help="fraction of FREE cells that ends a maze")
    _add_rule_flags(p)
    p.add_argument("--max-rounds", type=int, default=None, help="round limit per maze (default 40 * size)")
    p.add_argument("--seed", type=int, default=0, help="mazes and starts (per size: fold_in(seed, size))")
    p.add_argument(
        "--time-repeats",
        type=int,
        default=1,
        metavar="N",
        help="time each system's rollout N times and report the median compute (the same rounds each time)",
    )
    p.add_argument("--out", default="results/eval", help="output directory (must be new or empty)")
    p.add_argument("--overwrite", action="store_true", help="replace what --out holds")
    p.add_argument(
        "--render", type=int, default=0, metavar="N", help="PNG + GIF of N mazes per system and size"
    )
    p.add_argument(
        "--no-baselines",
        action="store_true",
        help="skip the single-agent policy baselines (own-cluster-1, random-1, untrained-1)",
    )
    p.add_argument(
        "--oracle",
        nargs="?",
        const="full",
        metavar="H",
        help="add oracle-1, the privileged teacher (sees the maze): at each decision every cluster "
        "followed by greedy-1 for H rounds ('full': to the end; costs about 25 x H greedy rounds a "
        "decision), the best kept; not rendered",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar (one line per system)")
    p.add_argument(
        "--devices",
        type=int,
        help="devices to spread the episodes over (default: all JAX sees; --distributed: this process's)",
    )
    distributed.add_arguments(p, "each plays its share of the mazes, process 0 writes")
    return p


def check_args(args: argparse.Namespace) -> dict:
    """Validated settings; ``UsageError`` names the first bad one."""
    from mars_jax.world import maze

    sizes = cli.int_list(args.sizes, "--sizes", maze.MIN_SIZE)
    worlds = check_worlds(args, sizes)
    sweep = cli.int_list(args.k_sweep, "--k-sweep", 1) if args.k_sweep.strip() else []
    if args.episodes < 2:
        raise UsageError(f"--episodes must be at least 2 (for an interval), got {args.episodes}")
    if args.agents < 1:
        raise UsageError(f"--agents must be at least 1, got {args.agents}")
    if not 0.0 < args.coverage <= 1.0:
        raise UsageError(f"--coverage must be in (0, 1], got {args.coverage}")
    if not args.comm_range >= 0.0:  # also rejects nan
        raise UsageError(f"--comm-range must be at least 0 (or inf), got {args.comm_range}")
    if args.sharing is not None and args.sharing not in SHARING:
        close = difflib.get_close_matches(args.sharing, SHARING, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise UsageError(f"--sharing must be one of {', '.join(SHARING)}, got {args.sharing!r}{hint}")
    if not (0.0 <= args.coord_weight < float("inf") and 0.0 <= args.coord_radius < float("inf")):
        got = f"{args.coord_weight}, {args.coord_radius}"
        raise UsageError(f"--coord-weight and --coord-radius must be finite and at least 0, got {got}")
    if args.time_repeats < 1:
        raise UsageError(f"--time-repeats must be at least 1, got {args.time_repeats}")
    if args.max_rounds is not None and args.max_rounds < 1:
        raise UsageError(f"--max-rounds must be at least 1, got {args.max_rounds}")
    if not 0 <= args.render <= args.episodes:
        raise UsageError(f"--render must be between 0 and --episodes ({args.episodes}), got {args.render}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} is a file")
    if out.exists() and any(out.iterdir()) and not args.overwrite:
        raise UsageError(f"output directory {out} exists and is not empty; pass --overwrite to replace it")
    import jax

    available = len(jax.local_devices())
    devices = available if args.devices is None else args.devices
    if not 1 <= devices <= available:
        raise UsageError(f"--devices must be between 1 and {available} (the devices JAX sees), got {devices}")
    processes = jax.process_count()
    if args.episodes % (devices * processes):
        where = f"devices ({devices})"
        if processes > 1:
            where = f"devices ({devices}) times processes ({processes})"
        raise UsageError(f"--episodes ({args.episodes}) must be divisible by the number of {where}")
    oracle = oracle_horizon(args.oracle)
    return {
        "systems": check_systems(args, sweep, oracle),
        "sizes": sizes,
        "worlds": worlds,
        "sweep": sweep,
        "out": out,
        "devices": devices,
        "oracle": oracle,
    }


def check_systems(args: argparse.Namespace, sweep: list[int], oracle: int | None) -> set[str] | None:
    """The names of ``--systems`` (with greedy-1), None for all; unknown ones are a ``UsageError``."""
    if args.systems is None:
        return None
    from mars_jax.evaluate.evaluation import systems

    known = systems(args.agents, not args.no_baselines, tuple(sweep), oracle)
    by_word = {s.name: s.name for s in known} | {s.label: s.name for s in known}
    chosen = {"greedy-1"}
    for word in (w.strip() for w in args.systems.split(",")):
        if word and word not in by_word:
            close = difflib.get_close_matches(word, by_word, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise UsageError(f"--systems: no system {word!r} in this run{hint}; one of {', '.join(by_word)}")
        if word:
            chosen.add(by_word[word])
    return chosen


def check_worlds(args: argparse.Namespace, sizes: list[int]) -> list[str]:
    """``--worlds`` as a list (checked), with ``--maps`` read at every size (a bad map file is a
    ``UsageError`` naming it)."""
    from mars_jax.world import bank, worlds

    text = args.worlds if args.worlds is not None else ("bank" if args.maps else "maze")
    names = [w.strip() for w in text.split(",") if w.strip()]
    if not names:
        raise UsageError(f"--worlds names no world: {text!r} (one or more of {', '.join(worlds.WORLDS)})")
    for name in names:
        if name not in worlds.WORLDS:
            close = difflib.get_close_matches(name, worlds.WORLDS, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise UsageError(f"--worlds: unknown world {name!r}{hint}; one of {', '.join(worlds.WORLDS)}")
    if len(set(names)) < len(names):
        raise UsageError(f"--worlds names a world twice: {text!r}")
    if ("bank" in names) != bool(args.maps):
        if args.maps:
            raise UsageError("--maps are explored in world bank: add bank to --worlds")
        raise UsageError("--worlds bank explores your own maps: pass them with --maps")
    if args.maps:
        try:
            for size in sizes:
                bank.cached_bank(args.maps, size)
        except bank.MapError as e:
            raise UsageError(f"--maps: {e}") from None
    return names


def oracle_horizon(text: str | None) -> int | None:
    """``--oracle``'s look-ahead in rounds (``oracle.FULL`` for 'full'), None without the flag."""
    if text is None:
        return None
    if text == "full":
        from mars_jax.evaluate import oracle

        return oracle.FULL
    try:
        horizon = int(text)
    except ValueError:
        horizon = -1
    if horizon < 0:
        raise UsageError(f"--oracle takes a number of rounds (0 or more) or 'full', got {text!r}")
    return horizon


def load_checkpoint(path: str, flag: str = "--checkpoint"):
    from mars_jax.learn import checkpoint

    try:
        return checkpoint.load_model(path)
    except checkpoint.CheckpointError as e:
        raise UsageError(f"{flag}: {e}") from None


def load_swarm_checkpoint(args: argparse.Namespace):
    """The swarm model (config, params, meta) of ``--swarm-checkpoint``, checked to be one that
    can play in ``--sharing``; the sharing the coordinated systems play (the model's by default)."""
    from mars_jax.evaluate import evaluation

    cfg, params, meta = load_checkpoint(args.swarm_checkpoint, "--swarm-checkpoint")
    try:
        evaluation.check_swarm_model(cfg, args.sharing)
    except ValueError as e:
        raise UsageError(f"--swarm-checkpoint {args.swarm_checkpoint}: {e}") from None
    return cfg, params, meta


def plan(
    sizes: list[int],
    k: int,
    sweep: list[int],
    baselines: bool = True,
    oracle: int | None = None,
    coord: object = None,
    only: set[str] | None = None,
) -> list[tuple[int, object]]:
    """(size, ``evaluation.System``) in the order they run: at each size the four systems, the
    single-agent policy baselines (unless ``baselines`` is False), ``oracle-1`` (with a
    look-ahead of ``oracle`` rounds; not when None), then the extra k of the sweep
    (``evaluation.systems``); with ``only``, the systems of those names."""
    from mars_jax.evaluate.evaluation import systems

    chosen = [s for s in systems(k, baselines, tuple(sweep), oracle, coord) if only is None or s.name in only]
    return [(size, system) for size in sizes for system in chosen]


@dataclasses.dataclass
class EvalRun:
    """What every system of a run shares: the arguments, the model, the results so far."""

    args: argparse.Namespace
    out: Path
    cfg: object  # the single-agent model's dqn.DQNConfig
    net_params: object
    payload: dict
    mesh: object = None  # a device mesh, or None: one device
    swarm: tuple = ()  # the swarm model's (dqn.DQNConfig, params)

    def model(self, system) -> tuple:
        """(config, params) of the model that builds ``system`` (``evaluation.System.model``)."""
        return self.swarm if system.model == "swarm" else (self.cfg, self.net_params)


def json_number(value):
    """``value``, with an infinite float as the string "inf" (strict JSON has no infinity)."""
    return "inf" if isinstance(value, float) and value == float("inf") else value


def readings_line(readings: dict) -> str:
    """One line naming the swarm rules' readings of a run, and whether they are the defaults."""
    spec = DEFAULT_READINGS
    text = (
        f"new squares: {readings['new_squares']}, steps: {readings['step_cost']}, "
        f"communication range: {readings['comm_range']}, stop: {readings['stop']}"
    )
    return f"Readings: {text} ({'the defaults' if readings == spec else 'not the defaults'})"


def write_results(out: Path, payload: dict) -> None:
    """results.json (atomically: a temporary file, then a rename) and results.csv."""
    tmp = out / "results.json.tmp"
    tmp.write_text(json.dumps(payload, indent=2) + "\n")
    tmp.replace(out / "results.json")
    with (out / "results.csv.tmp").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["size", "system", "agents", "metric", "mean", "ci95"])
        for size, systems in payload["results"].items():
            for name, res in systems.items():
                for metric, s in res["metrics"].items():
                    w.writerow([size, name, res["agents"], metric, f"{s['mean']:.6g}", f"{s['ci95']:.6g}"])
    (out / "results.csv.tmp").replace(out / "results.csv")


def claims_table(payload: dict, k: int) -> str:
    """Markdown: our ratios beside the paper's claims, per size, and the two qualitative claims."""
    from mars_jax.evaluate.evaluation import ratio

    sizes = list(payload["results"])
    lines = [
        readings_line(payload.get("readings", DEFAULT_READINGS)),
        "",
        f"| ratio (k = {k}) | paper | " + " | ".join(f"L={s}" for s in sizes) + " | agrees (within 15%) |",
        "|---|---|" + "---|" * len(sizes) + "---|",
    ]
    for label, num, den, metric, claim in CLAIMS:
        values = [ratio(payload["results"][s], num, den, metric) for s in sizes]
        cells = ["-" if v is None else f"{v:.2f}" for v in values]
        known = [v for v in values if v is not None]
        agree = sum(abs(v / claim - 1) <= AGREE for v in known)
        lines.append(
            f"| {label.replace('-k', f'-{k}')} | {claim:.2f} | "
            + " | ".join(cells)
            + f" | {agree} of {len(known)} |"
        )
    rl = [ratio(payload["results"][s], "rl-1", "greedy-1", "reward") for s in sizes]
    rl = [v for v in rl if v is not None]
    lines.append("")
    if len(rl) > 1:
        worse = all(b < a for a, b in zip(rl, rl[1:], strict=False))
        lines.append(
            f"- rl-1 gets worse (against greedy-1) as mazes grow: {'holds' if worse else 'does not hold'} "
            f"({' -> '.join(f'{v:.2f}' for v in rl)})"
        )
    for size, by_k in payload.get("k_sweep", {}).items():
        ks = sorted(int(j) for j in by_k)
        if len(ks) > 1:
            rewards = [by_k[str(j)]["metrics"]["reward"]["mean"] for j in ks]
            more = all(b > a for a, b in zip(rewards, rewards[1:], strict=False))
            lines.append(
                f"- L={size}: more agents, more MARS reward: {'holds' if more else 'does not hold'} "
                f"(k = {', '.join(map(str, ks))}: {', '.join(f'{r:.0f}' for r in rewards)})"
            )
    return "\n".join(lines)


def render_system(
    folder: Path, stem: str, env, policy, key, params, args, rounds, max_frames: int = 120
) -> None:
    """PNG (final state) and GIF (the whole episode, at most ``max_frames`` frames) of the first
    ``--render`` mazes of a system: the same mazes as its evaluation."""
    import jax
    import numpy as np

    from mars_jax.envs import rollout
    from mars_jax.evaluate import render

    n = args.render
    states = jax.tree_util.tree_map(lambda x: x[:n], rollout.new_mazes(env, key, args.episodes, params))
    rounds = np.asarray(rounds[:n])
    frames = int(min(max_frames, max(rounds.max(), 1)))
    rec = render.record_episodes(env, states, params, policy, np.maximum(-(-rounds // frames), 1), frames)
    folder.mkdir(exist_ok=True)
    for e in range(n):
        one = [np.asarray(x[e]) for x in (rec.swarm_map, rec.pos, rec.trails, rec.round, rec.done)]
        render.write_gif(np.asarray(states.truth[e]), *one, folder / f"{stem}_{e}.gif", title=stem)
        render.state_png(jax.tree_util.tree_map(lambda x, e=e: x[e], rec.final), folder / f"{stem}_{e}.png")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    cluster = None
    try:
        args = build_parser().parse_args(argv)
        cluster, supervised = distributed.start("eval.py", str(Path(__file__).resolve()), argv, args)
        if supervised is not None:
            return supervised
        checked = check_args(args)
        cfg, net_params, meta = load_checkpoint(args.checkpoint)
        if cfg.swarm:
            raise UsageError(
                f"--checkpoint {args.checkpoint} holds a swarm model ({cfg.num_agents} agents); "
                "it is the single-agent model's flag (pass a swarm model as --swarm-checkpoint)"
            )
        swarm_cfg, swarm_params, swarm_meta = load_swarm_checkpoint(args)
    except UsageError as e:
        return distributed.finish(fail("eval.py", e), cluster)
    args.sharing = args.sharing or swarm_cfg.sharing
    try:
        code = evaluate_worlds(args, checked, cfg, net_params, meta, (swarm_cfg, swarm_params, swarm_meta))
    except Exception as e:
        if cluster is None or not distributed.is_peer_failure(e):
            raise
        code = distributed.peer_lost("eval.py", cluster, distributed.first_line(e))
    return distributed.finish(code, cluster)


def evaluate_worlds(
    args: argparse.Namespace, checked: dict, cfg, net_params, meta: dict, swarm: tuple
) -> int:
    """``evaluate`` in each world of ``--worlds``: in ``--out`` itself for one world, else in a
    folder per world under it and worlds.md, their tables side by side."""
    names = checked["worlds"]
    out: Path = checked["out"]
    if len(names) == 1:
        world = names[0]
        swarm = (swarm[0].in_world(world, args.maps), *swarm[1:])
        return evaluate(args, checked, cfg.in_world(world, args.maps), net_params, meta, swarm)
    distributed.barrier("arguments checked")  # every process checked --out before it is cleared
    if distributed.is_primary() and out.exists() and args.overwrite:
        shutil.rmtree(out)
    tables = []
    for world in names:
        world_swarm = (swarm[0].in_world(world, args.maps), *swarm[1:])
        world_checked = dict(checked, out=out / world)
        code = evaluate(args, world_checked, cfg.in_world(world, args.maps), net_params, meta, world_swarm)
        if code:
            return code
        if distributed.is_primary():
            from mars_jax.evaluate import plots

            payload = json.loads((out / world / "results.json").read_text())
            tables.append(f"## {world}\n\n{plots.terminal_table(payload)}\n")
    if distributed.is_primary():
        head = f"# eval.py in {len(names)} worlds\n\nEach world's folder holds its results and figures.\n"
        (out / "worlds.md").write_text("\n".join([head, *tables]))
        print(f"wrote {out / 'worlds.md'}")
    return 0


def evaluate(
    args: argparse.Namespace, checked: dict, cfg, net_params, meta: dict, swarm: tuple | None = None
) -> int:
    """Run every (size, system) of the plan, writing results after each; then the figures.
    ``swarm``: the swarm model's (config, params, meta) (None: MARS-k plays the single-agent
    model too)."""
    from tqdm import tqdm

    out: Path = checked["out"]
    primary = distributed.is_primary()  # process 0 of a --distributed run writes; the rest play
    distributed.barrier("arguments checked")  # every process checked --out before it is written
    if primary:
        if out.exists() and args.overwrite:
            shutil.rmtree(out)
        out.mkdir(parents=True, exist_ok=True)
    swarm = swarm or (cfg, net_params, meta)
    args.sharing = args.sharing or (swarm[0].sharing if swarm[0].swarm else "intents")
    run = EvalRun(args, out, cfg, net_params, run_header(args, meta, swarm[2], cfg.world), swarm=swarm[:2])
    if checked["devices"] > 1:
        from mars_jax.infra import sharding

        run.mesh = sharding.make_mesh(checked["devices"], local=True)
    from mars_jax.evaluate.evaluation import Coordination

    coord = Coordination(args.sharing, args.coord_weight, args.coord_radius)
    tasks = plan(
        checked["sizes"],
        args.agents,
        checked["sweep"],
        not args.no_baselines,
        checked["oracle"],
        coord,
        checked["systems"],
    )
    bar = tqdm(tasks, unit="system", dynamic_ncols=True, disable=args.no_progress or not primary)
    start = time.perf_counter()
    payload = run.payload
    try:
        for size, system in bar:
            bar.set_description(f"L={size} {system.label}")
            run_system(run, size, system)
    except KeyboardInterrupt:
        bar.close()
        done = sum(len(v) for v in payload["results"].values())
        print(
            f"eval.py: interrupted; {out / 'results.json'} keeps the {done} systems that finished",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    bar.close()
    payload["wall_s"] = time.perf_counter() - start
    if primary:
        finish(payload, out, args.agents)
    return 0


def run_header(
    args: argparse.Namespace, meta: dict, swarm_meta: dict | None = None, world: str = "maze"
) -> dict:
    """The results payload before any system ran: the run's arguments, models, machine, readings."""
    import jax

    from mars_jax.infra import machine

    dev = jax.devices()[0]
    return {
        "args": {name: json_number(v) for name, v in vars(args).items()},
        "model": {"path": args.checkpoint, "trained": meta},
        "swarm_model": {"path": getattr(args, "swarm_checkpoint", None), "trained": swarm_meta},
        "device": f"{dev.platform} ({dev.device_kind}), {len(jax.devices())} device(s)"
        + (f" in {jax.process_count()} processes" if jax.process_count() > 1 else ""),
        "machine": f"{machine.cpu_name()}, {os.cpu_count()} cores",
        "jax": jax.__version__,
        "date": time.strftime("%Y-%m-%d %H:%M %Z"),
        "world": world,
        "readings": {**readings_of(args), "comm_range": json_number(args.comm_range)},
        "results": {},
        "k_sweep": {},
        "complete": False,
    }


def readings_of(args: argparse.Namespace) -> dict[str, str]:
    """The run's readings of the swarm rules that are ``EnvConfig`` fields."""
    return {"new_squares": args.new_squares, "step_cost": args.step_cost, "stop": args.stop}


def run_system(run: EvalRun, size: int, system) -> None:
    """Play one system (an ``evaluation.System``) at one size on the run's mazes, add it to the
    results and write them."""
    import jax
    import numpy as np

    from mars_jax.evaluate import evaluation

    args = run.args
    params = evaluation.eval_params(
        run.cfg,
        size,
        coverage=args.coverage,
        max_rounds=args.max_rounds or 40 * size,
        comm_range=args.comm_range,
    )
    key = jax.random.fold_in(jax.random.key(args.seed), size)
    env, policy = system.build(*run.model(system), size, readings_of(args), params)
    part = (jax.process_index(), jax.process_count()) if jax.process_count() > 1 else None
    metrics, seconds = evaluation.timed_rollout(
        env, policy, key, args.episodes, params, run.mesh, args.time_repeats, part
    )
    summary = {m: evaluation.summarise(metrics[m]) for m in evaluation.METRICS}
    summary |= evaluation.coverage_summary(metrics["coverage_makespan"], args.coverage)
    summary["time_per_maze_s"] = {"mean": seconds / args.episodes, "ci95": 0.0}
    results = run.payload["results"].setdefault(str(size), {})
    base = results["greedy-1"]["metrics"] if "greedy-1" in results else summary  # greedy-1 runs first
    summary["time_vs_greedy_1"] = {
        "mean": seconds / args.episodes / base["time_per_maze_s"]["mean"],
        "ci95": 0.0,
    }
    entry = {
        "agents": system.agents,
        "metrics": summary,
        "terminated": float(np.mean(metrics["terminated"])),
        "wall_s": seconds,
        "coverage_curve": evaluation.coverage_curve(metrics["coverage_makespan"]),
    }
    if system.table:
        results[system.name] = entry
    if system.mars:  # a point of Fig. 4c (rl-1 is MARS with one agent)
        run.payload["k_sweep"].setdefault(str(size), {})[str(system.agents)] = entry
    if not distributed.is_primary():
        return
    write_results(run.out, run.payload)
    label = f"L={size} {system.label}"
    report_system(label, summary, entry, seconds, params.max_rounds, args.no_progress)
    if args.render and system.table and system.render:
        stem = f"L{size}_{system.label}"
        render_system(run.out / "render", stem, env, policy, key, params, args, metrics["rounds"])


def report_system(
    label: str, summary: dict, entry: dict, seconds: float, max_rounds: int, lines: bool
) -> None:
    """A line per system with --no-progress; a warning when mazes hit the round limit."""
    from tqdm import tqdm

    if lines:
        print(f"{label}: reward {summary['reward']['mean']:.1f}, {seconds:.1f} s", flush=True)
    if entry["terminated"] < 1.0:
        tqdm.write(
            f"warning: {label}: {entry['terminated']:.0%} of mazes reached the coverage "
            f"in {max_rounds} rounds"
        )


def finish(payload: dict, out: Path, k: int) -> None:
    """The complete results, claims.md, the figures and the terminal summary."""
    from mars_jax.evaluate import plots

    payload["complete"] = True
    write_results(out, payload)
    claims = claims_table(payload, k)
    (out / "claims.md").write_text(claims + "\n")
    plots.fig4a_reward(payload, out / "fig4a_reward.png")
    plots.fig4b_time(payload, out / "fig4b_time.png")
    plots.coverage_vs_makespan(payload, out / "coverage_makespan.png")
    if any(len(v) > 1 for v in payload["k_sweep"].values()):
        plots.fig4c_agents(payload, out / "fig4c_agents.png")
    print(plots.terminal_table(payload))
    print()
    print(claims)
    print(f"\nwrote {out} in {payload['wall_s']:.0f} s")


if __name__ == "__main__":
    sys.exit(main())
