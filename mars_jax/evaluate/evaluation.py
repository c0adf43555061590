"""Batched comparisons of policies on identical mazes and starts (used by ``train.py``'s
model selection, the shipped model's quality check and ``eval.py``'s Fig. 4 comparison)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh

from mars_jax.envs import policies, rollout, swarm_metrics
from mars_jax.envs.exploration import ExplorationEnv
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvParams
from mars_jax.evaluate import oracle
from mars_jax.infra import cli, sharding
from mars_jax.learn import networks
from mars_jax.world import maze

# Beside rl-1 (``systems``), single-agent policy baselines: a constant choice, a random one, and
# the trained architecture at its initialisation (what training added is the gap to rl-1).
UNTRAINED_SEED = 12345  # the untrained network's initialisation (fixed, so every run compares alike)
METRICS = (
    "reward",
    "steps",
    "makespan",
    "decisions",
    "coverage",
    "global_calls",
    "fallbacks",
    "rounds",
    "new_squares",
    "new_own",
    "overlap",  # cells revealed by the agents' own scans per cell known (1.0: none twice)
)
HEADLINE_LEVELS = (0.5, 0.8)  # the swarm's time to coverage: ``makespan_50``, ``makespan_80``


def swarm_env(config: Any, size: int, k: int, readings: dict[str, str] | None = None) -> SwarmEnv:
    """Algorithm 1 with ``k`` agents at ``size`` in the model's world (``config``, a
    ``dqn.DQNConfig``: its observation, corridor width and wall thickness), in the swarm rules'
    ``readings`` (``EnvConfig`` fields ``new_squares`` / ``step_cost`` / ``stop``; the defaults by
    default)."""
    return SwarmEnv(config.env_config(train=False, num_agents=k, size=size, **(readings or {})))


def eval_params(config: Any, size: int | None = None, **overrides) -> EnvParams:
    """``EnvParams`` of an evaluation in the config's world at ``size`` (default: the config's):
    its generators' shares (``loop_fraction``, ...) or, for world "bank", its maps
    (``DQNConfig.world_params``), and ``overrides`` (coverage, round limit, rendez-vous range)."""
    return EnvParams(**config.world_params(size), **overrides)


def untrained_params(config: Any) -> Any:
    """The model's architecture at its initialisation (``UNTRAINED_SEED``)."""
    return networks.init_params(config, jax.random.key(UNTRAINED_SEED))


PolicyMaker = Callable[
    [SwarmEnv, Any, Any, EnvParams], policies.Policy
]  # (env, model config, its params, run)


@dataclasses.dataclass(frozen=True)
class System:
    """One system of the comparison. ``name`` is its key in the results (``"greedy-k"``),
    ``label`` what a reader sees (``"greedy-5"``); ``make_env(config, size, readings)`` and
    ``make_policy(env, config, net_params, params)`` build it for a model and a run's
    ``EnvParams`` (the teacher's look-ahead plays them); ``table``: a row of the
    results; ``mars``: a point of MARS's agent sweep (Fig. 4c: rl-1 is MARS with one agent);
    ``model``: which model builds it, ``"single"`` (the single-agent planner,
    ``checkpoints/default``) or ``"swarm"`` (the one trained in the swarm, ``checkpoints/swarm``:
    MARS-k, in the env and sharing option it was trained in)."""

    name: str
    label: str
    agents: int
    make_env: Callable[[Any, int, dict | None], SwarmEnv]
    make_policy: PolicyMaker
    table: bool = True
    mars: bool = False
    render: bool = True  # ``eval.py --render`` draws it (the teacher's batched look-aheads: not)
    model: str = "single"

    def build(
        self,
        config: Any,
        net_params: Any,
        size: int,
        readings: dict | None = None,
        params: EnvParams | None = None,
    ):
        """(env, policy) of this system at ``size`` for the model (``config``, ``net_params``)
        in a run of ``params`` (``eval_params(config)`` if None)."""
        env = self.make_env(config, size, readings)
        return env, self.make_policy(env, config, net_params, params or eval_params(config, size))


def _agents(k: int) -> Callable[[Any, int, dict | None], SwarmEnv]:
    return lambda config, size, readings: swarm_env(config, size, k, readings)


def _greedy(env, config, net_params, params) -> policies.Policy:
    return policies.greedy_policy


def _trained(env, config, net_params, params) -> policies.Policy:
    return networks.trained_policy(config, net_params, env)


def _untrained(env, config, net_params, params) -> policies.Policy:
    return networks.trained_policy(config, untrained_params(config), env)


@dataclasses.dataclass(frozen=True)
class Coordination:
    """coord-greedy-k's settings: what teammates tell each other (``EnvConfig.sharing``) and the
    repulsion's ``weight`` and ``radius`` (``policies.coordinated``; tuned on training mazes by
    ``experiments/coordination.py``, docs/evaluation.md)."""

    sharing: str = "intents"  # experiments/coordination.py's pick on training mazes (k = 5, 50x50)
    weight: float = policies.COORD_WEIGHT
    radius: float = policies.COORD_RADIUS


def _coordinated(coord: Coordination) -> PolicyMaker:
    return lambda env, config, net_params, params: policies.coordinated(env, coord.weight, coord.radius)


def _sharing(k: int, sharing: str) -> Callable[[Any, int, dict | None], SwarmEnv]:
    return lambda config, size, readings: swarm_env(config, size, k, {**(readings or {}), "sharing": sharing})


def _oracle(horizon: int) -> PolicyMaker:
    return lambda env, config, net_params, params: oracle.oracle(env, params, horizon)


# The single-agent policy baselines: (name, policy maker). They play the default readings (with one
# agent every reading coincides).
_BASELINE_POLICIES = {
    "own-cluster-1": lambda env, config, net_params, params: policies.own_cluster(env),
    "random-1": lambda env, config, net_params, params: policies.random_feasible(env),
    "untrained-1": _untrained,
}


def systems(
    k: int = 5,
    baselines: bool = True,
    sweep: tuple[int, ...] = (),
    oracle: int | None = None,
    coord: Coordination | None = None,
) -> list[System]:
    """The comparison's systems in the order they run: greedy-1, rl-1, greedy-k, MARS-k (the
    swarm-trained model, in its sharing option), MARS-k-alone (the paper's MARS: the single-agent
    model in k agents), coord-greedy-k (``coord``, ``Coordination()`` by default; in its own
    sharing option, the others in the default), the ``BASELINES`` (unless ``baselines`` is False),
    ``oracle-1`` (the privileged teacher with a look-ahead of ``oracle`` greedy rounds,
    ``oracle.FULL`` to the end; not run when None), then MARS with each other k of the
    ``sweep`` (the paper's, as MARS-k-alone; k = 1 is rl-1, k = ``k`` MARS-k-alone: not run
    twice)."""
    out = [
        System("greedy-1", "greedy-1", 1, _agents(1), _greedy),
        System("rl-1", "rl-1", 1, _agents(1), _trained, mars=True),
        System("greedy-k", f"greedy-{k}", k, _agents(k), _greedy),
        System("MARS-k", f"MARS-{k}", k, _agents(k), _trained, model="swarm"),
        System("MARS-k-alone", f"MARS-{k}-alone", k, _agents(k), _trained, mars=True),
    ]
    coord = coord or Coordination()
    coord_env = _sharing(k, coord.sharing)
    out.append(System("coord-greedy-k", f"coord-greedy-{k}", k, coord_env, _coordinated(coord)))
    if baselines:
        baseline_env = lambda config, size, readings: swarm_env(config, size, 1)  # noqa: E731
        out += [System(name, name, 1, baseline_env, make) for name, make in _BASELINE_POLICIES.items()]
    if oracle is not None:
        out.append(System("oracle-1", "oracle-1", 1, _agents(1), _oracle(oracle), render=False))
    out += [
        System(f"MARS-{j}", f"MARS-{j}", j, _agents(j), _trained, table=False, mars=True)
        for j in sweep
        if j not in (1, k)
    ]
    return out


SYSTEMS = tuple(s.name for s in systems(baselines=False))
BASELINES = tuple(_BASELINE_POLICIES)


def timed_rollout(
    env: SwarmEnv,
    policy: policies.Policy,
    key: jax.Array,
    episodes: int,
    params: EnvParams,
    mesh: Mesh | None = None,
    repeats: int = 1,
    part: tuple[int, int] | None = None,
) -> tuple[dict[str, np.ndarray], float]:
    """Per-episode metrics of ``episodes`` mazes drawn from ``key`` and the wall-clock seconds
    of the batched rollout (compilation excluded: compiled ahead, then timed to
    ``block_until_ready``), the median of ``repeats`` runs (the rollout is deterministic: every
    run plays the same rounds). With a ``mesh`` the episodes are split over its devices.

    ``part = (index, count)``: one process of ``count`` (``eval.py --distributed``) plays the
    ``index``-th contiguous share of the episodes (the same mazes the whole batch would have
    there) and every process returns all of them, gathered in order; the seconds are the
    slowest process's. A collective: every process calls it."""
    share = slice(None)
    if part is not None:
        index, count = part
        n = episodes // count
        share = slice(index * n, (index + 1) * n)
    states = rollout.new_mazes(env, key, episodes, params, share)
    if mesh is not None:
        states = sharding.shard_batch(states, mesh)
    compiled = jax.jit(lambda s: rollout.rollout(env, s, params, policy)).lower(states).compile()
    seconds = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = jax.block_until_ready(compiled(states))
        seconds.append(time.perf_counter() - start)
    metrics, median = {k: np.asarray(v) for k, v in out.items()}, float(np.median(seconds))
    if part is not None:
        from jax.experimental import multihost_utils

        gather = lambda x: np.asarray(multihost_utils.process_allgather(x, tiled=True))  # noqa: E731
        metrics = {k: gather(v) for k, v in metrics.items()}
        median = float(np.max(multihost_utils.process_allgather(np.asarray([median]))))
    return metrics, median


def run_systems(
    built: dict[str, tuple[SwarmEnv, policies.Policy]],
    key: jax.Array,
    episodes: int,
    params: EnvParams,
) -> dict[str, dict[str, np.ndarray]]:
    """Roll out every system on the same ``episodes`` mazes and start cells.

    All systems of one call must share the maze size; each system's env sets k. The mazes and
    starts come from ``key`` alone (agent i of a k-agent system starts where agent i of any
    other system with at least i + 1 agents does). Returns per-episode metric arrays.
    """
    return {
        name: timed_rollout(env, policy, key, episodes, params)[0] for name, (env, policy) in built.items()
    }


def summarise(values: np.ndarray) -> dict[str, float]:
    """Mean and the half-width of its 95% interval (normal approximation, 1.96 standard errors)."""
    v = np.asarray(values, np.float64)
    half = 1.96 * v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else 0.0
    return {"mean": float(v.mean()), "ci95": float(half)}


def coverage_levels(stop: float) -> tuple[float, ...]:
    """The levels whose makespan a run reports: 50% and 80%, and past 80% every tracked level
    (a multiple of 5%) up to the run's stop coverage ``stop``."""
    past = tuple(lv for lv in swarm_metrics.LEVELS if 0.8 < lv <= stop + 1e-9)
    return HEADLINE_LEVELS + past


def coverage_summary(coverage_makespan: np.ndarray, stop: float) -> dict[str, dict[str, float]]:
    """``makespan_<pct>`` for each of ``coverage_levels(stop)``: the mean makespan (and its 95%
    half-width) at which the swarm map reached the level, over the mazes that reached it
    (``reached``: their share); a level no maze reached has no entry."""
    out = {}
    for level in coverage_levels(stop):
        at = np.asarray(swarm_metrics.makespan_at(coverage_makespan, level))
        got = at[at >= 0]
        if len(got):
            out[f"makespan_{round(level * 100)}"] = {**summarise(got), "reached": float(len(got) / len(at))}
    return out


def coverage_curve(coverage_makespan: np.ndarray) -> dict[str, list[float]]:
    """The coverage-vs-makespan curve: mean makespan over the mazes at each level every maze
    reached (``swarm_metrics.curve``)."""
    levels, makespan = swarm_metrics.curve(coverage_makespan)
    return {"levels": [float(v) for v in levels], "makespan": [float(v) for v in makespan]}


def ratio(results: dict, num: str, den: str, metric: str) -> float | None:
    """results[num] mean / results[den] mean of ``metric`` (None if either is missing or 0)."""
    if num not in results or den not in results:
        return None
    b = results[den]["metrics"][metric]["mean"]
    return results[num]["metrics"][metric]["mean"] / b if b else None


def single_agent_report(
    config: Any,
    net_params: Any,
    size: int,
    key: jax.Array,
    episodes: int = 64,
    params: EnvParams | None = None,
    infeasible_steps: int = 50,
) -> dict[str, float]:
    """The trained model's (``config``, a ``dqn.DQNConfig``) quality numbers at one size: mean
    total reward of greedy-1, rl-1 (with Algorithm 1's fallbacks) and the ``BASELINES`` on the
    same unseen mazes, their ratios to greedy-1 (``"<system>/greedy reward"``), and the network's
    infeasible-action rate alone in the training MDP."""
    params = params or eval_params(config, size)
    single = {s.name: s.build(config, net_params, size) for s in systems() if s.agents == 1}
    k_mazes, k_train = jax.random.split(key)
    res = run_systems(single, k_mazes, episodes, params)
    report = {
        f"{name}/{m}": float(np.mean(res[name][m])) for name in res for m in ("reward", "steps", "fallbacks")
    }
    for name in res:
        if name != "greedy-1":
            report[f"{name}/greedy reward"] = report[f"{name}/reward"] / report["greedy-1/reward"]
    report["rl/greedy reward"] = report["rl-1/greedy reward"]
    report["random/greedy reward"] = report["random-1/greedy reward"]
    train_env = ExplorationEnv(config.env_config(size=size))
    rate = jax.jit(
        lambda k: policies.train_mode_infeasible_rate(
            train_env,
            params,
            networks.from_config(config),
            net_params,
            k,
            episodes,
            infeasible_steps,
            config.action_mask,
        )
    )(k_train)
    report["train-mode infeasible rate"] = float(rate)
    return report


def main(argv=None) -> int:
    """``python -m mars_jax.evaluate.evaluation [MODEL] --sizes 50,100,200 --episodes 64``: the model's
    quality numbers (rl-1 and random-feasible-1 against greedy-1, train-mode infeasible rate)."""
    import json

    from mars_jax.learn import checkpoint

    parser = cli.Parser(prog="python -m mars_jax.evaluate.evaluation", description=main.__doc__)
    parser.add_argument("model", nargs="?", default="checkpoints/default")
    parser.add_argument("--sizes", default="50,100,200")
    parser.add_argument("--episodes", type=int, default=64)
    parser.add_argument("--seed", type=int, default=2026)
    parser.add_argument("--out", default=None, help="JSON file for the numbers")
    try:
        args = parser.parse_args(argv)
        sizes = cli.int_list(args.sizes, "--sizes", maze.MIN_SIZE)
        if args.episodes < 2:
            raise cli.UsageError(f"--episodes must be at least 2, got {args.episodes}")
        cfg, net_params, meta = checkpoint.load_model(args.model)
    except cli.UsageError as e:  # CheckpointError is one
        return cli.fail("evaluation", e)
    rows = []
    for size in sizes:
        start = time.perf_counter()
        rep = single_agent_report(cfg, net_params, size, jax.random.key(args.seed + size), args.episodes)
        rep = {"size": size, "episodes": args.episodes, **rep, "wall_s": time.perf_counter() - start}
        rows.append(rep)
        print(
            f"L={size:<4} greedy-1 {rep['greedy-1/reward']:9.1f}  rl-1 {rep['rl-1/reward']:9.1f} "
            f"({rep['rl/greedy reward']:.3f} of greedy-1, {rep['rl-1/fallbacks']:.0f} fallbacks)  "
            f"random-1 {rep['random-1/reward']:10.1f} ({rep['random/greedy reward']:.2f})  "
            f"train-mode infeasible {rep['train-mode infeasible rate']:.3f}  [{rep['wall_s']:.0f} s]",
            flush=True,
        )
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"model": str(args.model), "meta": meta, "rows": rows}, f, indent=2)
    return 0


def check_swarm_model(config: Any, sharing: str | None = None) -> None:
    """Raise ``ValueError`` naming the problem unless ``config`` (a ``dqn.DQNConfig``) is a swarm
    model that can play in ``sharing`` (None: its own): trained with at least 2 agents, and in
    that sharing option (it reads what its training option told it)."""
    if not config.swarm:
        raise ValueError(f"not a swarm model: it was trained with {config.num_agents} agent")
    if sharing is not None and sharing != config.sharing:
        raise ValueError(
            f"the swarm model was trained with sharing {config.sharing!r}, not {sharing!r} "
            "(MARS-k plays in the option it was trained with)"
        )


def swarm_scores(metrics: dict[str, np.ndarray], greedy: dict[str, np.ndarray]) -> dict[str, float]:
    """A swarm's figures against greedy-k's on the same mazes (per-episode metrics of each):
    its mean reward, steps and makespan, the ratios of its steps and makespan to greedy-k's, and
    ``score`` = greedy-k's steps / its steps and greedy-k's makespan / its makespan, averaged
    (1: greedy-k's; higher is better)."""
    mean = {m: float(np.mean(metrics[m])) for m in ("reward", "steps", "makespan", "fallbacks", "decisions")}
    steps = mean["steps"] / float(np.mean(greedy["steps"]))
    makespan = mean["makespan"] / float(np.mean(greedy["makespan"]))
    return {
        **mean,
        "steps_vs_greedy": steps,
        "makespan_vs_greedy": makespan,
        "score": 0.5 * (1.0 / steps + 1.0 / makespan),
        "fallback_rate": mean["fallbacks"] / max(mean["decisions"], 1.0),
    }


def make_swarm_validator(config: Any, key: jax.Array, episodes: int):
    """``validate(net_params) -> dict`` for a swarm model (``config.num_agents`` >= 2): MARS-k in
    its training env (its sharing) on ``episodes`` fixed validation mazes, against greedy-k there
    (computed once): ``val_ratio`` is ``swarm_scores``'s score, ``val_infeasible`` the rate of
    decisions replaced by the fallbacks."""
    params = eval_params(config)
    env = SwarmEnv(config.swarm_env_config())
    states = rollout.new_mazes(env, key, episodes, params)
    greedy = jax.device_get(jax.jit(lambda s: rollout.rollout(env, s, params))(states))

    @jax.jit
    def play(net_params):
        return rollout.rollout(env, states, params, networks.trained_policy(config, net_params, env))

    def validate(net_params) -> dict[str, float]:
        s = swarm_scores(jax.device_get(play(net_params)), greedy)
        return {
            "val_reward": s["reward"],
            "val_steps_vs_greedy": s["steps_vs_greedy"],
            "val_makespan_vs_greedy": s["makespan_vs_greedy"],
            "val_ratio": s["score"],
            "val_infeasible": s["fallback_rate"],
        }

    return validate


def swarm_report(config: Any, net_params: Any, size: int, key: jax.Array, episodes: int = 32) -> dict:
    """A swarm model's figures on unseen mazes at ``size``: MARS-k (its sharing), greedy-k and
    coord-greedy-k (``Coordination()`` in the model's sharing) on the same mazes, each system's
    mean reward, steps, makespan and overlap, and MARS-k's and coord-greedy-k's
    ``swarm_scores`` against greedy-k."""
    params = eval_params(config, size, max_rounds=40 * size)
    k = config.num_agents
    env = swarm_env(config, size, k)
    c = Coordination(config.sharing)
    built = {
        f"greedy-{k}": (env, policies.greedy_policy),
        f"coord-greedy-{k}": (env, policies.coordinated(env, c.weight, c.radius)),
        f"MARS-{k}": (env, networks.trained_policy(config, net_params, env)),
    }
    res = run_systems(built, key, episodes, params)
    report = {
        name: {m: float(np.mean(v[m])) for m in ("reward", "steps", "makespan", "overlap")}
        for name, v in res.items()
    }
    for name in (f"coord-greedy-{k}", f"MARS-{k}"):
        report[name] |= {
            m: v for m, v in swarm_scores(res[name], res[f"greedy-{k}"]).items() if m.endswith("greedy")
        }
    return {"size": size, "episodes": episodes, "sharing": config.sharing, "systems": report}


def make_validator(config: Any, key: jax.Array, episodes: int, steps: int = 50):
    """``validate(net_params) -> dict``: rl-1's mean reward on ``episodes`` fixed validation
    mazes at ``config.size`` (``config``: a ``dqn.DQNConfig``), its ratio to greedy-1's there
    (computed once), and the train-mode infeasible rate. One compilation; used by ``train.py``
    for model selection. A swarm's is ``make_swarm_validator``."""
    if config.swarm:
        return make_swarm_validator(config, key, episodes)
    params = eval_params(config)
    env = swarm_env(config, config.size, 1)
    train_env = ExplorationEnv(config.env_config())
    network = networks.from_config(config)
    k_mazes, k_train = jax.random.split(key)
    states = rollout.new_mazes(env, k_mazes, episodes, params)
    greedy = float(jax.jit(lambda s: rollout.rollout(env, s, params)["reward"].mean())(states))

    @jax.jit
    def scores(net_params):
        rl = rollout.rollout(env, states, params, networks.trained_policy(config, net_params, env))[
            "reward"
        ].mean()
        rate = policies.train_mode_infeasible_rate(
            train_env, params, network, net_params, k_train, episodes, steps, config.action_mask
        )
        return rl, rate

    def validate(net_params) -> dict[str, float]:
        rl, rate = scores(net_params)
        return {
            "val_rl_reward": float(rl),
            "val_greedy_reward": greedy,
            "val_ratio": float(rl) / greedy,
            "val_infeasible": float(rate),
        }

    return validate


if __name__ == "__main__":
    raise SystemExit(main())
