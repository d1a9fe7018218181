"""Pendulum (reference §3.4): contract, and cross-checks against Gymnasium's Pendulum-v1.

Intended differences from Gymnasium, configured or checked explicitly: the synthesis
environment advances θ with the *old* θ̇ (Gymnasium uses the new one) and does not clip θ̇
(Gymnasium clips at 8; set to infinity here). So Gymnasium's θ̇ update is compared step by
step from our states, and the full 200-step trajectory against an independent NumPy
transcription of the reference equations.
"""

from __future__ import annotations

import math

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from env_contract import (assert_deterministic, assert_jit_vmap_grad, assert_splits_sample_within_ranges,
                          assert_step_is_pure)

from nsrl.envs import make

STEPS = 200


@pytest.fixture(scope="module")
def env():
    return make("pendulum")


def reference_step(theta: float, theta_dot: float, a: float, mass: float, dt: float) -> tuple[float, float]:
    """Reference §3.4: θ̇ ← θ̇ + (−3g/(2l)·sin(θ + π) + 3u/(m l²))·dt, θ ← θ + θ̇_old·dt."""
    u = min(max(0.4 * a, -2.0), 2.0)
    new_theta_dot = theta_dot + (-3.0 * 10.0 / 2.0 * math.sin(theta + math.pi) + 3.0 / mass * u) * dt
    return theta + theta_dot * dt, new_theta_dot


def test_contract(env):
    assert_splits_sample_within_ranges(env)
    assert_deterministic(env, "test")
    assert_step_is_pure(env, "train", jnp.array([3.0]))
    assert_jit_vmap_grad(env, "test", jnp.array([3.0]))


def test_matches_gymnasium_and_reference_for_200_random_actions(env):
    rng = np.random.default_rng(0)
    actions = rng.uniform(-5.0, 5.0, STEPS)
    mass = 2.7
    with jax.enable_x64(True):
        gym_env = gymnasium.make("Pendulum-v1", g=10.0).unwrapped
        gym_env.reset(seed=0)
        gym_env.m, gym_env.dt, gym_env.max_speed = mass, env.dt, np.inf
        step = jax.jit(env.step)
        params = {"mass": jnp.float64(mass)}
        state = jnp.array([math.pi + 0.03, -0.02])
        ref = (math.pi + 0.03, -0.02)
        for a in actions:
            gym_env.state = np.asarray(state, dtype=np.float64)
            gym_env.step(np.array([0.4 * a]))
            new = np.asarray(step(state, jnp.array([a]), params))
            # Same angular-velocity update; Gymnasium's angle uses the new velocity.
            np.testing.assert_allclose(new[1], gym_env.state[1], rtol=0, atol=1e-12)
            np.testing.assert_allclose(gym_env.state[0] - new[0], (new[1] - state[1]) * env.dt, atol=1e-12)
            ref = reference_step(*ref, a, mass, env.dt)
            state = jnp.asarray(new)
            np.testing.assert_allclose(new, ref, rtol=0, atol=1e-5)
    assert np.isfinite(np.asarray(state)).all()


def test_no_velocity_clip_and_torque_clip(env):
    params = {"mass": jnp.float32(1.0)}
    fast = env.step(jnp.array([0.0, 20.0]), jnp.array([0.0]), params)
    assert float(fast[1]) == pytest.approx(20.0)  # Gymnasium would clip to 8
    # Torque saturates at ±2 (raw action ±5): larger raw actions change nothing.
    at_limit = env.step(jnp.array([0.5, 0.0]), jnp.array([5.0]), params)
    beyond = env.step(jnp.array([0.5, 0.0]), jnp.array([50.0]), params)
    np.testing.assert_allclose(at_limit, beyond)


def test_goal_is_upright_within_tolerance_with_wrapping(env):
    params = {"mass": jnp.float32(1.0)}
    for theta, expected in [(0.0, 0.0), (0.04, 0.0), (2 * math.pi - 0.03, 0.0), (0.15, 0.1), (math.pi, math.pi - 0.05)]:
        got = float(env.goal_error(jnp.array([theta, 0.0]), params))
        assert got == pytest.approx(expected, abs=1e-5), theta
    assert float(env.safety_error(jnp.array([1.0, 5.0]), params)) == 0.0
