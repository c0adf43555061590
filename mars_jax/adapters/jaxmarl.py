"""``SwarmEnv`` as a JaxMARL ``MultiAgentEnv`` (optional extra: ``pip install 'mars-jax[jaxmarl]'``).

    from mars_jax.adapters.jaxmarl import JaxMARLSwarm
    from jaxmarl.wrappers.baselines import LogWrapper
    env = LogWrapper(JaxMARLSwarm(size=50, num_agents=5, sharing="intents"))

One ``step`` is one round of Algorithm 1 (the paper's swarm step, ``SwarmEnv.play_round``):
every agent in turn walks to the cluster its action names, then maps merge at rendez-vous.
Agents are ``"agent_0"`` ... ``"agent_{k-1}"``; every value of the observation, reward, done and
available-action dicts is one agent's.

- ``reset(key)`` -> ``(obs, state)``; ``step_env(key, state, actions)`` -> ``(obs, state,
  rewards, dones, infos)`` without reset; JaxMARL's own ``step`` resets when
  ``dones["__all__"]`` (the maze is explored, or ``max_rounds`` rounds were played). All agents
  end together: every ``dones[agent]`` equals ``dones["__all__"]``.
- ``rewards[agent]``: the agent's Eq. 1 reward for its move in the env's readings
  (``EnvConfig.new_squares`` / ``step_cost``; by default: new squares to the swarm map U
  minus its steps).
- ``infos``: every leaf has shape ``(num_agents,)`` (JaxMARL's baselines reshape info to
  ``NUM_ACTORS``): ``terminated``, ``truncated``, ``coverage``, ``round`` and ``makespan`` (the
  same for every agent) and each agent's ``steps`` and ``new_squares`` in the episode so far.
- ``get_avail_actions(state)``: the agent's frontier clusters (``SwarmEnv.frontier_mask``). At
  a dead end (no frontier cluster) it is the agent's own cluster only
  (``swarm_mdp.decision_mask``): whatever the agent picks there, Algorithm 1's greedy global
  planner moves it, so one action stands for that move and a masked softmax never sees an
  empty mask. Any other action is still accepted: an infeasible or looping cluster is replaced
  by the greedy local goal, as in ``SwarmEnv``.
- ``observation_space(agent)``: a float32 ``Box`` of the network input of the configured
  observation kind (``observations.network_input``: e.g. ``"map"`` [45, 45, 4] in [0, 1]);
  ``action_space(agent)``: ``Discrete(25)``.

Keyword arguments are ``EnvConfig`` fields (``observation``, ``sharing`` (``"maps"``,
``"intents"``, ``"radio"``), the readings, ...) or ``EnvParams`` fields (``coverage``,
``comm_range``, ``max_rounds``, ``loop_fraction``, ...); JaxMARL envs take no params argument,
so the run's ``EnvParams`` are fixed at construction. The state is ``SwarmEnv``'s
``EnvState`` carrying the round's plans (``SwarmEnv.with_plans``), so the observation, the
available actions and the next round share one local plan per agent.
"""

from __future__ import annotations

import dataclasses
import difflib

import jax
import jax.numpy as jnp

try:
    from jaxmarl.environments import spaces as _spaces
    from jaxmarl.environments.multi_agent_env import MultiAgentEnv as _MultiAgentEnv
except ImportError as err:  # pragma: no cover - depends on the optional extra
    raise ImportError("mars_jax.adapters.jaxmarl needs jaxmarl: pip install 'mars-jax[jaxmarl]'") from err

from mars_jax.envs import observations, swarm_mdp
from mars_jax.envs.swarm import SwarmEnv
from mars_jax.envs.types import EnvConfig, EnvParams, EnvState

_CONFIG_FIELDS = {f.name for f in dataclasses.fields(EnvConfig)} - {"size", "num_agents", "train"}
_PARAM_FIELDS = {f.name for f in dataclasses.fields(EnvParams)}


def split_fields(fields: dict) -> tuple[dict, dict]:
    """(EnvConfig fields, EnvParams fields) of ``fields``; TypeError naming the closest valid
    name for any other."""
    for name in fields:
        if name not in _CONFIG_FIELDS | _PARAM_FIELDS:
            close = difflib.get_close_matches(name, sorted(_CONFIG_FIELDS | _PARAM_FIELDS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise TypeError(f"JaxMARLSwarm got an unknown argument {name!r}{hint}")
    config = {k: v for k, v in fields.items() if k in _CONFIG_FIELDS}
    return config, {k: v for k, v in fields.items() if k in _PARAM_FIELDS}


class JaxMARLSwarm(_MultiAgentEnv):
    """k agents exploring one maze, Algorithm 1, behind JaxMARL's interface (module docstring)."""

    def __init__(self, size: int = 50, num_agents: int = 5, **fields):
        config, params = split_fields(fields)
        if num_agents < 1:
            raise ValueError(f"num_agents must be at least 1, got {num_agents}")
        super().__init__(num_agents)
        self.env = SwarmEnv(EnvConfig(size=size, num_agents=num_agents, train=False, **config))
        self.params = self.env.default_params.replace(**params)
        cfg = self.env.cfg
        kind = observations.kind(cfg.observation)
        shape = kind.input_shape(cfg.window, cfg.clusters_per_side)
        self.observation_spaces = {
            a: _spaces.Box(*kind.input_bounds, shape, jnp.float32) for a in self.agents
        }
        self.action_spaces = {a: _spaces.Discrete(cfg.num_actions) for a in self.agents}

    def reset(self, key: jax.Array) -> tuple[dict[str, jax.Array], EnvState]:
        """(obs, state): a new maze from ``key``, carrying its first round's plans."""
        state = self.env.with_plans(self.env.new_maze(key, self.params))
        return self.get_obs(state), state

    def step_env(self, key: jax.Array, state: EnvState, actions: dict[str, jax.Array]):
        """One round of Algorithm 1 with ``actions`` (an int per agent), without reset:
        (obs, state, rewards, dones, infos). ``key`` is unused: the round is deterministic."""
        del key
        joint = jnp.stack([jnp.asarray(actions[a], jnp.int32).reshape(()) for a in self.agents])
        new, agent_rewards, terminated, truncated = self.env.play_round(state, joint, self.params)
        new = self.env.with_plans(new)
        done = terminated | truncated
        k = self.num_agents
        every = lambda x: jnp.broadcast_to(x, (k,))  # noqa: E731
        m = new.metrics
        infos = {
            "terminated": every(terminated),
            "truncated": every(truncated),
            "coverage": every(self.env.coverage(new)),
            "round": every(new.round),
            "makespan": every(m.steps.max()),
            "steps": m.steps,
            "new_squares": m.new_squares,
        }
        rewards = {a: agent_rewards[i] for i, a in enumerate(self.agents)}
        dones = {a: done for a in self.agents} | {"__all__": done}
        return self.get_obs(new), new, rewards, dones, infos

    def get_obs(self, state: EnvState) -> dict[str, jax.Array]:
        """Each agent's network input, float32 (``observation_space``)."""
        cfg = self.env.cfg
        obs = observations.network_input(cfg.observation, self.env.observe(state), cfg.path_bound)
        return {a: obs[i] for i, a in enumerate(self.agents)}

    def get_avail_actions(self, state: EnvState) -> dict[str, jax.Array]:
        """bool[A] per agent: its frontier clusters, its own cluster only at a dead end."""
        plan = state.plan if state.plan is not None else self.env.local_plans(state)
        mask = swarm_mdp.decision_mask(plan, self.env.cfg.own_cluster)
        return {a: mask[i] for i, a in enumerate(self.agents)}

    @property
    def name(self) -> str:
        return f"MARS-Swarm-{self.env.cfg.size}-k{self.num_agents}"

    @property
    def agent_classes(self) -> dict[str, list[str]]:
        return {"explorer": list(self.agents)}
