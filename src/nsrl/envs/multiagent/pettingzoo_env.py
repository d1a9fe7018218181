"""PettingZoo parallel-API adapter for the multi-agent benchmarks.

Wraps the pure functions of a :class:`~nsrl.envs.multiagent.base.MultiAgentEnv` in
PettingZoo's stateful :class:`pettingzoo.ParallelEnv` interface. Each real agent of an
episode is one PettingZoo agent (``agent_0`` … in slot order; padded slots are absent). An
agent's observation is a dict:

* ``node``: its own observation;
* ``relative``: its (noisy) observation of every slot, ``(max_agents, edge_dim)``;
* ``present``: which slots hold a real agent (1) or padding (0).

Every agent receives the shared team reward ``−L_t``; episodes end by truncation at the
task's horizon. ``reset(options={"setting": "0,2"})`` fixes the setting of an episode;
the default is the training distribution.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from nsrl.envs.base import Array, Params
from nsrl.envs.multiagent.base import MultiAgentEnv, Observation
from nsrl.envs.multiagent.registry import make


class ParallelAdapter(ParallelEnv):
    """A PettingZoo parallel environment over one multi-agent benchmark."""

    metadata = {"name": "nsrl_multiagent_v0", "render_modes": []}

    def __init__(self, env: MultiAgentEnv, setting: str | None = None) -> None:
        env.check_setting(setting)
        self.env = env
        self.setting = setting
        self.possible_agents = [f"agent_{i}" for i in range(env.max_agents)]
        self._slot = {agent: i for i, agent in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self.render_mode = None
        n = env.max_agents
        observation = spaces.Dict({
            "node": spaces.Box(-np.inf, np.inf, (env.node_dim,), np.float32),
            "relative": spaces.Box(-np.inf, np.inf, (n, env.edge_dim), np.float32),
            "present": spaces.MultiBinary(n),
        })
        if env.action_dim == 2:  # a velocity, norm-clipped to the speed limit
            action = spaces.Box(-env.max_speed, env.max_speed, (2,), np.float32)
        else:  # logits
            action = spaces.Box(-np.inf, np.inf, (env.action_dim,), np.float32)
        # One space object per agent, returned as is on every call (PettingZoo's rule).
        self._observation_spaces = {a: observation for a in self.possible_agents}
        self._action_spaces = {a: action for a in self.possible_agents}
        self._key: Array | None = None
        self._state: Array | None = None
        self._params: Params | None = None
        self._t = 0
        self._reset_fn, self._step_fn = _compiled(env)

    def observation_space(self, agent: str) -> spaces.Space:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_spaces[agent]

    # -- PettingZoo API -------------------------------------------------------------------
    def reset(self, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        if seed is not None:
            self._key = jax.random.PRNGKey(seed)
        elif self._key is None:
            self._key = jax.random.PRNGKey(np.random.SeedSequence().entropy % (2**32))
        setting = (options or {}).get("setting", self.setting)
        self.env.check_setting(setting)
        self._key, key = jax.random.split(self._key)
        self._state, self._params, obs = self._reset_fn(key, setting)
        self._t = 0
        present = np.asarray(self._params["agent_mask"])
        self.agents = [a for a, real in zip(self.possible_agents, present) if real]
        return self._observations(obs), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        if self._state is None or not self.agents:
            raise RuntimeError("call reset() before step()")
        action = np.zeros((self.env.max_agents, self.env.action_dim), np.float32)
        for agent, value in actions.items():
            action[self._slot[agent]] = np.asarray(value, np.float32)
        self._key, key = jax.random.split(self._key)
        self._state, loss, obs = self._step_fn(key, self._state, jnp.asarray(action), self._params)
        self._t += 1
        live = self.agents
        reward = -float(loss)
        done = self._t >= self.env.horizon
        observations = self._observations(obs)
        rewards = {a: reward for a in live}
        terminations = {a: False for a in live}
        truncations = {a: done for a in live}
        infos: dict[str, dict] = {a: {} for a in live}
        if done:
            self.agents = []
        return observations, rewards, terminations, truncations, infos

    def _observations(self, obs: Observation) -> dict[str, dict[str, np.ndarray]]:
        node = np.asarray(obs.node, np.float32)
        relative = np.asarray(obs.edge, np.float32)
        present = np.asarray(self._params["agent_mask"], np.int8)
        return {a: {"node": node[self._slot[a]], "relative": relative[self._slot[a]], "present": present}
                for a in self.agents}


@functools.lru_cache(maxsize=None)
def _compiled(env: MultiAgentEnv) -> tuple[Callable[..., Any], Callable[..., Any]]:
    """Jitted reset and step of one environment, shared by all its adapters."""

    def reset(key: Array, setting: str | None) -> tuple[Array, Params, Observation]:
        k_params, k_obs = jax.random.split(key)
        params = env.sample_params(k_params, setting)
        state = env.init(params)
        return state, params, env.observe(k_obs, state, params)

    def step(key: Array, state: Array, action: Array, params: Params) -> tuple[Array, Array, Observation]:
        next_state = env.step(state, action, params)
        loss = env.loss(state, action, next_state, params)
        return next_state, loss, env.observe(key, next_state, params)

    return jax.jit(reset, static_argnames="setting"), jax.jit(step)


def parallel_env(name: str, setting: str | None = None) -> ParallelAdapter:
    """The PettingZoo parallel environment of a registered multi-agent benchmark."""
    return ParallelAdapter(make(name), setting)
