"""Run configurations: ``DQNConfig`` (every key a training run depends on, range-checked by
``check_config``), YAML files of its keys, plus ``key=value`` overrides.

Every key of a file or an override is checked: unknown keys name the closest valid one, values
are converted to the key's type (``"3e-4"`` for a float, ``"[16, 32]"`` for a tuple) and
range-checked by ``DQNConfig``. Problems raise ``ConfigError`` with a one-line message.
"""

from __future__ import annotations

import dataclasses
import difflib
from pathlib import Path
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import yaml

from mars_jax import networks, observations
from mars_jax.cli import UsageError
from mars_jax.env import ExplorationEnv
from mars_jax.maze import MIN_SIZE
from mars_jax.types import EnvConfig, EnvParams

# The run's keys that are EnvConfig and EnvParams fields (``DQNConfig.env_config`` / ``env_params``).
ENV_CONFIG_KEYS = ("size", "width", "thickness", "observation", "sharing")
ENV_PARAMS_KEYS = ("coverage", "max_rounds", "loop_fraction", "idle_reward", "charge_relocation")


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """Everything a training run depends on (the YAML files in ``configs/`` set these keys).

    Counts: ``total_steps`` env transitions in all (``num_envs`` per batched env step);
    ``epsilon_decay_steps`` env transitions of linear decay; ``learning_starts`` transitions in
    the buffer before the first gradient step; ``target_period`` gradient steps between target
    updates. A random (epsilon) action is drawn among the feasible clusters with probability
    ``explore_feasible`` and among all clusters otherwise (0 is the paper's plain epsilon-greedy).
    ``reward_scale`` multiplies rewards in the loss only (logged returns are unscaled).
    ``idle_reward`` is the training reward of a move of 0 steps (the goal is the agent's own
    cell; ``EnvParams.idle_reward``; 0 is the SPEC's literal Eq. 1).
    ``stagger`` starts each env's round counter at a random point below ``max_rounds``, so the
    first mazes end at different times instead of all together. Every ``eval_every`` iterations
    (0: never) ``train.py`` plays rl-1 (with the fallbacks) on ``eval_episodes`` validation mazes
    and exports the best parameters so far (model selection; the test mazes are other ones).

    What the paper leaves open, as options (``configs/paper.yaml`` keeps the paper's choice):
    ``observation`` (``EnvConfig.observation``: ``"map"``, ``"distance"``, ``"features"``);
    ``action_mask``: act, explore and take the target's argmax among the clusters whose goal
    is a frontier cell only (``ExplorationEnv.frontier_mask``; the next state's mask is stored
    in the replay; a state with an empty mask, a dead end, is worth 0 as a bootstrap);
    ``charge_relocation`` (``EnvParams.charge_relocation``); ``n_step``: n-step returns
    (gamma^k-discounted rewards up to n transitions or the episode's end, then the Double DQN
    bootstrap); ``bootstrap``: ``"argmax"`` (Double DQN) or ``"greedy"`` (the target takes the
    greedy planner's cluster at s': the Q-function of the greedy planner, whose argmax is one
    step of policy improvement over it); ``q_network``: ``"cnn"`` (the paper's) or
    ``"cluster"``; ``demo_weight`` ->
    ``demo_weight_end`` (linear over ``demo_decay_steps`` transitions): the weight of DQfD's
    large-margin loss ``max_a [Q(s, a) + demo_margin * (a != a_E)] - Q(s, a_E)`` toward the
    demonstrator's cluster a_E at every sampled state (0: none); ``demo_policy`` is the
    demonstrator: ``"greedy"`` (the greedy local planner) or ``"coordinated"`` (coord-greedy-k,
    ``policies.coordinated``, its tuned weight and radius; a swarm only).

    The swarm: with ``num_agents`` k >= 2 the planner trains in ``SwarmEnv`` (Algorithm
    1, k agents per maze, ``sharing`` what teammates tell each other; ``mars_jax.swarm_mdp``):
    ``num_envs`` mazes give ``num_envs * k`` transitions a round, one per agent, all played by the
    one shared network; ``max_rounds`` counts rounds.
    """

    # environment (defaults of EnvConfig's and EnvParams' fields are theirs: ENV_CONFIG_KEYS,
    # ENV_PARAMS_KEYS; the training MDP's round limit is shorter than EnvParams' 2000)
    size: int = EnvConfig.size
    width: int = EnvConfig.width
    thickness: int = EnvConfig.thickness
    loop_fraction: float = EnvParams.loop_fraction
    coverage: float = EnvParams.coverage
    max_rounds: int = 500
    maze_bank: int = 1024
    idle_reward: float = EnvParams.idle_reward
    charge_relocation: bool = EnvParams.charge_relocation
    observation: str = EnvConfig.observation
    action_mask: bool = False
    num_agents: int = 1  # k >= 2: the swarm (mars_jax.swarm_mdp)
    sharing: str = EnvConfig.sharing
    # run length and batching
    num_envs: int = 512
    total_steps: int = 1_000_000
    env_steps_per_iter: int = 1
    grad_steps_per_iter: int = 2
    batch_size: int = 256
    buffer_size: int = 65_536
    learning_starts: int = 8_192
    # learning
    learning_rate: float = 3e-4
    max_grad_norm: float = 10.0
    gamma: float = 0.9
    n_step: int = 1
    bootstrap: str = "argmax"
    reward_scale: float = 0.1
    huber_delta: float = 1.0
    tau: float = 1.0
    target_period: int = 200
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    epsilon_decay_steps: int = 400_000
    explore_feasible: float = 0.5
    stagger: bool = True
    # demonstrations (DQfD's large-margin loss toward the greedy local planner's choice)
    demo_weight: float = 0.0
    demo_weight_end: float = 0.0
    demo_decay_steps: int = 0
    demo_margin: float = 0.8
    demo_policy: str = "greedy"
    # network
    q_network: str = "cnn"
    features: tuple[int, ...] = (16, 32)
    strides: tuple[int, ...] = (1, 2)
    hidden: int = 0
    conv: str = "im2col"
    cluster_width: int = 32
    cluster_layers: int = 2
    dueling: bool = True
    layer_norm: bool = True
    # host loop (train.py)
    seed: int = 0
    log_every: int = 20
    checkpoint_every: int = 100
    eval_every: int = 0
    eval_episodes: int = 32

    def __post_init__(self):
        for name in ("features", "strides"):
            object.__setattr__(self, name, tuple(getattr(self, name)))
        check_config(self)

    @property
    def swarm(self) -> bool:
        """Trains in the swarm (``num_agents`` >= 2)."""
        return self.num_agents > 1

    @property
    def num_actors(self) -> int:
        """Decisions a batched env step makes: ``num_envs`` times ``num_agents``."""
        return self.num_envs * self.num_agents

    @property
    def steps_per_iter(self) -> int:
        return self.num_actors * self.env_steps_per_iter

    @property
    def num_iterations(self) -> int:
        return max(1, self.total_steps // self.steps_per_iter)

    def env_config(self, train: bool = True, num_agents: int = 1, **overrides) -> EnvConfig:
        """One agent's environment of this config (``ENV_CONFIG_KEYS``; with ``train=False``,
        ``num_agents`` and ``overrides`` of other ``EnvConfig`` fields, such as another size or
        the swarm rules' readings, one it is evaluated in). A swarm's training env is
        ``swarm_env_config``."""
        keys = {k: getattr(self, k) for k in ENV_CONFIG_KEYS} | overrides
        return EnvConfig(**keys, num_agents=num_agents, train=train)

    def swarm_env_config(self) -> EnvConfig:
        """The swarm's training env (``num_agents`` >= 2): Algorithm 1 with k agents."""
        return self.env_config(train=False, num_agents=self.num_agents)

    def env_params(self, params: EnvParams | None = None) -> EnvParams:
        """``params`` (default ``EnvParams()``) with this run's ``ENV_PARAMS_KEYS`` (coverage,
        round limit, loops, idle and relocation rewards)."""
        return (params or EnvParams()).replace(**{k: getattr(self, k) for k in ENV_PARAMS_KEYS})

    def network(self) -> nn.Module:
        """The Q-network (``q_network``): ``"cnn"`` the paper's (``features``, ``strides``,
        ``hidden``, ``conv``), ``"cluster"`` the cluster-aligned one (``cluster_width``,
        ``cluster_layers``, ``dueling``, ``layer_norm``)."""
        env = self.env_config()
        reads = dict(num_actions=env.num_actions, observation=self.observation, path_bound=env.path_bound)
        if self.q_network == "cluster":
            return networks.ClusterQNetwork(
                width=self.cluster_width,
                layers=self.cluster_layers,
                dueling=self.dueling,
                layer_norm=self.layer_norm,
                **reads,
            )
        return networks.QNetwork(
            features=self.features,
            strides=self.strides,
            hidden=self.hidden,
            implementation=self.conv,
            **reads,
        )

    def init_params(self, key: jax.Array) -> Any:
        """The network's parameters at initialisation from ``key`` (built on one observation of
        the environment it trains in, ``ExplorationEnv.observation_space``)."""
        space = ExplorationEnv(self.env_config()).observation_space()
        return self.network().init(key, jnp.zeros((1, *space.shape), space.dtype))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


Q_NETWORKS = ("cnn", "cluster")
BOOTSTRAPS = ("argmax", "greedy")
DEMO_POLICIES = ("greedy", "coordinated")


def check_config(c: DQNConfig) -> None:
    """Raise ``ValueError`` naming the first key whose value is out of range."""
    positive = (
        "num_envs total_steps env_steps_per_iter batch_size buffer_size maze_bank max_rounds "
        "target_period log_every checkpoint_every width thickness eval_episodes n_step cluster_width"
    ).split()
    for name in positive:
        v = getattr(c, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    non_negative = (
        "grad_steps_per_iter learning_starts epsilon_decay_steps hidden seed eval_every demo_decay_steps "
        "cluster_layers"
    ).split()
    for name in non_negative:
        v = getattr(c, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
    if not isinstance(c.size, int) or c.size < MIN_SIZE:
        raise ValueError(f"size must be an integer >= {MIN_SIZE}, got {c.size!r}")
    ranges = {
        "loop_fraction": (0.0, 1.0),
        "coverage": (0.0, 1.0),
        "gamma": (0.0, 1.0),
        "tau": (0.0, 1.0),
        "epsilon_start": (0.0, 1.0),
        "epsilon_end": (0.0, 1.0),
        "explore_feasible": (0.0, 1.0),
        "idle_reward": (-1000.0, 0.0),
        "demo_weight": (0.0, 1000.0),
        "demo_weight_end": (0.0, 1000.0),
        "demo_margin": (0.0, 1000.0),
    }
    for name, (lo, hi) in ranges.items():
        v = getattr(c, name)
        if not isinstance(v, int | float) or isinstance(v, bool) or not lo <= v <= hi:
            raise ValueError(f"{name} must be a number in [{lo}, {hi}], got {v!r}")
    for name in ("learning_rate", "max_grad_norm", "reward_scale", "huber_delta"):
        v = getattr(c, name)
        if not isinstance(v, int | float) or isinstance(v, bool) or not v > 0:
            raise ValueError(f"{name} must be a positive number, got {v!r}")
    if c.tau == 0:
        raise ValueError("tau must be in (0, 1], got 0 (the target would never move)")
    if c.num_envs > c.buffer_size:
        raise ValueError(f"buffer_size ({c.buffer_size}) must hold one batch of num_envs ({c.num_envs})")
    if len(c.features) != len(c.strides) or not c.features:
        raise ValueError(f"features {c.features} and strides {c.strides} need the same, non-zero length")
    if any(not isinstance(f, int) or f < 1 for f in c.features + c.strides):
        raise ValueError(f"features and strides must be positive integers, got {c.features}, {c.strides}")
    if c.conv not in networks.IMPLEMENTATIONS:
        raise ValueError(f"conv must be one of {networks.IMPLEMENTATIONS}, got {c.conv!r}")
    if c.q_network not in Q_NETWORKS:
        raise ValueError(f"q_network must be one of {Q_NETWORKS}, got {c.q_network!r}")
    if c.q_network == "cnn" and not observations.kind(c.observation).spatial:
        raise ValueError(f"q_network cnn needs a map observation; {c.observation} need q_network: cluster")
    if c.bootstrap not in BOOTSTRAPS:
        raise ValueError(f"bootstrap must be one of {BOOTSTRAPS}, got {c.bootstrap!r}")
    if c.n_step > 64:
        raise ValueError(f"n_step must be at most 64, got {c.n_step}")
    if c.demo_policy not in DEMO_POLICIES:
        raise ValueError(f"demo_policy must be one of {DEMO_POLICIES}, got {c.demo_policy!r}")
    if not isinstance(c.num_agents, int) or isinstance(c.num_agents, bool) or c.num_agents < 1:
        raise ValueError(f"num_agents must be a positive integer, got {c.num_agents!r}")
    if c.num_agents < 2:  # what only a swarm has
        if c.sharing != EnvConfig.sharing:
            raise ValueError(f"sharing {c.sharing!r} is a swarm's: num_agents must be at least 2, got 1")
        if c.observation == "team":
            raise ValueError("observation 'team' reads teammates: num_agents must be at least 2, got 1")
        if c.demo_policy == "coordinated":
            raise ValueError("demo_policy 'coordinated' is a swarm's: num_agents must be at least 2, got 1")
    elif not c.action_mask:
        raise ValueError("a swarm (num_agents >= 2) trains with action_mask: true")
    if c.num_actors > c.buffer_size:
        raise ValueError(
            f"buffer_size ({c.buffer_size}) must hold one batch of num_envs x num_agents ({c.num_actors})"
        )
    c.env_config()  # the environment's own checks (maze geometry, the observation kind)


FIELDS = {f.name: f for f in dataclasses.fields(DQNConfig)}


class ConfigError(UsageError):
    """A bad configuration file, key or value (the message is one line)."""


def suggest(name: str, valid) -> str:
    close = difflib.get_close_matches(name, list(valid), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _convert(name: str, value: Any) -> Any:
    default = FIELDS[name].default
    if isinstance(default, tuple):
        if isinstance(value, int) and not isinstance(value, bool):
            value = [value]
        if not isinstance(value, list | tuple) or not all(
            isinstance(v, int) and not isinstance(v, bool) for v in value
        ):
            raise ConfigError(f"{name} must be a list of integers, got {value!r}")
        return tuple(value)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, float) and value.is_integer() and abs(value) < 2**62:
            value = int(value)  # 1e6 in YAML or on the command line
        if not isinstance(value, int) or isinstance(value, bool):
            raise ConfigError(f"{name} must be an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise ConfigError(f"{name} must be a number, got {value!r}")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {value!r}")
        return value
    return value


def _parse_scalar(text: str) -> Any:
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    if isinstance(value, str):  # YAML reads 3e-4 as a string
        try:
            return float(value)
        except ValueError:
            return value
    return value


def check_keys(values: dict[str, Any], where: str) -> dict[str, Any]:
    out = {}
    for name, value in values.items():
        if name not in FIELDS:
            raise ConfigError(f"unknown config key '{name}' in {where}{suggest(str(name), FIELDS)}")
        out[name] = _convert(name, _parse_scalar(value) if isinstance(value, str) else value)
    return out


def load_yaml(path: str | Path) -> dict[str, Any]:
    """The checked keys of a YAML config file."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        values = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"malformed YAML in {path}{at}") from None
    if values is None:
        values = {}
    if not isinstance(values, dict):
        raise ConfigError(f"{path} must hold a mapping of config keys, got {type(values).__name__}")
    return check_keys(values, str(path))


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["learning_rate=1e-4", "features=[32,32]"]`` -> checked values."""
    values = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override '{item}' is not of the form key=value")
        name, _, text = item.partition("=")
        values[name.strip()] = text.strip()
    return check_keys(values, "the overrides")


def build(values: dict[str, Any]) -> DQNConfig:
    """A ``DQNConfig`` from checked values (range errors become ``ConfigError``)."""
    try:
        return DQNConfig(**values)
    except (ValueError, TypeError) as e:
        raise ConfigError(str(e).splitlines()[0]) from None


def dump(config: DQNConfig, path: str | Path) -> None:
    Path(path).write_text(yaml.safe_dump(config.to_dict(), sort_keys=False))
