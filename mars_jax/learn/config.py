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

import jax.numpy as jnp
import yaml

from mars_jax.envs import observations
from mars_jax.envs.types import EnvConfig, EnvParams
from mars_jax.infra.cli import UsageError
from mars_jax.learn import networks
from mars_jax.world import bank, settings
from mars_jax.world.maze import MIN_SIZE

# The run's keys that are EnvConfig and EnvParams fields (``DQNConfig.env_config`` / ``env_params``).
ENV_CONFIG_KEYS = (
    "size",
    "width",
    "thickness",
    "observation",
    "sharing",
    "world",
    "room_depth",
    "room_min_side",
    "door_width",
    "cave_steps",
)
ENV_PARAMS_KEYS = (
    "coverage",
    "max_rounds",
    "loop_fraction",
    "idle_reward",
    "charge_relocation",
    "extra_doors",
    "open_plan",
    "cave_fill",
)


@dataclasses.dataclass(frozen=True)
class DQNConfig:
    """Everything a training run depends on: the YAML files in ``configs/`` set these keys.

    Options where the paper is open keep the paper's choice in ``configs/paper.yaml``. Counts
    of "transitions" are env transitions (``num_envs * num_agents`` per batched env step).
    """

    # --- environment: EnvConfig's and EnvParams' fields (ENV_CONFIG_KEYS, ENV_PARAMS_KEYS), with
    # their defaults except the training MDP's round limit, shorter than EnvParams' 2000.
    # The family of worlds: "maze" (the paper's), "rooms" (floor plans), "caves", or "bank"
    # (the user's maps from ``maps``: a map file, a folder of them, or several joined by commas).
    world: str = EnvConfig.world
    maps: str = ""
    room_depth: int = EnvConfig.room_depth  # floor plans: partition depth (at most 2**depth rooms)
    room_min_side: int = EnvConfig.room_min_side  # no room is split below this side
    door_width: int = EnvConfig.door_width
    extra_doors: float = EnvParams.extra_doors  # chance of a second door in a wall
    open_plan: float = EnvParams.open_plan  # chance that a wall is left out
    cave_steps: int = EnvConfig.cave_steps  # caves: the automaton's smoothing steps
    cave_fill: float = EnvParams.cave_fill  # caves: WALL share of the starting noise
    size: int = EnvConfig.size
    width: int = EnvConfig.width
    thickness: int = EnvConfig.thickness
    loop_fraction: float = EnvParams.loop_fraction
    coverage: float = EnvParams.coverage
    max_rounds: int = 500  # decisions per maze (rounds in a swarm) before a truncation
    maze_bank: int = 1024  # resets draw from this many pre-generated mazes
    # The training reward of a move of 0 steps (its goal is the agent's own cell); 0 is Eq. 1.
    idle_reward: float = EnvParams.idle_reward
    # Charge the global planner's walk after a dead end to the move, and go on (no terminal).
    charge_relocation: bool = EnvParams.charge_relocation
    observation: str = EnvConfig.observation  # "map" (the paper's), "distance", "features", "team"
    # Act, explore and take the target's argmax among the clusters whose goal is a frontier
    # cell only (``ExplorationEnv.frontier_mask``; the next state's mask is stored in the
    # replay; a state with an empty mask, a dead end, is worth 0 as a bootstrap).
    action_mask: bool = False
    # k >= 2 trains in SwarmEnv (Algorithm 1, k agents a maze, ``envs/swarm_mdp.py``): a round
    # gives num_envs * k transitions, one per agent, all played by the one shared network.
    num_agents: int = 1
    sharing: str = EnvConfig.sharing  # what teammates tell each other: "maps", "intents", "radio"

    # --- run length and batching
    num_envs: int = 512
    total_steps: int = 1_000_000  # transitions in all
    env_steps_per_iter: int = 1
    grad_steps_per_iter: int = 2
    batch_size: int = 256
    buffer_size: int = 65_536
    learning_starts: int = 8_192  # transitions in the buffer before the first gradient step

    # --- learning
    learning_rate: float = 3e-4
    # learning_rate -> learning_rate_end linearly over the gradient steps of the first
    # lr_decay_steps transitions after learning_starts (0: a constant learning_rate)
    learning_rate_end: float = 0.0
    lr_decay_steps: int = 0
    max_grad_norm: float = 10.0  # the gradient's global norm is clipped to this
    gamma: float = 0.9
    n_step: int = 1  # n-step returns: discounted rewards up to n transitions, then the bootstrap
    # "argmax": Double DQN; "greedy": the target takes the greedy planner's cluster at s' (the
    # greedy planner's Q-function, whose argmax is one step of policy improvement over it).
    bootstrap: str = "argmax"
    reward_scale: float = 0.1  # multiplies rewards in the loss only (logged returns are unscaled)
    huber_delta: float = 1.0
    tau: float = 1.0  # Polyak: target <- tau * online + (1 - tau) * target, every target_period
    target_period: int = 200  # gradient steps between target updates
    epsilon_start: float = 1.0
    epsilon_end: float = 0.05
    epsilon_decay_steps: int = 400_000  # transitions of linear decay
    # A random (epsilon) action is drawn among the feasible clusters with this probability and
    # among all clusters otherwise (0: the paper's plain epsilon-greedy).
    explore_feasible: float = 0.5
    # Start each env's round counter at a random point below max_rounds, so that the first
    # mazes end at different times instead of all together.
    stagger: bool = True

    # --- demonstrations: DQfD's large-margin loss max_a [Q(s, a) + demo_margin * (a != a_E)]
    # - Q(s, a_E) toward the demonstrator's cluster a_E at every sampled state, weighted
    # demo_weight -> demo_weight_end linearly over demo_decay_steps transitions (0: none).
    demo_weight: float = 0.0
    demo_weight_end: float = 0.0
    demo_decay_steps: int = 0
    demo_margin: float = 0.8
    # "greedy": the greedy local planner; "coordinated": coord-greedy-k (``policies.coordinated``
    # with its tuned weight and radius; a swarm only).
    demo_policy: str = "greedy"

    # --- network (``networks.from_config``)
    # "cnn": the paper's; "cluster": one cell of a 5x5 grid per action; "wavefront": a value
    # iteration over the map from the agent's cell (``networks.WavefrontQNetwork``)
    q_network: str = "cnn"
    features: tuple[int, ...] = (16, 32)  # cnn: filters per convolution
    strides: tuple[int, ...] = (1, 2)  # cnn: stride per convolution
    hidden: int = 0  # cnn: width of a hidden dense layer (0: none)
    conv: str = "im2col"  # cnn: the convolution's implementation (networks.IMPLEMENTATIONS)
    cluster_width: int = 32
    cluster_layers: int = 2
    dueling: bool = True
    layer_norm: bool = True
    wavefront_iterations: int = 32  # wavefront: value iterations (the longest path it can see)
    wavefront_hidden: int = 8  # wavefront: width of its cell encoders
    wavefront_shared_step: bool = False  # wavefront: one step weight for all four directions
    wavefront_value: bool = False  # wavefront: a state-value head V(s) added to every Q-value
    wavefront_code_skip: bool = False  # wavefront: gate and frontier score read the cell's code linearly too
    # wavefront, with the code path: its gate weights start at +prior on FREE, -prior on UNKNOWN
    # and WALL (0: the plain network's start)
    wavefront_gate_prior: float = 0.0
    wavefront_pool_temperature: float = 0.0  # wavefront: a cluster's score, a soft max (0: the max)

    # --- host loop (train.py)
    seed: int = 0
    log_every: int = 20  # iterations between log rows
    checkpoint_every: int = 100  # iterations between checkpoints
    # Every eval_every iterations (0: never) train.py plays rl-1 (with the fallbacks) on
    # eval_episodes validation mazes and exports the best parameters so far (model selection;
    # the test mazes are other ones).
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
        round limit, the worlds' shares, idle and relocation rewards) and, for world "bank",
        the user's maps (``world_params``)."""
        params = (params or EnvParams()).replace(**{k: getattr(self, k) for k in ENV_PARAMS_KEYS})
        return params.replace(**self.world_params())

    def in_world(self, world: str, maps: str | None = None) -> DQNConfig:
        """This config (a model's network and rules) playing in ``world`` (``maps``: the user's
        maps of world "bank", ignored by the others)."""
        return dataclasses.replace(self, world=world, maps=(maps or "") if world == "bank" else "")

    def world_params(self, size: int | None = None) -> dict[str, Any]:
        """The ``EnvParams`` fields that draw this config's worlds at ``size`` (default: its
        own): the generators' shares and, for world "bank", ``maze_bank`` (``maps`` loaded
        once per process, ``world.bank.load_bank``)."""
        fields = {k: getattr(self, k) for k in ("loop_fraction", "extra_doors", "open_plan", "cave_fill")}
        if self.world == "bank":
            fields["maze_bank"] = jnp.asarray(bank.cached_bank(self.maps, size or self.size))
        return fields

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


Q_NETWORKS = ("cnn", "cluster", "wavefront")
BOOTSTRAPS = ("argmax", "greedy")
DEMO_POLICIES = ("greedy", "coordinated")


def check_config(c: DQNConfig) -> None:
    """Raise ``ValueError`` naming the first key whose value is out of range."""
    _check_numbers(c)
    _check_choices(c)
    c.env_config()  # the environment's own checks (maze geometry, the observation kind)


def _check_numbers(c: DQNConfig) -> None:
    """The counts, fractions and rates: their types and ranges."""
    positive = (
        "num_envs total_steps env_steps_per_iter batch_size buffer_size maze_bank max_rounds "
        "target_period log_every checkpoint_every width thickness eval_episodes n_step cluster_width "
        "wavefront_iterations wavefront_hidden"
    ).split()
    for name in positive:
        v = getattr(c, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    non_negative = (
        "grad_steps_per_iter learning_starts epsilon_decay_steps hidden seed eval_every demo_decay_steps "
        "cluster_layers lr_decay_steps"
    ).split()
    for name in non_negative:
        v = getattr(c, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise ValueError(f"{name} must be a non-negative integer, got {v!r}")
    if not isinstance(c.size, int) or c.size < MIN_SIZE:
        raise ValueError(f"size must be an integer >= {MIN_SIZE}, got {c.size!r}")
    for name in settings.SHARES:  # the worlds' shares: the generators' own check
        settings.check_share(getattr(c, name), name)
    ranges = {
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
    if c.lr_decay_steps and not (isinstance(c.learning_rate_end, int | float) and c.learning_rate_end > 0):
        raise ValueError(f"learning_rate_end must be a positive number, got {c.learning_rate_end!r}")
    if c.tau == 0:
        raise ValueError("tau must be in (0, 1], got 0 (the target would never move)")
    for name in ("wavefront_gate_prior", "wavefront_pool_temperature"):
        v = getattr(c, name)
        if not isinstance(v, int | float) or isinstance(v, bool) or not v >= 0:
            raise ValueError(f"{name} must be a non-negative number, got {v!r}")
    if c.wavefront_gate_prior and not c.wavefront_code_skip:
        raise ValueError("wavefront_gate_prior starts the code path: set wavefront_code_skip: true")


def _check_choices(c: DQNConfig) -> None:
    """The named choices, the network's shape and what only a swarm may use."""
    if (c.world == "bank") != bool(c.maps):
        if c.maps:
            raise ValueError(f"maps {c.maps!r} are read by world 'bank' only, got world {c.world!r}")
        raise ValueError("world 'bank' explores the user's maps: set maps to a map file or folder")
    # The maps' files are read where they are used (train.py checks them first), not here: a
    # model trained on a bank still loads where its maps are not.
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
    if c.q_network in ("cnn", "wavefront") and not observations.kind(c.observation).spatial:
        raise ValueError(
            f"q_network {c.q_network} needs a map observation; {c.observation} need q_network: cluster"
        )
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
        text_field = isinstance(FIELDS[name].default, str)  # a string stays one ("", paths)
        out[name] = _convert(
            name, _parse_scalar(value) if isinstance(value, str) and not text_field else value
        )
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
