"""Gymnasium adapter: any nsrl environment as a ``gymnasium.Env``.

``gymnasium.make("nsrl/Car-v0")`` works after ``import nsrl.envs``, which registers every
environment whose class sets :attr:`nsrl.envs.base.Env.gym_id`. The adapter is generic, a
thin stateful shell around the env's pure functions:

* **observation** — the feature vector ``env.features(state, params)`` (what state-machine
  guards read), ``float32``, ``Box(-inf, inf, (feature_dim,))``;
* **action** — the raw policy output, ``Box(-5, 5, (action_dim,))``, clipped to the box; the
  env's ``step`` maps it to physical controls;
* **reward** — ``-(goal_error + safety_error)`` of the new state: a generic dense signal that
  is zero exactly at safe goal states. It is not the RL reward of the original benchmarks
  (reference §3.1 shapes the car's differently); RL-specific adapters belong to the
  baselines;
* **terminated** — the goal error of the new state is below 0.01, the goal-reached rule of
  :mod:`nsrl.rollout` (reference §2.8);
* **truncated** — by Gymnasium's ``TimeLimit`` wrapper, which ``gymnasium.make`` adds with the
  registered ``max_episode_steps`` (default 1000); ``gymnasium.make(id, max_episode_steps=N)``
  changes it;
* **reset** — ``reset(seed=..., options={"split": "test"})`` or
  ``options={"params": {"d": 11.2}}`` (both may be given; a params entry may also be a
  ``(low, high)`` range) draws the episode's parameters and initial state with a JAX key
  taken from the seeded ``np_random``, so equal seeds give equal episodes.
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
from collections.abc import Mapping
from functools import partial
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from nsrl.envs.base import GOAL_REACHED_TOL, Env, EnvError, SplitSpec
from nsrl.envs.registry import make, names, target

ACTION_BOUND = 5.0
DEFAULT_MAX_EPISODE_STEPS = 1000
RESET_OPTIONS = ("split", "params")


@partial(jax.jit, static_argnums=0)
def _start(env: Env, key: jax.Array, params: dict) -> tuple[jax.Array, jax.Array]:
    state = env.init(key, params)
    return state, env.features(state, params)


@partial(jax.jit, static_argnums=0)
def _advance(env: Env, state: jax.Array, action: jax.Array, params: dict) -> tuple[jax.Array, ...]:
    new = env.step(state, action, params)
    return new, env.features(new, params), env.safety_error(new, params), env.goal_error(new, params)


class NsrlGymEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """A Gymnasium view of the nsrl environment ``env`` (an instance or a registered name)."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, env: Env | str, split: SplitSpec = "train", render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise ValueError(f"render_mode {render_mode!r} is not supported (no render modes)")
        self.nsrl_env = make(env) if isinstance(env, str) else env
        self.split = split
        self.nsrl_env.resolve_split(split)  # fail now, not at the first reset
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.nsrl_env.feature_dim,), np.float32)
        self.action_space = spaces.Box(-ACTION_BOUND, ACTION_BOUND, (self.nsrl_env.action_dim,), np.float32)
        self._state: jax.Array | None = None
        self._params: dict[str, jax.Array] = {}

    @property
    def state(self) -> jax.Array | None:
        """The nsrl state of the current episode (``None`` before the first reset)."""
        return self._state

    @property
    def params(self) -> dict[str, jax.Array]:
        """The parameters drawn for the current episode."""
        return dict(self._params)

    def reset(self, *, seed: int | None = None,
              options: Mapping[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise EnvError(f"unknown reset option(s) {', '.join(map(repr, unknown))}; "
                           f"known: {', '.join(RESET_OPTIONS)}")
        overrides = options.get("params") or {}
        if not isinstance(overrides, Mapping):
            raise EnvError(f"reset option 'params': expected a mapping of parameter values, got {overrides!r}")
        ranges = self.nsrl_env.resolve_split(options.get("split", self.split), overrides)
        key = jax.random.PRNGKey(int(self.np_random.integers(0, 2**31 - 1)))
        param_key, init_key = jax.random.split(key)
        self._params = self.nsrl_env.sample_params(param_key, ranges)
        self._state, features = _start(self.nsrl_env, init_key, self._params)
        return np.asarray(features, np.float32), {"params": _to_numpy(self._params)}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._state is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        raw = np.asarray(action, np.float32)
        if raw.shape != self.action_space.shape:
            raise ValueError(f"expected an action of shape {self.action_space.shape}, got {raw.shape}")
        clipped = jnp.asarray(np.clip(raw, -ACTION_BOUND, ACTION_BOUND))
        self._state, features, safety, goal = _advance(self.nsrl_env, self._state, clipped, self._params)
        safety_error, goal_error = float(safety), float(goal)
        reward = -(goal_error + safety_error)
        terminated = goal_error < GOAL_REACHED_TOL
        info = {"safety_error": safety_error, "goal_error": goal_error}
        return np.asarray(features, np.float32), reward, terminated, False, info


def _to_numpy(params: Mapping[str, jax.Array]) -> dict[str, float | np.ndarray]:
    """Episode parameters for ``info``: floats for scalars, arrays for arrays (a tunnel)."""
    return {k: float(v) if np.ndim(v) == 0 else np.asarray(v) for k, v in params.items()}


def _declared_gym_id(source_path: str, cls: str) -> str | None:
    """The string literal assigned to ``gym_id`` in the body of class ``cls``, if any."""
    with open(source_path, encoding="utf-8") as source:
        tree = ast.parse(source.read(), filename=source_path)
    for node in tree.body:
        if isinstance(node, ast.ClassDef) and node.name == cls:
            for item in node.body:
                if isinstance(item, ast.Assign):
                    targets, value = item.targets, item.value
                elif isinstance(item, ast.AnnAssign) and item.value is not None:
                    targets, value = [item.target], item.value
                else:
                    continue
                if (any(isinstance(t, ast.Name) and t.id == "gym_id" for t in targets)
                        and isinstance(value, ast.Constant) and isinstance(value.value, str)):
                    return value.value
    return None


def gym_id_of(name: str) -> str:
    """The Gymnasium id declared by the env registered as ``name`` ("" when it has none).

    Nothing is constructed, and a ``"module:Class"`` entry is read from its source rather
    than imported when the class assigns ``gym_id`` a literal, so that ``import nsrl.envs``
    does not pay for every env's dependencies (MuJoCo and the like). A factory function,
    unlike a class, declares no id; a missing module declares none either (``make`` will
    report it).
    """
    registered = target(name)
    if isinstance(registered, type):
        return getattr(registered, "gym_id", "")
    if callable(registered):
        return ""
    module, cls = registered.split(":")
    found = importlib.util.find_spec(module)
    if found is None:
        return ""
    if found.origin is not None and found.origin.endswith(".py"):
        declared = _declared_gym_id(found.origin, cls)
        if declared is not None:
            return declared
    return getattr(getattr(importlib.import_module(module), cls), "gym_id", "")


def register_gym_envs(max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS) -> list[str]:
    """Register every nsrl env that declares a ``gym_id`` with Gymnasium; returns the new ids.

    Idempotent: ids already in Gymnasium's registry are left alone, so it can be called
    again after more environments are registered with :func:`nsrl.envs.register`.
    """
    added = []
    for name in names():
        gym_id = gym_id_of(name)
        if gym_id and gym_id not in gymnasium.registry:
            gymnasium.register(id=gym_id, entry_point=f"{__name__}:NsrlGymEnv",
                               kwargs={"env": name}, max_episode_steps=max_episode_steps)
            added.append(gym_id)
    return added
