"""Gymnasium environments for the RL baselines, following the authors' RL design (thesis §6.2.1).

The RL baselines do not see the synthesis environment of :mod:`nsrl.envs.gym_adapter`: the
authors built separate gym environments (reference §3, "RL env" entries) whose control step,
observation, action range, reward and horizon differ per benchmark. Each :class:`RLTask`
below writes one of them *on top of* the nsrl JAX simulator (the dynamics, safety error and
goal error are the env's own), so that the success rule is the one of ``nsrl eval``: summed
safety error ≤ 0.05 and final goal error < 0.1, with the safety error summed over the RL
control steps, as in the authors' RL evaluation (reference §2.7).

===============  =================================================  ==============  ==============
benchmark        observation                                        action box      horizon train/test
===============  =================================================  ==============  ==============
car              (x, y, θ, d1, d2) now and one step before (10)    (v, w) ∈ [−5,5]  100 / 1000, dt 0.1
quad             (x, y, vx, vy, y−floor, ceiling−y, x_ceil, x_flr)  a_y ∈ [−5, 5]    500 / 2000, dt 0.1 / 0.05
quad_po          (x, y, vx, vy)                                     a_y ∈ [−5, 5]    500 / 2000, dt 0.1
pendulum         (cos θ, sin θ, θ̇), |θ̇| ≤ 8                         u ∈ [−2, 2]      200 / 50000, dt 0.05
cartpole         (x, v, θ, ω)                                       a ∈ [−1, 1]      250 / 15000, dt 0.02
acrobot          (cos θ1, sin θ1, cos θ2, sin θ2, θ̇1, θ̇2)           τ ∈ [−1, 1]      200 / 10000, dt 0.05
mountain_car     (p, v)                                             F ∈ [−1, 1]      300 / 10000, dt 1
swimmer          qpos[2:] ‖ qvel (10)                               torques [−1, 1]  5000 / 5000, dt 0.04
===============  =================================================  ==============  ==============

Rewards: car −(goal error with the x goal moved 0.1 further and the heading unweighted) − 10
whenever the step's safety error exceeds 0.02 (thesis §6.2.1, L = 10); quadcopters +1 per step,
terminated at a collision (safety error > 0.02); cartpole +1 per step, terminated beyond 12°;
pendulum, acrobot, mountain car and swimmer their Gymnasium rewards (pendulum
−(θ² + 0.1 θ̇² + 0.001 u²), acrobot −goal error, mountain car −(0.45 − p) per step and +100 at the
goal, swimmer forward velocity − 10⁻⁴‖u‖²). Every episode also ends once the env's goal
error falls below 0.01 (the executor's goal-reached rule).

Each step is one jitted JAX call; arrays become NumPy at the Gymnasium boundary. The same
pure functions, ``vmap``-ed, drive :func:`evaluate_policy`, which runs many episodes in
lock-step for fast 1000-episode evaluations.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import partial
from typing import Any, NamedTuple

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from nsrl.envs.base import (GOAL_REACHED_TOL, SUCCESS_GOAL_MAX, SUCCESS_SAFETY_MAX, Array, Env, EnvError,
                            Params, SplitSpec)
from nsrl.envs.registry import make

COLLISION_TOL = 0.02  # a step with safety error above this is a collision (reference §3.1, §3.2)
CAR_SAFETY_PENALTY = 10.0  # L in thesis §6.2.1


class RLTask:
    """The authors' RL view of one nsrl benchmark; subclasses override the hooks.

    All hooks are pure JAX functions of one episode (no batch axis).
    """

    env_name: str = ""
    dt_train: float = 0.1
    dt_test: float = 0.1
    horizon_train: int = 100
    horizon_test: int = 1000
    action_low: tuple[float, ...] = (-5.0,)
    action_high: tuple[float, ...] = (5.0,)
    #: observation = current and previous step's observation (the car, thesis §6.2.1)
    history: bool = False
    #: split ranges that the RL environments change (mountain car's training power)
    split_overrides: Mapping[str, Mapping[str, Any]] = {}

    @property
    def env(self) -> Env:
        return make(self.env_name)

    def ranges(self, split: SplitSpec) -> dict[str, tuple[float, float]]:
        """Parameter ranges of ``split`` under the RL design."""
        if isinstance(split, str):
            return self.env.resolve_split(split, self.split_overrides.get(split))
        return self.env.resolve_split(split)

    def dt(self, split: SplitSpec) -> float:
        return self.dt_test if split == "test" else self.dt_train

    def horizon(self, split: SplitSpec) -> int:
        return self.horizon_test if split == "test" else self.horizon_train

    # -- hooks ---------------------------------------------------------------------------
    def init(self, key: Array, params: Params) -> Array:
        return self.env.init(key, params)

    def physics(self, state: Array, action: Array, params: Params, dt: float) -> Array:
        """Advance one control step with the RL action (default: the raw nsrl action)."""
        return self.env.step(state, action, params, dt)

    def observe(self, state: Array, params: Params) -> Array:
        return self.env.features(state, params)

    def reward(self, state: Array, action: Array, params: Params, safety: Array, goal: Array) -> Array:
        return -goal

    def terminal(self, state: Array, params: Params, safety: Array, goal: Array) -> Array:
        """Extra termination besides the goal-reached rule."""
        return jnp.asarray(False)

    @property
    def obs_dim(self) -> int:
        env = self.env
        key = jax.random.PRNGKey(0)
        params = env.sample_params(key, self.ranges("train"))
        size = int(jax.eval_shape(lambda: self.observe(self.init(key, params), params)).shape[0])
        return 2 * size if self.history else size


# ----------------------------------------------------------------------------- benchmarks
class CarTask(RLTask):
    env_name = "car"
    dt_train = dt_test = 0.1
    horizon_train, horizon_test = 100, 1000
    action_low, action_high = (-5.0, -5.0), (5.0, 5.0)
    history = True

    def observe(self, state, params):
        f = self.env.features(state, params)
        return f.at[2].set(state[2])  # (x, y, θ, d1, d2): θ unscaled

    def reward(self, state, action, params, safety, goal):
        from nsrl.envs.car import GOAL_HEADING, GOAL_X, HEADING_TOL
        shaped = (jax.nn.relu(state[0] - (GOAL_X - 0.1))
                  + jax.nn.relu(jnp.abs(state[2] - GOAL_HEADING) - HEADING_TOL))
        return -shaped - CAR_SAFETY_PENALTY * (safety > COLLISION_TOL)


class _QuadTask(RLTask):
    dt_train, dt_test = 0.1, 0.05
    horizon_train, horizon_test = 500, 2000
    action_low, action_high = (-5.0,), (5.0,)

    def physics(self, state, action, params, dt):
        # The RL action is the vertical acceleration a_y itself; the env's modes are
        # P-controllers a_y = (vy − 0.4 a0)(0.4 a1), so gain 1 (a1 = 2.5) and a0 = (vy − a_y)/0.4.
        from nsrl.envs.quad import ACTION_SCALE, VY
        a_y = jnp.clip(action[0], -5.0, 5.0)
        raw = jnp.stack([(state[VY] - a_y) / ACTION_SCALE, 1.0 / ACTION_SCALE])
        return self.env.step(state, raw, params, dt)

    def reward(self, state, action, params, safety, goal):
        return jnp.ones(())

    def terminal(self, state, params, safety, goal):
        return safety > COLLISION_TOL


class QuadTask(_QuadTask):
    env_name = "quad"

    def observe(self, state, params):
        env = self.env
        y_floor, y_ceiling = env.near_bounds(state, params)
        to_ceiling, to_floor = env.distances_ahead(state, params)
        return jnp.stack([state[0], state[1], state[2], state[3], state[1] - y_floor, y_ceiling - state[1],
                          to_ceiling, to_floor])


class QuadPOTask(_QuadTask):
    env_name = "quad_po"
    dt_test = 0.1

    def observe(self, state, params):
        return state[:4]


class PendulumTask(RLTask):
    env_name = "pendulum"
    dt_train = dt_test = 0.05
    horizon_train, horizon_test = 200, 50_000
    action_low, action_high = (-2.0,), (2.0,)
    max_speed = 8.0

    def physics(self, state, action, params, dt):
        # Gymnasium's order: the new θ̇ (clipped at 8) moves θ (reference §3.4).
        from nsrl.envs.pendulum import TORQUE_SCALE
        new = self.env.step(state, action / TORQUE_SCALE, params, dt)
        theta_dot = jnp.clip(new[1], -self.max_speed, self.max_speed)
        return jnp.stack([state[0] + theta_dot * dt, theta_dot])

    def observe(self, state, params):
        return jnp.stack([jnp.cos(state[0]), jnp.sin(state[0]), state[1]])

    def reward(self, state, action, params, safety, goal):
        from nsrl.envs.pendulum import wrap_angle
        return -(wrap_angle(state[0]) ** 2 + 0.1 * state[1] ** 2 + 0.001 * action[0] ** 2)


class CartpoleTask(RLTask):
    env_name = "cartpole"
    dt_train = dt_test = 0.02
    horizon_train, horizon_test = 250, 15_000
    action_low, action_high = (-1.0,), (1.0,)
    max_angle = 12.0 * math.pi / 180.0

    def physics(self, state, action, params, dt):
        from nsrl.envs.cartpole import FORCE_SCALE
        return self.env.step(state, 10.0 * action / FORCE_SCALE, params, dt)  # F = 10 a

    def observe(self, state, params):
        return state[:4]

    def reward(self, state, action, params, safety, goal):
        return jnp.ones(())

    def terminal(self, state, params, safety, goal):
        return jnp.abs(state[2]) > self.max_angle


class AcrobotTask(RLTask):
    env_name = "acrobot"
    dt_train = dt_test = 0.05
    horizon_train, horizon_test = 200, 10_000
    action_low, action_high = (-1.0,), (1.0,)

    def physics(self, state, action, params, dt):
        from nsrl.envs.acrobot import TORQUE_SCALE
        return self.env.step(state, action / TORQUE_SCALE, params, dt)

    def observe(self, state, params):
        return jnp.stack([jnp.cos(state[0]), jnp.sin(state[0]), jnp.cos(state[1]), jnp.sin(state[1]),
                          state[2], state[3]])


class MountainCarTask(RLTask):
    env_name = "mountain_car"
    dt_train = dt_test = 1.0
    horizon_train, horizon_test = 300, 10_000
    action_low, action_high = (-1.0,), (1.0,)
    split_overrides = {"train": {"power": (5e-4, 15e-4)}}  # RL train range (reference §3.7)
    velocity_noise = 0.04

    def init(self, key, params):
        k_env, k_v = jax.random.split(key)
        state = self.env.init(k_env, params)
        return state.at[1].set(jax.random.uniform(k_v, (), minval=-self.velocity_noise,
                                                  maxval=self.velocity_noise))

    def physics(self, state, action, params, dt):
        from nsrl.envs.mountain_car import FORCE_SCALE
        return self.env.step(state, action / FORCE_SCALE, params, dt)

    def observe(self, state, params):
        return state

    def reward(self, state, action, params, safety, goal):
        from nsrl.envs.mountain_car import GOAL_POSITION
        return -(GOAL_POSITION - state[0]) + 100.0 * (state[0] >= GOAL_POSITION)


class SwimmerTask(RLTask):
    env_name = "swimmer"
    dt_train = dt_test = 0.04
    horizon_train = horizon_test = 5000
    action_low, action_high = (-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)
    split_overrides = {"train": {"distance": 10.0}}  # the RL goal is x > 10 on both splits

    def physics(self, state, action, params, dt):
        from nsrl.envs.swimmer import simulate
        ctrl = jnp.clip(action, -1.0, 1.0)  # raw torques
        return simulate(state, ctrl, params["link_length"], jnp.asarray(dt, state.dtype))

    def reward(self, state, action, params, safety, goal):
        from nsrl.envs.swimmer import VX
        return state[VX] - 1e-4 * jnp.sum(action**2)


TASKS: dict[str, RLTask] = {
    t.env_name: t for t in (CarTask(), QuadTask(), QuadPOTask(), PendulumTask(), CartpoleTask(),
                            AcrobotTask(), MountainCarTask(), SwimmerTask())
}


def task(name: str) -> RLTask:
    """The RL task of benchmark ``name``."""
    if name not in TASKS:
        raise EnvError(f"no RL environment for {name!r}; known: {', '.join(sorted(TASKS))}")
    return TASKS[name]


# ---------------------------------------------------------------------- functional core
class EpisodeState(NamedTuple):
    state: Array
    prev_obs: Array
    safety: Array  # summed safety error
    steps: Array


def _observation(t: RLTask, state: Array, prev: Array, params: Params) -> Array:
    obs = t.observe(state, params)
    return jnp.concatenate([obs, prev]) if t.history else obs


@partial(jax.jit, static_argnums=(0, 2))
def _reset(t: RLTask, key: Array, ranges_key: tuple) -> tuple[EpisodeState, Params, Array]:
    ranges = dict(ranges_key)
    kp, ki = jax.random.split(key)
    params = t.env.sample_params(kp, ranges)
    state = t.init(ki, params)
    obs = t.observe(state, params)
    ep = EpisodeState(state, obs, jnp.zeros((), state.dtype), jnp.zeros((), jnp.int32))
    return ep, params, _observation(t, state, obs, params)


def _step(t: RLTask, dt: float, ep: EpisodeState, action: Array, params: Params):
    low, high = jnp.asarray(t.action_low), jnp.asarray(t.action_high)
    action = jnp.clip(action, low, high)
    new = t.physics(ep.state, action, params, dt)
    safety = t.env.safety_error(new, params)
    goal = t.env.goal_error(new, params)
    obs_prev = t.observe(ep.state, params)
    obs = _observation(t, new, obs_prev, params)
    reward = t.reward(new, action, params, safety, goal)
    broken = ~jnp.all(jnp.isfinite(new))
    terminated = (goal < GOAL_REACHED_TOL) | t.terminal(new, params, safety, goal) | broken
    out = EpisodeState(new, obs_prev, ep.safety + safety, ep.steps + 1)
    return out, obs, reward, terminated, goal


_step_jit = jax.jit(_step, static_argnums=(0, 1))


def _ranges_key(ranges: Mapping[str, tuple[float, float]]) -> tuple:
    return tuple(sorted((k, (float(v[0]), float(v[1]))) for k, v in ranges.items()))


def is_success(safety: float | np.ndarray, goal: float | np.ndarray) -> np.ndarray:
    """The success rule of ``nsrl eval`` (reference §2.6)."""
    safety, goal = np.asarray(safety), np.asarray(goal)
    return np.isfinite(safety) & np.isfinite(goal) & (safety <= SUCCESS_SAFETY_MAX) & (goal < SUCCESS_GOAL_MAX)


# ------------------------------------------------------------------------- Gymnasium env
class RLGymEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """Gymnasium environment of benchmark ``name`` on ``split`` under the authors' RL design.

    ``split`` is ``"train"``, ``"test"`` or a mapping of parameter ranges (e.g.
    ``{"d": (11.5, 13.0)}``, with the training control step and horizon). ``horizon``
    overrides the split's episode length. ``info`` carries the summed safety error, the goal
    error and, at the end of an episode, ``is_success`` under the ``nsrl eval`` rule.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, name: str, split: SplitSpec = "train", horizon: int | None = None) -> None:
        self.task = task(name)
        self.split = split
        self._ranges = _ranges_key(self.task.ranges(split))
        self.dt = self.task.dt(split)
        self.horizon = int(horizon if horizon is not None else self.task.horizon(split))
        if self.horizon <= 0:
            raise EnvError(f"horizon must be positive, got {self.horizon}")
        self.observation_space = spaces.Box(-np.inf, np.inf, (self.task.obs_dim,), np.float32)
        self.action_space = spaces.Box(np.asarray(self.task.action_low, np.float32),
                                       np.asarray(self.task.action_high, np.float32))
        self._ep: EpisodeState | None = None
        self._params: Params = {}

    def reset(self, *, seed: int | None = None, options: Mapping[str, Any] | None = None):
        super().reset(seed=seed)
        key = jax.random.PRNGKey(int(self.np_random.integers(0, 2**31 - 1)))
        self._ep, self._params, obs = _reset(self.task, key, self._ranges)
        return np.asarray(obs, np.float32), {}

    def step(self, action):
        if self._ep is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        act = jnp.asarray(np.asarray(action, np.float32).reshape(self.action_space.shape))
        self._ep, packed = _packed_step(self.task, self.dt, self._ep, act, self._params)
        packed = np.asarray(packed)  # one device-to-host copy per step
        obs, (reward, terminated, goal, safety, steps) = packed[:-5], packed[-5:]
        terminated = bool(terminated)
        truncated = (not terminated) and int(steps) >= self.horizon
        info: dict[str, Any] = {"safety_error": float(safety), "goal_error": float(goal)}
        if terminated or truncated:
            info["is_success"] = bool(is_success(float(safety), float(goal)))
        return obs.astype(np.float32), float(reward), terminated, truncated, info


@partial(jax.jit, static_argnums=(0, 1))
def _packed_step(t: RLTask, dt: float, ep: EpisodeState, action: Array, params: Params):
    new, obs, reward, terminated, goal = _step(t, dt, ep, action, params)
    tail = jnp.stack([reward, terminated, goal, new.safety, new.steps]).astype(obs.dtype)
    return new, jnp.concatenate([obs, tail])


class VecCore:
    """``n`` episodes of one task stepped together in one jitted call, with auto-reset.

    The engine of the Stable-Baselines3 ``VecEnv`` in :mod:`nsrl.baselines.ppo`: the
    Gymnasium semantics of :class:`RLGymEnv` (same reset distribution, termination and
    truncation at the horizon), but one JAX dispatch per step for all episodes.
    """

    def __init__(self, name: str, n: int, split: SplitSpec = "train", seed: int = 0,
                 horizon: int | None = None) -> None:
        self.task = task(name)
        self.n = int(n)
        self.ranges = _ranges_key(self.task.ranges(split))
        self.dt = self.task.dt(split)
        self.horizon = int(horizon if horizon is not None else self.task.horizon(split))
        self.obs_dim = self.task.obs_dim
        self.action_low = np.asarray(self.task.action_low, np.float32)
        self.action_high = np.asarray(self.task.action_high, np.float32)
        self.key = jax.random.PRNGKey(seed)
        self._fn = _vec_step_fn(self.task, self.dt, self.ranges, self.horizon)
        self._reset_fn = jax.jit(jax.vmap(lambda k: _reset(self.task, k, self.ranges)))
        self.ep = self.params = None

    def reset(self) -> np.ndarray:
        self.key, sub = jax.random.split(self.key)
        self.ep, self.params, obs = self._reset_fn(jax.random.split(sub, self.n))
        return np.asarray(obs, np.float32)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, ...]:
        """Returns obs (after auto-reset), terminal obs, reward, terminated, truncated,
        summed safety and final goal error of the episodes that just ended."""
        self.key, sub = jax.random.split(self.key)
        self.ep, self.params, out = self._fn(self.ep, self.params, jnp.asarray(action, jnp.float32), sub)
        return tuple(np.asarray(o) for o in out)


def _vec_step_fn(t: RLTask, dt: float, ranges: tuple, horizon: int) -> Callable:
    def fn(ep, params, action, key):
        new, obs, reward, terminated, goal = jax.vmap(lambda e, a, p: _step(t, dt, e, a, p))(ep, action, params)
        truncated = ~terminated & (new.steps >= horizon)
        ended = terminated | truncated
        fresh, fresh_params, fresh_obs = jax.vmap(lambda k: _reset(t, k, ranges))(jax.random.split(key, action.shape[0]))
        pick = lambda a, b: jnp.where(ended.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)  # noqa: E731
        ep_out = jax.tree_util.tree_map(pick, fresh, new)
        params_out = jax.tree_util.tree_map(pick, fresh_params, params)
        return ep_out, params_out, (pick(fresh_obs, obs), obs, reward, terminated, truncated, new.safety, goal)
    return jax.jit(fn)


# ------------------------------------------------------------------- batched evaluation
@dataclass(frozen=True)
class RLEval:
    """Results of ``episodes`` lock-step episodes of a policy on one split."""

    env: str
    split: str
    episodes: int
    success: float
    mean_safety_error: float
    mean_final_goal_error: float  # G of thesis Fig. 6-5 (env's goal error at the end)
    mean_time_to_goal: float  # T_G: mean episode seconds over the episodes that ended at the goal
    goal_reached: float  # fraction of episodes whose final goal error is < 0.1
    mean_return: float

    def to_dict(self) -> dict[str, Any]:
        from dataclasses import asdict
        return asdict(self)


PolicyFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


def _evaluation_episodes(name: str, split: SplitSpec, episodes: int, seed: int,
                         horizon: int | None) -> tuple[RLTask, tuple, float, int, Array]:
    """The task, split ranges, step, step limit and per-episode keys of an evaluation."""
    if episodes <= 0:
        raise EnvError(f"the number of episodes must be positive, got {episodes}")
    t = task(name)
    limit = int(horizon if horizon is not None else t.horizon(split))
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    return t, _ranges_key(t.ranges(split)), t.dt(split), limit, keys


def evaluate_policy(name: str, policy: PolicyFn, split: SplitSpec = "train", episodes: int = 1000,
                    seed: int = 0, horizon: int | None = None) -> RLEval:
    """Run ``episodes`` episodes of ``split`` in lock-step and score them.

    ``policy(obs, episode_start)`` maps a batch of observations (``episodes × obs_dim``) and a
    Boolean batch marking the first step of each episode to a batch of actions; finished
    episodes are frozen (their actions ignored).
    """
    t, ranges, dt, limit, keys = _evaluation_episodes(name, split, episodes, seed, horizon)
    ep, params, obs = jax.vmap(lambda k: _reset(t, k, ranges))(keys)
    step = _batched_step(t, dt)
    done = np.zeros(episodes, bool)
    goal = np.full(episodes, np.inf)
    returns = np.zeros(episodes)
    length = np.zeros(episodes, int)
    start = np.ones(episodes, bool)
    obs_np = np.asarray(obs, np.float32)
    for i in range(limit):
        action = np.asarray(policy(obs_np, start), np.float32).reshape(episodes, -1)
        ep, obs, reward, terminated, g, = step(ep, jnp.asarray(action), params, jnp.asarray(done))
        reward, terminated, g = np.asarray(reward), np.asarray(terminated), np.asarray(g)
        live = ~done
        returns[live] += reward[live]
        goal[live] = g[live]
        length[live] = i + 1
        done = done | terminated
        start = np.zeros(episodes, bool)
        obs_np = np.asarray(obs, np.float32)
        if done.all():
            break
    return _score(name, split, dt, np.asarray(ep.safety, float), goal, returns, length)


JaxPolicyFn = Callable[[Any, Any, Array], tuple[Any, Array]]


def evaluate_jax_policy(name: str, apply: JaxPolicyFn, weights: Any, carry: Any, split: SplitSpec = "train",
                        episodes: int = 1000, seed: int = 0, horizon: int | None = None) -> RLEval:
    """:func:`evaluate_policy` for a policy written in JAX: the whole rollout in one jitted loop.

    ``apply(weights, carry, obs)`` maps the policy's batched recurrent state (any pytree with
    a leading episode axis; ``carry`` is its initial value) and a batch of observations to the
    new state and a batch of actions. Same episodes (for the same ``seed``), termination,
    freezing of finished episodes and scores as :func:`evaluate_policy`; the loop stops when
    every episode has ended. ``apply`` must be hashable (a module-level function).
    """
    t, ranges, dt, limit, keys = _evaluation_episodes(name, split, episodes, seed, horizon)
    ep, goal, returns, length = _jax_rollout(t, dt, ranges, apply, weights, carry, keys, jnp.asarray(limit))
    safety, goal = np.asarray(ep.safety, float), np.asarray(goal, float)
    return _score(name, split, dt, safety, goal, np.asarray(returns, float), np.asarray(length))


@partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _jax_rollout(t: RLTask, dt: float, ranges: tuple, apply: JaxPolicyFn, weights, carry, keys, limit):
    ep, params, obs = jax.vmap(lambda k: _reset(t, k, ranges))(keys)
    n = keys.shape[0]
    dtype = ep.safety.dtype
    vstep = jax.vmap(lambda e, a, p: _step(t, dt, e, a, p))

    def cond(c):
        i, _, _, _, done, *_ = c
        return (i < limit) & ~jnp.all(done)

    def body(c):
        i, ep, obs, pcarry, done, goal, returns, length = c
        pcarry, action = apply(weights, pcarry, obs.astype(jnp.float32))
        new, obs, reward, terminated, g = vstep(ep, action.astype(jnp.float32), params)
        keep = lambda a, b: jnp.where(done.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)  # noqa: E731
        new = jax.tree_util.tree_map(keep, ep, new)
        live = ~done
        returns = returns + jnp.where(live, reward, 0.0)
        goal = jnp.where(live, g, goal)
        length = jnp.where(live, i + 1, length)
        return i + 1, new, obs, pcarry, done | terminated, goal, returns, length

    init = (jnp.zeros((), jnp.int32), ep, obs, carry, jnp.zeros(n, bool), jnp.full(n, jnp.inf, dtype),
            jnp.zeros(n, dtype), jnp.zeros(n, jnp.int32))
    _, ep, _, _, _, goal, returns, length = jax.lax.while_loop(cond, body, init)
    return ep, goal, returns, length


def _score(name: str, split: SplitSpec, dt: float, safety: np.ndarray, goal: np.ndarray, returns: np.ndarray,
           length: np.ndarray) -> RLEval:
    success = is_success(safety, goal)
    reached = np.isfinite(goal) & (goal < SUCCESS_GOAL_MAX)
    return RLEval(
        env=name, split=split if isinstance(split, str) else _label(split), episodes=int(goal.shape[0]),
        success=float(success.mean()), mean_safety_error=float(np.mean(safety)),
        mean_final_goal_error=float(np.mean(goal)),
        mean_time_to_goal=float(np.mean(length[reached]) * dt) if reached.any() else float("nan"),
        goal_reached=float(reached.mean()), mean_return=float(returns.mean()),
    )


_BATCHED: dict[tuple[str, float], Callable] = {}


def _batched_step(t: RLTask, dt: float) -> Callable:
    key = (t.env_name, dt)
    if key not in _BATCHED:
        def step(ep, action, params, done):
            new, obs, reward, terminated, goal = jax.vmap(lambda e, a, p: _step(t, dt, e, a, p))(ep, action, params)
            keep = lambda a, b: jnp.where(done.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)  # noqa: E731
            new = jax.tree_util.tree_map(keep, ep, new)
            return new, obs, reward, terminated, goal
        _BATCHED[key] = jax.jit(step)
    return _BATCHED[key]


def _label(split: Mapping[str, Any]) -> str:
    parts = []
    for k, v in split.items():
        parts.append(f"{k}={v}" if isinstance(v, (int, float)) else f"{k}={v[0]}:{v[1]}")
    return ",".join(parts)
