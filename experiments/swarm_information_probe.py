"""Is the swarm teacher's choice missing information or examples? (a probe)

    python experiments/swarm_information_probe.py                    # 48 training mazes at 50x50, k = 5
    python experiments/swarm_information_probe.py --mazes 8 --test-mazes 4 --steps 300

``experiments/swarm_teacher_probe.py`` found that a student fitted to the swarm teacher's choices
from what an agent sees agrees with the teacher less often than "always greedy" does, and could
not say whether the observation lacks what the teacher uses or the examples were too few. This
probe separates the two:

1. **labels**: the swarm teacher (``oracle.swarm_choice``, objective ``--objective``) plays
   ``--mazes`` training mazes (seed ``--seed``) in the swarm model's env, as the teacher probe's.
   Beside each decision's observation it records two **privileged** numbers per cluster that no
   agent can see, read from the ground truth: how many FREE cells unknown to the agent lie
   beyond the cluster's goal (reachable from it through cells the agent has not seen, within
   ``--reach`` steps), and how many of those no teammate has seen either.
2. **learnable**: students of the shipped network's architecture are fitted by cross-entropy on
   the masked Q-values to the teacher's choices on 1/4, 1/2 and all of the training mazes, with
   the agent's observation ("seen") and with the two privileged numbers appended ("privileged").
   Every 4th maze is held out. On the held-out decisions: agreement with the teacher, and on the
   decisions where the teacher departs from greedy, how often the student departs to the
   teacher's cluster (``departures_found``) against how often it departs where the teacher
   keeps greedy's (``false_departures``).
3. **plays**: the students fitted to all the mazes play eval.py's first ``--test-mazes`` test
   mazes beside greedy-k and the shipped MARS-k (the privileged student reads the truth in play).

Reading: if the privileged student finds the departures (and plays past coord-greedy-k) while
the seen one does not at any data size, what the teacher uses is where the unknown maze leads,
which the agent's sensors cannot give it; if both improve with data, the examples were too few;
if neither does (experiments/log.md, "Information or examples?"), the teacher's choice is not a
function of these per-cluster numbers, seen or privileged, that this fit can find.

JSON to ``experiments/results/swarm_information_probe.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from benchmarks.common import ROOT, load_swarm_model, machine, markdown_table, write_json  # noqa: E402
from experiments.swarm_teacher_probe import label, play, train_student  # noqa: E402
from mars_jax.learn import networks  # noqa: E402

PRIVILEGED = ("beyond", "beyond_new")  # log1p(cells) / LOG_SCALE
LOG_SCALE = 8.0
PROG = "swarm_information_probe.py"  # the name in its error messages


def privileged(state, reach: int) -> jax.Array:
    """float32[k, A, 2]: per agent and cluster of its round-start plan (``state.plan``), the FREE
    cells of the truth unknown to the agent reachable from the cluster's goal through such cells
    within ``reach`` steps, and those of them unknown to the swarm map, each log1p / LOG_SCALE;
    0 where the cluster's goal is not a frontier cell."""
    from mars_jax.world import maps, paths

    size = state.truth.shape[-1]
    hidden = (state.truth == maps.FREE)[None] & (state.agents.map == maps.UNKNOWN)  # [k, L, L]
    swarm_unknown = state.swarm_map == maps.UNKNOWN

    def one(mask, goal):
        goal = jnp.clip(goal, 0, size - 1)
        dist = paths.bfs_distances(mask.at[goal[0], goal[1]].set(True), goal, reach)
        got = dist > 0
        return jnp.stack([jnp.sum(got), jnp.sum(got & swarm_unknown)]).astype(jnp.float32)

    counts = jax.vmap(lambda mask, goals: jax.vmap(lambda g: one(mask, g))(goals))(hidden, state.plan.goal)
    feats = jnp.log1p(counts) / LOG_SCALE
    return jnp.where(state.plan.frontier[..., None], feats, 0.0)


def privileged_policy(network, net_params, env, reach: int):
    """The privileged student in play: the agent's observation and the truth's two numbers."""
    from mars_jax.envs.base import GREEDY
    from mars_jax.envs.policies import masked_argmax

    def policy(obs, state):
        full = jnp.concatenate([obs, privileged(state, reach)], axis=-1)
        q = network.apply(net_params, full)
        return masked_argmax(q, env.frontier_mask(state), GREEDY)

    return policy


def agreement(chosen: np.ndarray, data: dict) -> dict[str, float]:
    """How ``chosen`` (int[n]) meets the teacher's clusters in ``data``: agreement; of the
    teacher's departures from greedy, the share found; of the chooser's own departures, the share
    that go to the teacher's cluster; where the teacher keeps greedy's, the share left."""
    teacher, greedy = data["teacher"], data["greedy"]
    departs, leaves = teacher != greedy, chosen != greedy
    share = lambda hit, where: float(np.mean(hit[where])) if where.any() else float("nan")  # noqa: E731
    return {
        "agreement": float(np.mean(chosen == teacher)),
        "departures_found": share(chosen == teacher, departs),
        "departure_precision": share(chosen == teacher, leaves),
        "false_departures": share(chosen != greedy, ~departs),
    }


def base_rate_nll(kept: np.ndarray, data: dict) -> float:
    """The held-out NLL of the teacher's cluster for a chooser that knows only how often the
    teacher keeps greedy's (``kept`` bool[n] on the training decisions): greedy's cluster with
    that probability, the rest spread evenly over the other frontier clusters."""
    p = float(np.clip(np.mean(kept), 1e-6, 1 - 1e-6))
    others = np.maximum(data["mask"].sum(-1) - 1, 1)
    same = data["teacher"] == data["greedy"]
    return float(-np.mean(np.where(same, np.log(p), np.log((1 - p) / others))))


def beyond_stats(data: dict) -> dict[str, float]:
    """At the decisions where the teacher departs from greedy: the mean ``beyond`` count (cells)
    of the teacher's and greedy's clusters, and how often the teacher's has more or fewer."""
    departs = data["teacher"] != data["greedy"]
    names = ("teacher_mean", "greedy_mean", "teacher_more", "teacher_fewer")
    if not departs.any():
        return dict.fromkeys(names, float("nan"))
    rows = np.arange(len(departs))[departs]
    cells = np.expm1(data["extra"][..., 0] * LOG_SCALE)
    teacher, greedy = cells[rows, data["teacher"][departs]], cells[rows, data["greedy"][departs]]
    values = (teacher.mean(), greedy.mean(), np.mean(teacher > greedy), np.mean(teacher < greedy))
    return {name: float(v) for name, v in zip(names, values)}


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``."""
    p = argparse.ArgumentParser(
        prog="experiments/swarm_information_probe.py", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--size", type=int, default=50)
    p.add_argument("--agents", type=int, default=5)
    p.add_argument("--mazes", type=int, default=48, help="training mazes the teacher labels")
    p.add_argument("--m", type=int, default=4)
    p.add_argument("--objective", default="both")
    p.add_argument("--reach", type=int, default=64, help="steps beyond a goal the privileged count looks")
    p.add_argument("--steps", type=int, default=3000, help="each student's gradient steps")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--shares", default="4,2,1", help="fit on 1/n of the training mazes, per n")
    p.add_argument("--student-seeds", default="0", help="the students' seeds (init and batches)")
    p.add_argument("--test-mazes", type=int, default=16, help="0: no plays")
    p.add_argument("--model", default=str(ROOT / "checkpoints" / "swarm"))
    p.add_argument("--seed", type=int, default=23)
    p.add_argument("--labels", default="", help="an .npz to keep the labels in (read if it exists)")
    p.add_argument("--out", default=str(ROOT / "experiments" / "results" / "swarm_information_probe.json"))
    return p


def check_args(args: argparse.Namespace) -> tuple[list[int], list[int]]:
    """(shares, student seeds) of ``args``; a one-line ``SystemExit`` at the first problem."""
    from mars_jax.evaluate import oracle
    from mars_jax.world import maze

    if args.objective not in oracle.OBJECTIVES:
        raise SystemExit(f"{PROG}: error: --objective takes {', '.join(oracle.OBJECTIVES)}")
    if args.size < maze.MIN_SIZE or args.agents < 2 or args.mazes < 4:
        raise SystemExit(f"{PROG}: error: --size must be at least {maze.MIN_SIZE}, --agents 2 and --mazes 4")
    if min(args.m, args.steps, args.reach) < 1 or args.test_mazes < 0:
        raise SystemExit(f"{PROG}: error: --m, --steps and --reach must be positive, --test-mazes at least 0")
    try:
        shares = [int(v) for v in args.shares.split(",")]
        seeds = [int(v) for v in args.student_seeds.split(",")]
    except ValueError:
        shares = seeds = []
    if not shares or not seeds or min(shares) < 1:
        raise SystemExit(f"{PROG}: error: --shares takes positive integers, --student-seeds integers")
    return shares, seeds


def load_or_label(args: argparse.Namespace, env, params, coord) -> tuple[dict[str, np.ndarray], bool]:
    """(the labels, whether they were read from ``--labels``): read where that file exists (made
    by the same arguments, else a one-line ``SystemExit``), else made by the teacher (and kept
    there when ``--labels`` names a file)."""
    from mars_jax.envs import rollout

    made_by = f"{args.size},{args.agents},{args.mazes},{args.m},{args.objective},{args.reach},{args.seed}"
    made_by += f",{Path(args.model).resolve()}"
    cached = bool(args.labels) and Path(args.labels).is_file()
    if cached:
        data = dict(np.load(args.labels))
        if "extra" not in data or str(data.get("made_by", "")) != made_by:
            raise SystemExit(
                f"{PROG}: error: --labels {args.labels} holds other labels (made by "
                f"{str(data.get('made_by', 'another probe'))!r}); give a new file or the same arguments"
            )
    else:
        states = rollout.new_mazes(env, jax.random.key(args.seed), args.mazes, params)
        extra = jax.vmap(lambda s: privileged(s, args.reach))
        data = label(env, params, states, args.m, args.objective, coord, 40 * args.size, extra)
        if args.labels:
            np.savez_compressed(args.labels, made_by=np.asarray(made_by), **data)
    data.pop("made_by", None)
    return data, cached


def label_summary(data: dict, held: np.ndarray, test: dict, cached: bool, start: float) -> dict:
    """The labels' counts and shares (``held``: the held-out decisions, ``test`` their labels)
    and the seconds since ``start``."""
    return {
        "examples": int(len(data["teacher"])),
        "held_out": int(held.sum()),
        "teacher_is_greedy": float(np.mean(data["teacher"] == data["greedy"])),
        "held_out_departures": float(np.mean(test["teacher"] != test["greedy"])),
        "cached": cached,
        "seconds": time.perf_counter() - start,
        "beyond_at_held_out_departures": beyond_stats(test),
    }


def student_inputs(d: dict, kind: str) -> np.ndarray:
    """A student's inputs of the decisions ``d``: the agent's observation ("seen"), or it with
    the privileged numbers appended ("privileged")."""
    return d["obs"] if kind == "seen" else np.concatenate([d["obs"], d["extra"]], axis=-1)


def choose(apply, net_params, d: dict, kind: str) -> np.ndarray:
    """int[n]: the clusters the network (``apply``: its jitted apply) picks at the decisions ``d``
    from its ``kind`` of inputs (the masked argmax of its Q-values)."""
    from mars_jax.envs.policies import masked_argmax

    q = apply(net_params, jnp.asarray(student_inputs(d, kind)))
    return np.asarray(masked_argmax(q, jnp.asarray(d["mask"]), -1))


def nll(apply, net_params, d: dict, kind: str) -> float:
    """The mean NLL of the teacher's clusters at the decisions ``d`` under the softmax of the
    network's masked Q-values."""
    q = apply(net_params, jnp.asarray(student_inputs(d, kind)))
    logp = jax.nn.log_softmax(jnp.where(jnp.asarray(d["mask"]), q, -1e9), axis=-1)
    return float(-jnp.mean(jnp.take_along_axis(logp, jnp.asarray(d["teacher"])[:, None], -1)))


def reference_rows(apply, shipped, data: dict, held: np.ndarray, test: dict) -> list[dict]:
    """The held-out rows of greedy (with the base rate's NLL), coord-greedy and the shipped model."""
    rows = [
        {"chooser": "greedy", "kind": "-", "mazes": 0, **agreement(test["greedy"], test)},
        {"chooser": "coord-greedy", "kind": "-", "mazes": 0, **agreement(test["coord"], test)},
        {
            "chooser": "MARS (shipped)",
            "kind": "seen",
            "mazes": 0,
            **agreement(choose(apply, shipped, test, "seen"), test),
        },
    ]
    rows[0]["nll"] = base_rate_nll(data["teacher"][~held] == data["greedy"][~held], test)
    return rows


def fit_student(
    args: argparse.Namespace,
    config,
    network,
    apply,
    data: dict,
    pick: np.ndarray,
    test: dict,
    kind: str,
    seed: int,
) -> tuple[object, dict]:
    """(params, held-out row without its ``mazes``) of a student fitted on the decisions ``pick``
    of ``data`` from its ``kind`` of inputs."""
    train = {n: x[pick] for n, x in data.items()}
    train["obs"] = student_inputs(train, kind)
    dummy = jnp.zeros((1, *train["obs"].shape[1:]), jnp.float32)
    init = network.init(jax.random.key(args.seed + seed), dummy)
    t = time.perf_counter()
    sp, losses = train_student(config, init, train, args.steps, args.batch, args.lr, args.seed + seed)
    row = {"examples": int(pick.sum()), **agreement(choose(apply, sp, test, kind), test)}
    # (train's obs already hold the student's inputs: read them as they are)
    row |= {"nll": nll(apply, sp, test, kind), "train_nll": nll(apply, sp, train, "seen")}
    row |= {"loss_last": float(losses[-50:].mean()), "seconds": time.perf_counter() - t}
    return sp, row


def fit_students(
    args: argparse.Namespace,
    config,
    network,
    apply,
    data: dict,
    held: np.ndarray,
    test: dict,
    shares: list[int],
    seeds: list[int],
) -> tuple[list[dict], dict, dict]:
    """The students of every (seed, inputs, share of the training mazes), each printed: (their
    held-out rows, {inputs: the student played}, {inputs: its seed and mazes}); the one played
    is the first seed's on the most mazes."""
    train_mazes = np.unique(data["maze"][~held])
    rows, students, played = [], {}, {}
    for seed in seeds:
        for kind in ("seen", "privileged"):
            for share in shares:
                use = train_mazes[: max(1, len(train_mazes) // share)]
                pick = np.isin(data["maze"], use) & ~held
                sp, fitted = fit_student(args, config, network, apply, data, pick, test, kind, seed)
                row = {"chooser": "student", "kind": kind, "mazes": int(len(use)), "seed": seed} | fitted
                print(row, flush=True)
                rows.append(row)
                if share == min(shares) and kind not in students:  # the first seed, most mazes
                    students[kind], played[kind] = sp, {"seed": seed, "mazes": int(len(use))}
    return rows, students, played


def play_students(
    args: argparse.Namespace, config, env, coord, network, shipped, students: dict, params
) -> dict[str, dict]:
    """The played students on eval.py's first ``--test-mazes`` test mazes beside greedy-k,
    coord-greedy-k and the shipped MARS-k (``play``'s rows)."""
    from mars_jax.envs import policies
    from mars_jax.evaluate import evaluation

    k, size = args.agents, args.size
    key = jax.random.fold_in(jax.random.key(0), size)
    spec_env = evaluation.swarm_env(config, size, k, {"sharing": "maps"})
    systems = {
        f"greedy-{k}": (spec_env, policies.greedy_policy),
        f"coord-greedy-{k}": (env, coord),
        f"MARS-{k}": (env, networks.trained_policy(config, shipped, env)),
        "student (seen)": (env, policies.q_argmax(network, students["seen"], env, True)),
        "student (privileged)": (env, privileged_policy(network, students["privileged"], env, args.reach)),
    }
    return play(systems, key, args.test_mazes, params, f"greedy-{k}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    shares, seeds = check_args(args)
    from mars_jax.envs import policies
    from mars_jax.evaluate import evaluation

    config, shipped = load_swarm_model(args.model, PROG)
    params = evaluation.eval_params(config, max_rounds=40 * args.size)
    env = evaluation.swarm_env(config, args.size, args.agents)
    coord = policies.coordinated(env)
    result = {"machine": machine(), "args": vars(args), "sharing": config.sharing, "privileged": PRIVILEGED}

    start = time.perf_counter()
    data, cached = load_or_label(args, env, params, coord)
    held = data["maze"] % 4 == 3
    test = {n: x[held] for n, x in data.items()}
    result["labels"] = label_summary(data, held, test, cached, start)
    print(result["labels"], flush=True)

    network = networks.from_config(config)
    apply = jax.jit(network.apply)
    rows = reference_rows(apply, shipped, data, held, test)
    student_rows, students, played = fit_students(
        args, config, network, apply, data, held, test, shares, seeds
    )
    rows += student_rows
    result["held_out"] = rows
    write_json(Path(args.out), result)
    cols = [("chooser", "chooser"), ("kind", "inputs"), ("mazes", "training mazes"), ("seed", "seed"),
            ("agreement", "agrees"), ("departures_found", "departures found"),
            ("false_departures", "false departures"), ("nll", "held-out NLL")]  # fmt: skip
    print(markdown_table(rows, cols))
    if args.test_mazes == 0:
        return 0

    plays = play_students(args, config, env, coord, network, shipped, students, params)
    result["plays"] = plays
    result["played_students"] = played
    write_json(Path(args.out), result)
    cols = [("system", "system"), ("steps_vs_greedy", "steps / greedy"),
            ("makespan_vs_greedy", "makespan / greedy"), ("overlap", "overlap")]  # fmt: skip
    print(markdown_table([{"system": n, **r} for n, r in plays.items()], cols))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
