"""``ExplorationEnv`` as a gymnax ``Environment`` (optional extra: ``pip install 'mars-jax[gymnax]'``).

    from mars_jax.adapters.gymnax import GymnaxExploration
    from gymnax.wrappers.purerl import LogWrapper
    env = LogWrapper(GymnaxExploration(size=50))

gymnax 0.0.x (what most JAX RL code, purejaxrl included, is written for) has a five-value
``step``: (obs, state, reward, done, info). gymnax 1.0 returns six: (obs, state, reward,
terminated, truncated, info). The adapter follows the installed gymnax's contract; ``info``
always carries ``terminated`` and ``truncated``.

``step`` is overridden, not ``step_env``: gymnax's own auto-reset would start a new maze at
every local-episode end, while in the paper's MDP a dead end ends the local episode and the
same maze goes on from where the global planner takes the agent. ``ExplorationEnv.step``
already resets itself that way (a new maze only when a maze ends); ``step_env`` is the same
step. ``is_terminal(state)`` says whether ``state`` ends a local episode, as ``step``'s
``done`` does for the state it reached (before the reset): coverage reached, ``max_rounds``
decisions, or (without ``charge_relocation``) a dead end. The params carry gymnax's
``max_steps_in_episode`` (``EnvParams.max_rounds`` under gymnax's name).

Observations are float32, as gymnax's networks expect: ``observations.network_input`` of the
environment's (a map's int8 cell codes become float32[45, 45, 4]; features stay as they are).
"""

from __future__ import annotations

from importlib import metadata

import jax
import jax.numpy as jnp

try:
    from gymnax.environments import environment as _gymnax_env
    from gymnax.environments import spaces as _gymnax_spaces
except ImportError as err:  # pragma: no cover - depends on the optional extra
    raise ImportError("mars_jax.adapters.gymnax needs gymnax: pip install 'mars-jax[gymnax]'") from err

from mars_jax.envs import observations
from mars_jax.envs.exploration import ExplorationEnv
from mars_jax.envs.types import EnvParams, EnvState

GYMNAX_VERSION = metadata.version("gymnax")
SIX_VALUE_STEP = int(GYMNAX_VERSION.split(".")[0]) >= 1


class GymnaxExploration(_gymnax_env.Environment):
    """The single-agent exploration MDP behind gymnax's interface."""

    def __init__(self, env: ExplorationEnv | None = None, **overrides):
        super().__init__()
        self.env = env if env is not None else ExplorationEnv(**overrides)

    @property
    def default_params(self) -> EnvParams:
        return self.env.default_params

    def step(self, key: jax.Array, state: EnvState, action, params: EnvParams | None = None):
        """One decision, the same maze going on after a dead end (a new maze only when one
        ends): ``(obs, state, reward, done, info)`` under gymnax 0.0.x, ``(obs, state, reward,
        terminated, truncated, info)`` under 1.x; ``info`` is ``types.StepInfo`` as a dict."""
        obs, state, reward, done, info = self.env.step(key, state, action, params)
        obs = self._floats(obs)
        # gymnax's info is a dict (its wrappers write into it): the env's record as one.
        info = {**info.as_dict(), "final_observation": self._floats(info["final_observation"])}
        if SIX_VALUE_STEP:
            return obs, state, reward, info["terminated"], info["truncated"], info
        return obs, state, reward, done, info

    def reset(self, key: jax.Array, params: EnvParams | None = None):
        obs, state = self.env.reset(key, params)
        return self._floats(obs), state

    def step_env(self, key, state, action, params):
        """The same as ``step`` (the environment resets itself; see the module docstring)."""
        return self.step(key, state, action, params)

    def reset_env(self, key, params):
        return self.reset(key, params)

    def get_obs(self, state: EnvState, params=None, key=None) -> jax.Array:
        return self._floats(self.env.observe(state)[0])

    def _floats(self, obs: jax.Array) -> jax.Array:
        cfg = self.env.cfg
        return observations.network_input(cfg.observation, obs, cfg.path_bound)

    def is_terminal(self, state: EnvState, params: EnvParams | None = None) -> jax.Array:
        """bool: ``state`` ends a local episode (what ``step``'s ``done`` says of the state it
        reaches, before the reset): the coverage is reached, ``max_rounds`` decisions are made,
        or the agent is at a dead end and dead ends end local episodes (the paper's MDP, no
        ``charge_relocation``). With ``charge_relocation`` a dead end goes on to the global
        planner; a dead end from which no frontier is reachable (which the step also ends) needs
        the global search and is not detected here."""
        params = params or self.default_params
        explored = self.env.explored(state.free_known, state.free_total, params)
        truncated = state.round >= params.max_rounds
        if state.plan is None:  # deploy mode: Algorithm 1 handles dead ends
            return explored | truncated
        dead_end = state.plan.dead_end[0] & ~jnp.asarray(params.charge_relocation, bool)
        return explored | truncated | dead_end

    @property
    def name(self) -> str:
        return f"MARS-Exploration-{self.env.cfg.size}"

    @property
    def num_actions(self) -> int:
        return self.env.cfg.num_actions

    def action_space(self, params: EnvParams | None = None):
        return _gymnax_spaces.Discrete(self.env.cfg.num_actions)

    def observation_space(self, params: EnvParams | None = None):
        """float32 for every kind (``EnvConfig.observation``): ``"map"`` and ``"distance"``
        [45, 45, 4] in [0, 1], ``"features"`` [25, F] in [-1, 1]."""
        cfg = self.env.cfg
        kind = observations.kind(cfg.observation)
        shape = kind.input_shape(cfg.window, cfg.clusters_per_side)
        return _gymnax_spaces.Box(*kind.input_bounds, shape, jnp.float32)
