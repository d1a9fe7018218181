"""Pendulum swing-up with mass generalization (thesis §6.1, Fig. 6-6, Fig. 6-19; reference §3.4).

A pendulum of length 1 starts hanging down (θ = π; θ = 0 is upright) and must be swung up to
within 0.05 rad of upright with a torque too weak to lift it directly. Training masses are
drawn from [1, 1.5], test masses from [1.5, 5]: heavier pendulums need more swings.

The dynamics are Gymnasium's ``Pendulum-v1`` equations with the synthesis environment's
differences (reference §3.4, §8 item 4): the angle is advanced with the *old* angular
velocity (explicit Euler) and the angular velocity is not clipped. Raw action ``a`` gives
torque ``u = 0.4 a`` clipped to [−2, 2].
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import jax
import jax.numpy as jnp

from nsrl.envs.base import Array, Env, EvalCaps, LearnDefaults, Params

GRAVITY = 10.0
LENGTH = 1.0
MAX_TORQUE = 2.0
TORQUE_SCALE = 0.4  # u = 0.4 a
GOAL_TOL = 0.05
INIT_NOISE = 0.04


def wrap_angle(theta: Array) -> Array:
    """``theta`` wrapped to [−π, π)."""
    return jnp.mod(theta + math.pi, 2.0 * math.pi) - math.pi


class Pendulum(Env):
    """State (θ, θ̇); parameter ``mass``; raw action ``a`` (torque 0.4·a)."""

    name = "pendulum"
    gym_id = "nsrl/Pendulum-v0"
    state_names = ("theta", "theta_dot")
    feature_names = ("theta", "theta_dot")
    action_names = ("torque",)
    dt = 0.01
    max_dt = 0.1 / 5.0  # dt_scale 5
    infinite = False
    splits: Mapping[str, Mapping[str, tuple[float, float]]] = {
        "train": {"mass": (1.0, 1.5)},
        "test": {"mass": (1.5, 5.0)},
    }
    # 100 mode switches, 100 steps · test_dt_scale 2 per mode, the authors' 10000-step cap.
    caps = EvalCaps(max_switches=100, steps_per_mode=200, max_steps=10_000)
    learn_defaults = LearnDefaults(
        num_modes=2, num_segments=6, steps_per_segment=60, guard_depth=2, time_weight=0.01
    )

    def init(self, key: Array, params: Params) -> Array:
        noise = jax.random.uniform(key, (2,), minval=-INIT_NOISE, maxval=INIT_NOISE)
        return noise + jnp.array([math.pi, 0.0], noise.dtype)

    def step(self, state: Array, action: Array, params: Params, dt: Array | float | None = None) -> Array:
        dt = self.dt if dt is None else dt
        theta, theta_dot = state[0], state[1]
        torque = jnp.clip(TORQUE_SCALE * action[0], -MAX_TORQUE, MAX_TORQUE)
        accel = (-3.0 * GRAVITY / (2.0 * LENGTH) * jnp.sin(theta + math.pi)
                 + 3.0 / (params["mass"] * LENGTH**2) * torque)
        return jnp.stack([theta + theta_dot * dt, theta_dot + accel * dt])

    def features(self, state: Array, params: Params) -> Array:
        return state

    def safety_error(self, state: Array, params: Params) -> Array:
        return jnp.zeros((), state.dtype)  # no safety property

    def goal_error_components(self, state: Array, params: Params) -> Array:
        return jax.nn.relu(jnp.abs(wrap_angle(state[0])) - GOAL_TOL)[None]
