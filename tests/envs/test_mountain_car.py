"""Mountain car (reference §3.7): contract and Gymnasium MountainCarContinuous-v0 cross-check.

With Gymnasium's ``power`` set to the episode's engine power, raw action a ↦ Gymnasium
action a/5 and the base step dt = 1, the two simulators integrate the same equations.
Gymnasium stores its state in float32, so the 200-step comparison carries that rounding
(~4e-7 here) and is additionally checked step by step from our float64 states.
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
    return make("mountain_car")


def test_contract(env):
    assert_splits_sample_within_ranges(env)
    assert_deterministic(env, "train")
    assert_step_is_pure(env, "test", jnp.array([5.0]))
    assert_jit_vmap_grad(env, "train", jnp.array([5.0]))


@pytest.mark.parametrize("power", [4e-4, 9e-4])
def test_matches_gymnasium_for_200_random_actions(env, power):
    rng = np.random.default_rng(4)
    with jax.enable_x64(True):
        gym_env = gymnasium.make("MountainCarContinuous-v0").unwrapped
        gym_env.reset(seed=0)
        gym_env.power = power
        gym_env.state = np.array([-1.1, -0.03], dtype=np.float32)  # heading for the left wall
        state = jnp.asarray(gym_env.state, dtype=jnp.float64)
        params = {"power": jnp.float64(power)}
        step = jax.jit(env.step)
        hit_wall = False
        for a in rng.uniform(-5.0, 5.0, STEPS):  # within [-5, 5] Gymnasium's force clip is idle
            one_step = gymnasium.make("MountainCarContinuous-v0").unwrapped
            one_step.reset(seed=0)
            one_step.power, one_step.state = power, np.asarray(state)
            one_step.step(np.array([a / 5.0]))
            gym_env.step(np.array([a / 5.0]))
            state = step(state, jnp.array([a]), params)
            np.testing.assert_allclose(np.asarray(state), one_step.state, rtol=0, atol=1e-7)
            np.testing.assert_allclose(np.asarray(state), gym_env.state, rtol=0, atol=1e-5)
            hit_wall |= bool(state[0] <= -1.2)
        assert hit_wall, "the comparison should exercise the inelastic left wall"


def test_goal_and_speed_limit(env):
    params = {"power": jnp.float32(1e-3)}
    assert float(env.goal_error(jnp.array([0.45, 0.0]), params)) == 0.0
    assert float(env.goal_error(jnp.array([0.25, 0.0]), params)) == pytest.approx(1.0)
    fast = env.step(jnp.array([-0.9, 0.0699]), jnp.array([5.0]), params)
    assert float(fast[1]) == pytest.approx(0.07)
