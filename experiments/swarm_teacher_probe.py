"""Can a swarm agent learn the swarm teacher's choice from what it sees? (a probe)

    python experiments/swarm_teacher_probe.py                     # k = 5 at 50x50, 12 training mazes
    python experiments/swarm_teacher_probe.py --mazes 4 --test-mazes 4 --steps 300

1. **labels**: the swarm teacher (``oracle.swarm_choice``, centralised and clairvoyant: one
   agent at a time, greedy's cluster and the ``--m`` nearest frontier clusters, each followed by
   greedy-k to the end of the maze on the ground truth) plays ``--mazes`` training mazes (drawn
   from ``--seed``, not eval.py's test mazes) in the swarm model's env. Every agent's decision
   at a frontier is a labelled example: its observation (the model's kind, with the teammate
   table of the model's sharing option), its frontier mask and the teacher's cluster (greedy's
   where the teacher kept ``GREEDY``). How often the teacher departs from greedy's and from
   coord-greedy-k's choice.
2. **learnable**: the shipped swarm network's architecture is trained by cross-entropy on the
   masked Q-values (as logits) of the examples of all but every 4th maze, from scratch and from
   the shipped model. On the held-out mazes: how often each picks the teacher's cluster, beside
   greedy, coord-greedy-k and the shipped model.
3. **plays**: each student plays eval.py's first ``--test-mazes`` test mazes (as
   ``experiments/swarm_teacher.py``: ``fold_in(key(0), size)``) beside greedy-k: total steps and
   makespan over greedy-k's. A student near the teacher there means the teacher's advantage can
   be seen; one near greedy-k or the shipped model means the choice is hindsight the agent
   cannot see (or, if it matches the labels held out but not in play, the states drift).

JSON to ``experiments/results/swarm_teacher_probe.json``.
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
from experiments.coordination import summary  # noqa: E402
from mars_jax.learn import networks  # noqa: E402


def label(
    env, params, states, m: int, objective: str, coord, max_rounds: int, extra=None
) -> dict[str, np.ndarray]:
    """The teacher plays ``states`` (stacked over n envs) to their ends; per agent decision at a
    frontier: obs, mask, the teacher's, greedy's, coord-greedy-k's cluster and its maze, and
    ``extra(planned)`` ([n, k, ...] of the round-start states with plans) when given."""
    from mars_jax.envs import rollout
    from mars_jax.evaluate import oracle

    @jax.jit
    def one_round(states, done):
        planned = jax.vmap(env.with_plans)(states)
        obs = jax.vmap(env.observe)(planned)
        mask = jax.vmap(env.frontier_mask)(planned)
        greedy = planned.plan.greedy_action
        coordinated = jax.vmap(coord)(obs, planned)
        chosen = oracle.swarm_choice(env, planned, params, m, objective)
        new, _, term, trunc = jax.vmap(lambda s, a: env.play_round(s, a, params))(planned, chosen)
        after = rollout.unless_done(done, new, states)
        teach = jnp.where(chosen < 0, greedy, chosen)
        coordinated = jnp.where(coordinated < 0, greedy, coordinated)
        valid = ~done[:, None] & mask.any(-1)
        more = extra(planned) if extra is not None else jnp.zeros(valid.shape, bool)
        return after, done | term | trunc, (obs, mask, teach, greedy, coordinated, valid, more)

    n, k = states.round.shape[0], env.cfg.num_agents
    done = jnp.zeros(n, bool)
    names = ("obs", "mask", "teacher", "greedy", "coord", "maze") + (("extra",) if extra else ())
    rows = {name: [] for name in names}
    maze_ids = np.repeat(np.arange(n)[:, None], k, axis=1)
    for r in range(max_rounds):
        states, done, (obs, mask, teach, greedy, coordinated, valid, more) = one_round(states, done)
        v = np.asarray(valid)
        for name, x in zip(names, (obs, mask, teach, greedy, coordinated, maze_ids, more)):
            rows[name].append(np.asarray(x)[v])
        if r % 20 == 0:
            print(f"  round {r}: {sum(len(t) for t in rows['teacher'])} examples", flush=True)
        if bool(np.all(np.asarray(done))):
            break
    return {name: np.concatenate(xs) for name, xs in rows.items()}


def train_student(config, init, data, steps: int, batch: int, lr: float, seed: int):
    """(params, losses): ``init`` trained by cross-entropy of the teacher's cluster on masked Q.
    The examples are arguments of the jitted loop, not constants folded into it."""
    import optax

    network = networks.from_config(config)
    opt = optax.adamw(lr, weight_decay=1e-4)

    @jax.jit
    def run(params, obs, mask, target, key):
        def loss_fn(p, idx):
            q = network.apply(p, obs[idx])
            logits = jnp.where(mask[idx], q, -1e9)
            return optax.softmax_cross_entropy_with_integer_labels(logits, target[idx]).mean()

        def update(carry, k):
            p, s = carry
            idx = jax.random.randint(k, (batch,), 0, obs.shape[0])
            loss, grads = jax.value_and_grad(loss_fn)(p, idx)
            updates, s = opt.update(grads, s, p)
            return (optax.apply_updates(p, updates), s), loss

        (params, _), losses = jax.lax.scan(update, (params, opt.init(params)), jax.random.split(key, steps))
        return params, losses

    arrays = (jnp.asarray(data[n]) for n in ("obs", "mask", "teacher"))
    params, losses = run(init, *arrays, jax.random.key(seed))
    return params, np.asarray(losses)


def picks(config, net_params, data) -> np.ndarray:
    from mars_jax.envs.policies import masked_argmax

    q = jax.jit(networks.from_config(config).apply)(net_params, jnp.asarray(data["obs"]))
    return np.asarray(masked_argmax(q, jnp.asarray(data["mask"]), -1))


def play(systems: dict, key, mazes: int, params, base: str) -> dict[str, dict]:
    """Each of ``systems`` (name -> (env, policy)) on the same ``mazes`` mazes drawn from ``key``:
    ``summary`` of its episodes, the rollout's seconds, and its steps and makespan over those of
    the system named ``base`` (the first played)."""
    from mars_jax.evaluate import evaluation

    rows = {}
    for name, (env, policy) in systems.items():
        out, seconds = evaluation.timed_rollout(env, policy, key, mazes, params)
        rows[name] = summary(out) | {"wall_s": seconds}
        for m in ("steps", "makespan"):
            rows[name][f"{m}_vs_greedy"] = rows[name][m] / rows[base][m]
        print(f"{name}: {rows[name]}", flush=True)
    return rows


def build_parser() -> argparse.ArgumentParser:
    """The command line of ``main``."""
    p = argparse.ArgumentParser(
        prog="experiments/swarm_teacher_probe.py", description=__doc__.split("\n\n")[0]
    )
    p.add_argument("--size", type=int, default=50)
    p.add_argument("--agents", type=int, default=5)
    p.add_argument("--mazes", type=int, default=12, help="training mazes the teacher labels")
    p.add_argument("--m", type=int, default=4)
    p.add_argument("--objective", default="both")
    p.add_argument("--steps", type=int, default=3000, help="the students' gradient steps")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--test-mazes", type=int, default=16)
    p.add_argument("--model", default=str(ROOT / "checkpoints" / "swarm"))
    p.add_argument("--seed", type=int, default=23)
    p.add_argument("--labels", default="", help="an .npz to keep the labels in (read if it exists)")
    p.add_argument("--out", default=str(ROOT / "experiments" / "results" / "swarm_teacher_probe.json"))
    return p


def check_args(args: argparse.Namespace) -> None:
    """A one-line ``SystemExit`` at the first problem of ``args``."""
    from mars_jax.evaluate import oracle
    from mars_jax.world import maze

    if args.objective not in oracle.OBJECTIVES:
        raise SystemExit(f"swarm_teacher_probe.py: error: --objective takes {', '.join(oracle.OBJECTIVES)}")
    if (
        args.size < maze.MIN_SIZE
        or min(args.mazes, args.test_mazes, args.m, args.steps) < 1
        or args.agents < 2
    ):
        raise SystemExit(
            "swarm_teacher_probe.py: error: sizes, maze counts, --m and --steps must be positive"
        )


def load_or_label(args: argparse.Namespace, env, params, coord) -> dict[str, np.ndarray]:
    """The labels: read from ``--labels`` where that file exists (an earlier run's, same
    arguments), else made by the teacher (and kept there when ``--labels`` names a file)."""
    from mars_jax.envs import rollout

    if args.labels and Path(args.labels).is_file():  # labels of an earlier run (same arguments)
        return dict(np.load(args.labels))
    states = rollout.new_mazes(env, jax.random.key(args.seed), args.mazes, params)
    data = label(env, params, states, args.m, args.objective, coord, 40 * args.size)
    if args.labels:
        np.savez_compressed(args.labels, **data)
    return data


def label_summary(data: dict, held: np.ndarray, start: float) -> dict:
    """The labels' counts and shares (``held``: the held-out decisions) and the seconds since
    ``start``."""
    return {
        "examples": int(len(data["teacher"])),
        "held_out": int(held.sum()),
        "teacher_is_greedy": float(np.mean(data["teacher"] == data["greedy"])),
        "teacher_is_coord": float(np.mean(data["teacher"] == data["coord"])),
        "coord_is_greedy": float(np.mean(data["coord"] == data["greedy"])),
        "frontier_clusters": float(np.mean(data["mask"].sum(-1))),
        "seconds": time.perf_counter() - start,
    }


def fit_students(args: argparse.Namespace, config, shipped, train: dict, result: dict) -> dict:
    """{name: params} of the students trained on ``train``, from scratch and from the shipped
    model, their losses and seconds into ``result["students"]``."""
    students = {}
    for name, init in (
        ("scratch", networks.init_params(config, jax.random.key(args.seed))),
        ("finetuned", shipped),
    ):
        t = time.perf_counter()
        students[name], losses = train_student(
            config, init, train, args.steps, args.batch, args.lr, args.seed
        )
        print(f"student {name}: loss {losses[:50].mean():.3f} -> {losses[-50:].mean():.3f}", flush=True)
        result.setdefault("students", {})[name] = {
            "loss_first": float(losses[:50].mean()),
            "loss_last": float(losses[-50:].mean()),
            "seconds": time.perf_counter() - t,
        }
    return students


def held_out_agreement(config, shipped, students: dict, train: dict, test: dict) -> dict[str, float]:
    """How often greedy, coord-greedy-k, the shipped model and the students pick the teacher's
    cluster on the held-out mazes (and the scratch student on its training mazes)."""
    agree = {
        "greedy": test["greedy"],
        "coord": test["coord"],
        "shipped": picks(config, shipped, test),
        **{f"student-{n}": picks(config, sp, test) for n, sp in students.items()},
        "student-scratch (train)": picks(config, students["scratch"], train),
    }
    return {n: float(np.mean(v == (train if "train" in n else test)["teacher"])) for n, v in agree.items()}


def play_students(args: argparse.Namespace, config, env, shipped, students: dict, params) -> dict[str, dict]:
    """The students on eval.py's first ``--test-mazes`` test mazes beside greedy-k and the
    shipped MARS-k (``play``'s rows)."""
    from mars_jax.envs import policies
    from mars_jax.evaluate import evaluation

    k, size = args.agents, args.size
    key = jax.random.fold_in(jax.random.key(0), size)
    spec_env = evaluation.swarm_env(config, size, k, {"sharing": "maps"})
    systems = {
        f"greedy-{k}": (spec_env, policies.greedy_policy),
        f"MARS-{k}": (env, networks.trained_policy(config, shipped, env)),
        **{
            f"student-{n}": (env, policies.q_argmax(networks.from_config(config), sp, env, True))
            for n, sp in students.items()
        },
    }
    return play(systems, key, args.test_mazes, params, f"greedy-{k}")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from mars_jax.envs import policies
    from mars_jax.evaluate import evaluation

    check_args(args)
    config, shipped = load_swarm_model(args.model, "swarm_teacher_probe.py")
    params = evaluation.eval_params(config, max_rounds=40 * args.size)
    env = evaluation.swarm_env(config, args.size, args.agents)
    coord = policies.coordinated(env)
    result = {"machine": machine(), "args": vars(args), "sharing": config.sharing}

    start = time.perf_counter()
    data = load_or_label(args, env, params, coord)
    held = data["maze"] % 4 == 3
    train = {n: x[~held] for n, x in data.items()}
    test = {n: x[held] for n, x in data.items()}
    result["labels"] = label_summary(data, held, start)
    print(result["labels"], flush=True)
    write_json(Path(args.out), result)

    students = fit_students(args, config, shipped, train, result)
    result["held_out_agreement"] = held_out_agreement(config, shipped, students, train, test)
    print("agreement with the teacher:", result["held_out_agreement"], flush=True)
    write_json(Path(args.out), result)

    rows = play_students(args, config, env, shipped, students, params)
    result["plays"] = rows
    write_json(Path(args.out), result)
    columns = [("system", "system"), ("steps", "steps"), ("steps_vs_greedy", "/ greedy"),
               ("makespan", "makespan"), ("makespan_vs_greedy", "/ greedy"),
               ("overlap", "overlap")]  # fmt: skip
    print(markdown_table([{"system": n, **r} for n, r in rows.items()], columns))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
