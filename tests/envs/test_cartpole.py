"""Cartpole (reference §3.5): contract, Gymnasium CartPole-v1 cross-check, infinite goal.

Gymnasium's CartPole takes a discrete push of ±``force_mag``; setting ``force_mag`` to the
continuous force F = 2a before each step and pushing "right" applies exactly F, so with
``tau`` = 0.01 and the pole's half length set (``length`` and ``polemass_length``) the two
simulators integrate the same equations and must agree.
"""

from __future__ import annotations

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
    return make("cartpole")


def test_contract(env):
    assert_splits_sample_within_ranges(env)
    assert_deterministic(env, "train")
    assert_step_is_pure(env, "test", jnp.array([1.0]))
    assert_jit_vmap_grad(env, "train", jnp.array([1.0]))


@pytest.mark.filterwarnings("ignore:.*already returned terminated.*")
@pytest.mark.parametrize("length", [0.5, 1.0])
def test_matches_gymnasium_for_200_random_forces(env, length):
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        gym_env = gymnasium.make("CartPole-v1").unwrapped
        gym_env.reset(seed=0)
        gym_env.tau = env.dt
        gym_env.length = length
        gym_env.polemass_length = gym_env.masspole * length
        start = np.array([0.02, -0.03, 0.04, 0.01])
        gym_env.state = start.copy()
        params = {"length": jnp.float64(length), "duration": jnp.float64(300.0)}
        state = jnp.asarray(np.append(start, 0.0))
        step = jax.jit(env.step)
        for a in rng.uniform(-5.0, 5.0, STEPS):
            gym_env.force_mag = 2.0 * a
            gym_env.step(1)
            state = step(state, jnp.array([a]), params)
            np.testing.assert_allclose(np.asarray(state[:4]), gym_env.state, rtol=0, atol=1e-5)
        assert float(state[4]) == pytest.approx(STEPS * env.dt)


def test_force_saturates_at_10_newtons(env):
    params = {"length": jnp.float32(0.5), "duration": jnp.float32(5.0)}
    state = jnp.zeros(5)
    np.testing.assert_allclose(env.step(state, jnp.array([5.0]), params), env.step(state, jnp.array([9.0]), params))


def test_infinite_goal_is_time_left_and_safety_is_the_angle_limit(env):
    params = {"length": jnp.float32(0.5), "duration": jnp.float32(5.0)}
    assert env.infinite and bool(env.is_infinite(params))
    assert float(env.goal_error(jnp.array([0.0, 0.0, 0.0, 0.0, 1.5]), params)) == pytest.approx(3.5)
    assert float(env.goal_error(jnp.array([0.0, 0.0, 0.0, 0.0, 5.2]), params)) == 0.0
    assert float(env.safety_error(jnp.array([9.0, 3.0, 0.2, 0.0, 0.0]), params)) == 0.0  # no cart limit
    assert float(env.safety_error(jnp.array([0.0, 0.0, -0.26, 0.0, 0.0]), params)) == pytest.approx(0.05)


def test_the_angle_limit_is_an_episode_parameter(env):
    state = jnp.array([0.0, 0.0, 0.18, 0.0, 0.0])
    base = {"length": jnp.float32(0.5), "duration": jnp.float32(5.0)}
    assert float(env.safety_error(state, base)) == 0.0  # 0.21 rad without the parameter
    assert float(env.safety_error(state, {**base, "angle_limit": jnp.float32(0.21)})) == 0.0
    assert float(env.safety_error(state, {**base, "angle_limit": jnp.float32(0.16)})) == pytest.approx(0.02, abs=1e-6)
