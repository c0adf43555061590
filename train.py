"""Train the MARS local planner (Double DQN) against thousands of batched mazes.

    python train.py --num-envs 512                       # configs/default.yaml, about 25 min on 2 CPU cores
    python train.py --config configs/paper.yaml          # the paper's Table I at 200x200 (GPU scale)
    python train.py --size 100 learning_rate=1e-4 features=[32,32]   # any config key as key=value
    python train.py --run-dir runs/default --resume      # continue an interrupted run

A run directory holds config.yaml, metrics.csv / metrics.jsonl, TensorBoard events (tb/),
checkpoints/ (orbax, the whole run state), model/ (the exported network), learning_curve.png
and eval.json. Ctrl-C saves a checkpoint and exits; --resume continues from the latest one.
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import sys
import time
from pathlib import Path

from mars_jax.infra import distributed
from mars_jax.infra.cli import EXIT_DIVERGED, EXIT_INTERRUPTED, Parser, UsageError, fail


def build_parser() -> Parser:
    p = Parser(prog="train.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--config", default="configs/default.yaml", help="YAML file of config keys")
    p.add_argument("--num-envs", type=int, help="mazes stepped in parallel (config key num_envs)")
    p.add_argument("--size", type=int, help="maze side L (config key size)")
    p.add_argument("--total-steps", type=float, help="env transitions in all (config key total_steps)")
    p.add_argument("--seed", type=int, help="PRNG seed (config key seed)")
    p.add_argument("--run-dir", help="where the run is written (default runs/<config>-L<size>-s<seed>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --run-dir")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run directory")
    p.add_argument("--eval-episodes", type=int, default=32, help="mazes for the final report (0: none)")
    p.add_argument("--no-progress", action="store_true", help="log lines instead of a progress bar")
    p.add_argument("--devices", type=int, help="devices to spread the envs over (default: all JAX sees)")
    distributed.add_arguments(p, "each steps its share of the envs")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="override any config key")
    return p


def resolve_config(args):
    """(DQNConfig, run_dir): the YAML file, then flags, then key=value overrides."""
    from mars_jax.learn import config as config_lib

    values = config_lib.load_yaml(args.config)
    flags = {"num_envs": args.num_envs, "size": args.size, "total_steps": args.total_steps, "seed": args.seed}
    values.update(config_lib.check_keys({k: v for k, v in flags.items() if v is not None}, "the flags"))
    values.update(config_lib.parse_overrides(args.overrides))
    cfg = config_lib.build(values)
    if cfg.world == "bank":  # the user's maps: a bad file is a one-line error before anything runs
        from mars_jax.world import bank

        try:
            bank.cached_bank(cfg.maps, cfg.size)
        except bank.MapError as e:
            raise UsageError(f"maps: {e}") from None
    run_dir = Path(args.run_dir or f"runs/{Path(args.config).stem}-L{cfg.size}-s{cfg.seed}")
    return cfg, run_dir


def check_run_dir(cfg, run_dir: Path, args):
    """Decide whether to start, resume or refuse; returns the config the run will use."""
    from mars_jax.learn import config as config_lib

    saved = run_dir / "config.yaml"
    if args.resume:
        if not saved.is_file():
            raise UsageError(f"--resume: no run to continue in {run_dir} (no config.yaml)")
        old = config_lib.build(config_lib.load_yaml(saved))
        changed = [k for k, v in cfg.to_dict().items() if v != old.to_dict()[k] and k != "total_steps"]
        explicit = set(config_lib.parse_overrides(args.overrides)) | {
            k
            for k, v in {"num_envs": args.num_envs, "size": args.size, "seed": args.seed}.items()
            if v is not None
        }
        clash = [k for k in changed if k in explicit]
        if clash:
            raise UsageError(f"--resume: {clash[0]} differs from the saved run's config ({saved})")
        # The saved run's settings win; only total_steps may be extended.
        total = cfg.total_steps if args.total_steps is not None else old.total_steps
        return config_lib.build({**old.to_dict(), "total_steps": total})
    if run_dir.exists() and any(run_dir.iterdir()) and not args.overwrite:
        raise UsageError(f"run directory {run_dir} exists; pass --resume to continue it or --overwrite")
    return cfg


class MetricsLog:
    """Appends one row per logged chunk to metrics.csv, metrics.jsonl and TensorBoard."""

    COLUMNS = [
        "iteration", "env_steps", "grad_steps", "wall_s", "env_steps_per_s", "epsilon", "reward",
        "infeasible", "idle", "dead_end", "agree", "loss", "q", "demo_loss", "mazes", "maze_return",
        "maze_coverage", "maze_decisions", "val_ratio", "val_infeasible", "maze_steps", "maze_makespan",
    ]  # fmt: skip

    def __init__(self, run_dir: Path, resume_from: int | None):
        self.csv = run_dir / "metrics.csv"
        self.jsonl = run_dir / "metrics.jsonl"
        if resume_from is not None:  # drop rows written after the checkpoint we resume from
            for path in (self.csv, self.jsonl):
                if path.is_file():
                    lines = path.read_text().splitlines()
                    keep = [ln for ln in lines if not _row_after(ln, resume_from, path.suffix)]
                    path.write_text("".join(ln + "\n" for ln in keep))
        if not self.csv.is_file():
            self.csv.write_text(",".join(self.COLUMNS) + "\n")
        try:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(run_dir / "tb"))
        except ImportError:
            self.tb = None

    def write(self, row: dict):
        with self.csv.open("a") as f:
            f.write(",".join(_fmt(row.get(c)) for c in self.COLUMNS) + "\n")
        with self.jsonl.open("a") as f:
            f.write(json.dumps(row) + "\n")
        if self.tb is not None:
            for k, v in row.items():
                if k not in ("iteration", "env_steps") and v is not None and v == v:
                    self.tb.add_scalar(f"train/{k}", v, row["env_steps"])
            self.tb.flush()

    def close(self):
        if self.tb is not None:
            self.tb.close()


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and v != v):
        return ""
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def _row_after(line: str, iteration: int, suffix: str) -> bool:
    try:
        it = json.loads(line)["iteration"] if suffix == ".jsonl" else int(line.split(",")[0])
    except (ValueError, KeyError, IndexError):
        return False  # the header
    return it > iteration


def summarise_chunk(m: dict, rs, wall: float, dt: float, cfg) -> dict:
    import numpy as np

    m = {k: np.asarray(v, np.float64) for k, v in m.items()}
    mazes = float(m["mazes"].sum())
    per_maze = lambda k: float(m[k].sum() / mazes) if mazes else float("nan")
    finite = lambda k: m[k][~np.isnan(m[k])]  # noqa: E731
    loss, q, demo = finite("loss"), finite("q"), finite("demo_loss")
    return {
        "iteration": int(rs.iteration),
        "env_steps": int(rs.env_steps),
        "grad_steps": int(rs.grad_steps),
        "wall_s": round(wall, 2),
        "env_steps_per_s": len(m["reward"]) * cfg.steps_per_iter / dt,
        "epsilon": float(m["epsilon"][-1]),
        "reward": float(m["reward"].mean()),
        "infeasible": float(m["infeasible"].mean()),
        "idle": float(m["idle"].mean()),
        "dead_end": float(m["dead_end"].mean()),
        "agree": float(m["agree"].mean()),
        "loss": float(loss.mean()) if loss.size else float("nan"),
        "q": float(q.mean()) if q.size else float("nan"),
        "demo_loss": float(demo.mean()) if demo.size else float("nan"),
        "mazes": int(mazes),
        "maze_return": per_maze("maze_return"),
        "maze_coverage": per_maze("maze_coverage"),
        "maze_decisions": per_maze("maze_decisions"),
        "maze_steps": per_maze("maze_steps"),
        "maze_makespan": per_maze("maze_makespan"),
    }


def check_finite(metrics: dict, first_iteration: int) -> None:
    """``FloatingPointError`` naming the first iteration of a chunk whose loss (where it learned)
    or parameters are NaN or infinite."""
    import numpy as np

    bad_loss = (metrics["learned"] > 0) & ~np.isfinite(metrics["loss"])
    bad_params = metrics["params_finite"] < 1
    for name, bad in (("the loss", bad_loss), ("the parameters", bad_params)):
        if bad.any():
            it = first_iteration + 1 + int(np.argmax(bad))
            raise FloatingPointError(f"{name} became NaN or infinite at iteration {it}; training stopped")


# The learning curve's panels: (key of metrics.jsonl, title[, a key drawn dotted beside it]).
# What a run's worlds are called in its report lines.
WORLD_NAMES = {"maze": "mazes", "rooms": "floor plans", "caves": "caves", "bank": "maps"}


CURVE_PANELS = [
    ("maze_return", "return per maze (Eq. 1, with global moves)"),
    ("infeasible", "infeasible (solid) and idle (dotted) action rate", "idle"),
    ("agree", "argmax agrees with the greedy planner"),
    ("val_ratio", "validation: rl-1 / greedy-1 reward (a swarm: vs greedy-k)"),
    ("loss", "loss (solid), margin loss (dotted)", "demo_loss"),
    ("maze_coverage", "coverage when a maze ends"),
    ("q", "mean Q of the taken actions (scaled)"),
    ("epsilon", "epsilon"),
]


def plot_learning_curve(run_dir: Path) -> Path | None:
    """learning_curve.png from metrics.jsonl: return, masks, agreement with greedy, validation, loss, Q."""
    from mars_jax.evaluate import plots

    rows = [json.loads(ln) for ln in (run_dir / "metrics.jsonl").read_text().splitlines() if ln.strip()]
    title = f"mars_jax Double DQN: {run_dir.name}"
    out = run_dir / "learning_curve.png"
    return plots.learning_curve(rows, CURVE_PANELS, out, title, ncols=4, markers=("val_ratio",))


def devices_mesh(cfg, args):
    """The device mesh the envs are spread over, or None for one device (the plain program)."""
    import jax

    from mars_jax.infra import sharding

    if args.distributed and args.devices not in (None, jax.device_count()):
        raise UsageError(
            f"--devices: a --distributed run uses every process's devices ({jax.device_count()})"
        )
    try:
        mesh = sharding.make_mesh(args.devices)
        for name in ("num_envs", "batch_size"):
            sharding.check_divisible(name, getattr(cfg, name), mesh)
    except ValueError as e:
        raise UsageError(f"--devices: {e}") from None
    return mesh if mesh.devices.size > 1 else None


def restore_or_start(cfg, run_dir: Path, args, mesh):
    """(state, resume_from, wall_before): a fresh run state, or the latest checkpoint's with
    --resume. Restores before writing anything: a bad checkpoint leaves the run directory as it
    was. ``resume_from`` is the iteration resumed from (None for a new run)."""
    import jax

    from mars_jax.learn import checkpoint, dqn

    if args.overwrite and run_dir.exists() and not args.resume and distributed.is_primary():
        import shutil

        shutil.rmtree(run_dir)
    distributed.barrier("run directory ready")  # nobody writes into it before the rmtree
    state = dqn.jitted_init(cfg, mesh)(jax.random.key(cfg.seed))
    if not args.resume:
        return state, None, 0.0
    if not checkpoint.saved_steps(run_dir / "checkpoints"):
        print(f"resuming {run_dir}: no checkpoint yet, starting from iteration 0")
        return state, 0, 0.0
    state = checkpoint.restore_run(checkpoint.manager(run_dir / "checkpoints"), state)
    resume_from = int(state.iteration)
    log = run_dir / "metrics.jsonl"
    lines = log.read_text().splitlines() if log.is_file() else []
    rows = [json.loads(ln) for ln in lines if ln.strip() and json.loads(ln)["iteration"] <= resume_from]
    print(f"resuming {run_dir} from iteration {resume_from} ({int(state.env_steps):,} env steps)")
    return state, resume_from, rows[-1]["wall_s"] if rows else 0.0


def run_meta(state, wall: float) -> dict:
    """What made a model: the command, machine, versions and the run's progress."""
    import jax

    from mars_jax.infra import machine

    return {
        "command": "python train.py " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
        "wall_s": round(wall, 1),
        "machine": f"{machine.cpu_name()}, {os.cpu_count()} cores, {jax.devices()[0].platform}",
        "jax": jax.__version__,
        "date": time.strftime("%Y-%m-%d"),
        "env_steps": int(state.env_steps),
        "grad_steps": int(state.grad_steps),
        "iteration": int(state.iteration),
    }


class ModelSelector:
    """Model selection: every ``eval_every`` iterations the parameters are validated and exported
    to model/ when they are the best so far (the highest rl-1 / greedy-1 reward among those with
    a train-mode infeasible rate below 5%; a swarm's: ``evaluation.make_swarm_validator``).
    Without ``eval_every`` the last parameters ship."""

    def __init__(self, cfg, run_dir: Path, resume: bool):
        import jax

        from mars_jax.evaluate import evaluation

        self.cfg, self.run_dir = cfg, run_dir
        self.best_file = run_dir / "best.json"
        self.best = json.loads(self.best_file.read_text()) if resume and self.best_file.is_file() else None
        self.validate = None
        if cfg.eval_every:
            key = jax.random.fold_in(jax.random.key(cfg.seed), 777)
            self.validate = evaluation.make_validator(cfg, key, cfg.eval_episodes)

    def due(self, iteration: int, chunk: int) -> bool:
        """Whether the chunk that ended at ``iteration`` crossed a validation point (or the end)."""
        every = self.cfg.eval_every
        return bool(every) and (
            iteration // every > (iteration - chunk) // every or iteration >= self.cfg.num_iterations
        )

    def __call__(self, state, row: dict) -> None:
        """Validate ``state.params``, add the figures to ``row`` and export them if best.

        In a multi-process run every process validates the same mazes on its own devices (the
        parameters fetched to the host: the same numbers everywhere, no communication) and
        takes part in the export; only process 0 writes the files."""
        from mars_jax.learn import checkpoint

        v = self.validate(distributed.local_copy(state.params))
        row.update(val_ratio=v["val_ratio"], val_infeasible=v["val_infeasible"])
        score = v["val_ratio"] - (0.0 if v["val_infeasible"] < 0.05 else 10.0)
        if self.best is None or score > self.best["score"]:
            self.best = {"score": score, "iteration": int(state.iteration), **v}
            info = {**run_meta(state, row["wall_s"]), "validation": v}
            checkpoint.export_model(self.run_dir / "model", self.cfg, state.params, info)
            if distributed.is_primary():
                self.best_file.write_text(json.dumps(self.best, indent=2) + "\n")

    def ship(self, state, wall: float):
        """Write model/ for the end of the run; returns the shipped parameters."""
        from mars_jax.learn import checkpoint

        model = self.run_dir / "model"
        if self.validate is None:
            checkpoint.export_model(model, self.cfg, state.params, run_meta(state, wall))
            return distributed.local_copy(state.params)
        # model/ holds the best validated parameters; record the whole run's cost there too
        if distributed.is_primary():
            info = json.loads((model / checkpoint.MODEL_FILE).read_text())
            info["run"] = run_meta(state, wall)
            (model / checkpoint.MODEL_FILE).write_text(json.dumps(info, indent=2) + "\n")
        distributed.barrier("model.json written")
        if self.cfg.swarm:
            k, b = self.cfg.num_agents, self.best
            print(
                f"best validation at iteration {b['iteration']}: MARS-{k} / greedy-{k} steps "
                f"{b['val_steps_vs_greedy']:.3f}, makespan {b['val_makespan_vs_greedy']:.3f}, "
                f"fallback rate {b['val_infeasible']:.3f}"
            )
        else:
            print(
                f"best validation at iteration {self.best['iteration']}: rl-1 / greedy-1 "
                f"{self.best['val_ratio']:.3f}, train-mode infeasible {self.best['val_infeasible']:.3f}"
            )
        return checkpoint.load_model(model)[1]


class Interrupt:
    """Ctrl-C asks the loop to stop after the current chunk (a second one stops at once), and
    says so at once.

    Python runs a signal handler only between bytecodes of the main thread, so a Ctrl-C during
    a compilation or a jitted chunk (a minute, for the validation's compile) would be handled,
    and announced, only when it returns. The announcement comes from a thread instead: the
    interpreter's C-level handler writes each signal to a wakeup socket at once
    (``signal.set_wakeup_fd``), and the thread, blocked on it, prints while XLA holds no GIL.
    """

    MESSAGE = "Ctrl-C: stopping after the current chunk and saving a checkpoint (Ctrl-C again stops at once)"

    def __init__(self, stream=None):
        self.requested = False
        self.stream = stream if stream is not None else sys.stderr

    def __enter__(self):
        import socket
        import threading

        self.old = signal.signal(signal.SIGINT, self._handle)
        self._read, self._write = socket.socketpair()
        self._write.setblocking(False)
        self._old_fd = signal.set_wakeup_fd(self._write.fileno(), warn_on_full_buffer=False)
        self._thread = threading.Thread(target=self._announce, name="ctrl-c", daemon=True)
        self._thread.start()
        return self

    def _announce(self):
        while True:
            try:
                data = self._read.recv(64)
            except OSError:
                return
            if not data:  # closed by __exit__
                return
            if signal.SIGINT in data:
                print(f"\n{self.MESSAGE}", file=self.stream, flush=True)
                return  # once: a second Ctrl-C stops at once, with its own traceback-free exit

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        signal.set_wakeup_fd(self._old_fd)
        signal.signal(signal.SIGINT, self.old)
        self._write.close()  # the thread reads the end of the stream and returns
        self._thread.join(timeout=5)
        self._read.close()


def run_loop(cfg, state, mesh, run_dir: Path, log, selector: ModelSelector, args, wall_before: float):
    """Train in jitted chunks of ``log_every`` iterations until the end or a Ctrl-C: log, validate
    and checkpoint between chunks. Returns (state, interrupted, wall seconds of the whole run)."""
    import jax
    from tqdm import tqdm

    from mars_jax.learn import checkpoint, dqn

    total = cfg.num_iterations
    mngr = checkpoint.manager(run_dir / "checkpoints")
    quiet = not distributed.is_primary()  # process 0 shows the progress of a multi-process run
    bar = tqdm(
        total=total,
        initial=int(state.iteration),
        unit="it",
        dynamic_ncols=True,
        disable=args.no_progress or quiet,
    )
    t_start = time.perf_counter()
    last_saved = int(state.iteration)
    postfix = {"ret": "-", "cov": "-"}  # per-maze numbers: the latest chunk in which mazes ended
    with Interrupt() as interrupt:
        try:
            stop = False  # a Ctrl-C in any process stops every process after the same chunk
            while int(state.iteration) < total and not stop:
                n = min(cfg.log_every, total - int(state.iteration))
                t0 = time.perf_counter()
                state, metrics = dqn.jitted_run(cfg, n, mesh)(state)  # the last chunk may be shorter
                metrics = jax.device_get(metrics)
                dt = time.perf_counter() - t0
                check_finite(metrics, int(state.iteration) - n)  # before anything is saved
                row = summarise_chunk(metrics, state, wall_before + time.perf_counter() - t_start, dt, cfg)
                it = int(state.iteration)
                if selector.due(it, n):
                    selector(state, row)
                    postfix["val"] = f"{row['val_ratio']:.2f}"
                log.write(row)
                show_progress(bar, postfix, row, n, args.no_progress and not quiet)
                if it - last_saved >= cfg.checkpoint_every or it >= total:
                    checkpoint.save_run(mngr, state)
                    last_saved = it
                stop = distributed.any_process(interrupt.requested)
        finally:
            bar.close()
    if int(state.iteration) != last_saved:
        checkpoint.save_run(mngr, state)
    return state, stop, wall_before + time.perf_counter() - t_start


def show_progress(bar, postfix: dict, row: dict, n: int, lines: bool) -> None:
    """The progress bar's numbers after a chunk (or the row as a JSON line with --no-progress)."""
    if row["mazes"]:
        postfix["ret"] = f"{row['maze_return']:.0f}"
        postfix["cov"] = f"{row['maze_coverage']:.2f}"
    bar.update(n)
    postfix.update(
        loss=f"{row['loss']:.3g}",
        eps=f"{row['epsilon']:.2f}",
        inf=f"{row['infeasible']:.2f}",
        idle=f"{row['idle']:.2f}",
        sps=f"{row['env_steps_per_s']:,.0f}",
    )
    bar.set_postfix(postfix, refresh=False)
    if lines:
        print(json.dumps(row), flush=True)


def final_report(cfg, params, run_dir: Path | None, episodes: int) -> None:
    """eval.json: the shipped parameters against greedy-1 (a swarm's: greedy-k and
    coord-greedy-k) on unseen mazes at the training size (``run_dir`` None: computed only, by a
    process other than 0 of a multi-process run)."""
    import jax

    from mars_jax.evaluate import evaluation

    if cfg.swarm:
        report = evaluation.swarm_report(cfg, params, cfg.size, jax.random.key(cfg.seed + 10_000), episodes)
        if run_dir is None:
            return
        (run_dir / "eval.json").write_text(json.dumps(report, indent=2) + "\n")
        k, rows = cfg.num_agents, report["systems"]
        where = f"unseen {cfg.size}x{cfg.size} {WORLD_NAMES[cfg.world]} ({episodes})"
        for name in (f"MARS-{k}", f"coord-greedy-{k}"):
            print(
                f"{where}: {name} / greedy-{k} steps "
                f"{rows[name]['steps_vs_greedy']:.3f}, makespan {rows[name]['makespan_vs_greedy']:.3f}"
            )
        return

    report = evaluation.single_agent_report(
        cfg, params, cfg.size, jax.random.key(cfg.seed + 10_000), episodes
    )
    if run_dir is None:
        return
    (run_dir / "eval.json").write_text(json.dumps(report, indent=2) + "\n")
    print(
        f"unseen {cfg.size}x{cfg.size} {WORLD_NAMES[cfg.world]} ({episodes}): rl-1 / greedy-1 reward "
        f"{report['rl/greedy reward']:.3f}, "
        f"own-cluster-1 / greedy-1 {report['own-cluster-1/greedy reward']:.3f}, "
        f"random-feasible-1 / greedy-1 {report['random/greedy reward']:.3f}, "
        f"train-mode infeasible rate {report['train-mode infeasible rate']:.3f}"
    )


def train(args, cluster=None) -> int:
    """One run; ``cluster`` (``mars_jax.infra.distributed``) when this is one process of several, with
    ``jax.distributed`` initialised: every process steps its share of the envs, process 0
    writes the logs, the model and the report, and all of them write their shards of each
    checkpoint (orbax)."""
    cfg, run_dir = resolve_config(args)
    cfg = check_run_dir(cfg, run_dir, args)
    if args.eval_episodes < 0:
        raise UsageError(f"--eval-episodes must be >= 0, got {args.eval_episodes}")
    if args.distributed and cluster is None:
        raise UsageError("--distributed: call train.main, which joins the cluster first")

    from mars_jax.learn import config as config_lib

    mesh = devices_mesh(cfg, args)
    state, resume_from, wall_before = restore_or_start(cfg, run_dir, args, mesh)
    primary = distributed.is_primary()
    run_dir.mkdir(parents=True, exist_ok=True)
    if primary:
        config_lib.dump(cfg, run_dir / "config.yaml")
    log = MetricsLog(run_dir, resume_from) if primary else NullLog()
    selector = ModelSelector(cfg, run_dir, args.resume)
    where = f" (process {cluster.process_id} of {cluster.num_processes})" if cluster else ""
    print(
        f"training {cfg.num_envs} envs at {cfg.size}x{cfg.size}: {cfg.num_iterations:,} iterations, "
        f"{cfg.num_iterations * cfg.steps_per_iter:,} env steps -> {run_dir}{where}"
    )
    state, interrupted, wall = run_loop(cfg, state, mesh, run_dir, log, selector, args, wall_before)
    log.close()
    if primary:
        plot_learning_curve(run_dir)
    if interrupted:
        print(
            f"interrupted at iteration {int(state.iteration)}: checkpoint saved in "
            f"{run_dir / 'checkpoints'}; continue with: python train.py --run-dir {run_dir} --resume"
        )
        return EXIT_INTERRUPTED
    params = selector.ship(state, wall)
    if not primary:
        print(f"done in {wall / 60:.1f} min; process 0 writes the model and the report")
        if args.eval_episodes:  # the same report beside process 0, so that all of them end
            final_report(cfg, params, None, args.eval_episodes)  # together (JAX's shutdown waits)
        return 0
    print(
        f"done in {wall / 60:.1f} min; model in {run_dir / 'model'}, "
        f"curve in {run_dir / 'learning_curve.png'}"
    )
    if args.eval_episodes:
        final_report(cfg, params, run_dir, args.eval_episodes)
    return 0


class NullLog:
    """The metrics log of a process other than 0 in a multi-process run: writes nothing."""

    def write(self, row: dict):
        pass

    def close(self):
        pass


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    cluster = None
    try:
        args = parser.parse_args(argv)
        cluster, supervised = distributed.start("train.py", str(Path(__file__).resolve()), argv, args)
        if supervised is not None:
            return supervised
        return distributed.finish(train(args, cluster), cluster)
    except UsageError as e:  # bad flags, config files (ConfigError) and checkpoints (CheckpointError)
        return distributed.finish(fail("train.py", e), cluster)
    except FloatingPointError as e:
        print(f"train.py: error: {e}; the last good checkpoint is kept", file=sys.stderr)
        return distributed.finish(EXIT_DIVERGED, cluster)
    except KeyboardInterrupt:  # before the loop, or a second Ctrl-C in it
        print("\ntrain.py: stopped by Ctrl-C; the last checkpoint saved, if any, is kept", file=sys.stderr)
        return distributed.finish(EXIT_INTERRUPTED, cluster)
    except Exception as e:
        if cluster is None or not distributed.is_peer_failure(e):
            raise
        return distributed.finish(
            distributed.peer_lost("train.py", cluster, distributed.first_line(e)), cluster
        )


if __name__ == "__main__":
    sys.exit(main())
