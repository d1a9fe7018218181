"""Acrobot (reference §3.6): contract and cross-checks of the RK4 "book" dynamics.

Gymnasium's Acrobot-v1 uses one moment of inertia ``LINK_MOI`` for both links, the
benchmark I_i = m_i. With equal masses m and ``LINK_MOI`` = m the two coincide and are
compared directly (a continuous torque is applied through ``AVAIL_TORQUE``); unequal masses
are compared with an independent NumPy transcription of the reference equations integrated
by Gymnasium's own ``rk4``, ``wrap`` and ``bound``.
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
from gymnasium.envs.classic_control.acrobot import bound, rk4, wrap

from nsrl.envs import make

STEPS = 200


@pytest.fixture(scope="module")
def env():
    return make("acrobot")


def reference_derivatives(s: np.ndarray, m1: float, m2: float) -> tuple[float, ...]:
    """Reference §3.6 (Sutton & Barto "book" acrobot, l1 = 1, lc = 0.5, g = 9.8, I_i = m_i);
    ``s`` is (θ1, θ2, θ̇1, θ̇2, τ)."""
    t1, t2, w1, w2, tau = s
    lc = 0.5
    i1, i2 = m1, m2
    d1 = m1 * lc**2 + m2 * (1.0 + lc**2 + 2 * lc * math.cos(t2)) + i1 + i2
    d2 = m2 * (lc**2 + lc * math.cos(t2)) + i2
    phi2 = m2 * lc * 9.8 * math.cos(t1 + t2 - math.pi / 2)
    phi1 = (-m2 * lc * w2**2 * math.sin(t2) - 2 * m2 * lc * w2 * w1 * math.sin(t2)
            + (m1 * lc + m2) * 9.8 * math.cos(t1 - math.pi / 2) + phi2)
    a2 = (tau + d2 / d1 * phi1 - m2 * lc * w1**2 * math.sin(t2) - phi2) / (m2 * lc**2 + i2 - d2**2 / d1)
    return w1, w2, -(d2 * a2 + phi1) / d1, a2, 0.0


def reference_step(s: np.ndarray, a: float, m1: float, m2: float, dt: float) -> np.ndarray:
    new = rk4(lambda y: reference_derivatives(y, m1, m2), np.append(s, a / 5.0), [0, dt])
    return np.array([wrap(new[0], -math.pi, math.pi), wrap(new[1], -math.pi, math.pi),
                     bound(new[2], -4 * math.pi, 4 * math.pi), bound(new[3], -9 * math.pi, 9 * math.pi)])


def test_contract(env):
    assert_splits_sample_within_ranges(env)
    assert_deterministic(env, "test")
    assert_step_is_pure(env, "train", jnp.array([2.0]))
    assert_jit_vmap_grad(env, "train", jnp.array([2.0]))


def _run(env, masses, actions, start):
    params = {"m1": jnp.float64(masses[0]), "m2": jnp.float64(masses[1])}
    step = jax.jit(env.step)
    state, states = jnp.asarray(start), []
    for a in actions:
        state = step(state, jnp.array([a]), params)
        states.append(np.asarray(state))
    return np.stack(states)


def test_matches_gymnasium_with_equal_masses_for_200_random_torques(env):
    rng = np.random.default_rng(2)
    actions = rng.uniform(-5.0, 5.0, STEPS)
    start = rng.uniform(-0.04, 0.04, 4)
    mass = 0.7
    with jax.enable_x64(True):
        ours = _run(env, (mass, mass), actions, start)
    gym_env = gymnasium.make("Acrobot-v1").unwrapped
    gym_env.reset(seed=0)
    gym_env.LINK_MASS_1 = gym_env.LINK_MASS_2 = gym_env.LINK_MOI = mass
    gym_env.dt = env.dt
    gym_env.state = start.copy()
    for t, a in enumerate(actions):
        gym_env.AVAIL_TORQUE = [a / 5.0, 0.0, 0.0]
        gym_env.step(0)
        np.testing.assert_allclose(ours[t], gym_env.state, rtol=0, atol=1e-5)
    assert np.abs(ours[:, :2]).max() <= math.pi


def test_matches_reference_transcription_with_unequal_masses(env):
    rng = np.random.default_rng(3)
    actions = rng.uniform(-5.0, 5.0, STEPS)
    state = rng.uniform(-0.04, 0.04, 4)
    masses = (0.3, 1.7)
    with jax.enable_x64(True):
        ours = _run(env, masses, actions, state)
    for t, a in enumerate(actions):
        state = reference_step(state, a, *masses, env.dt)
        np.testing.assert_allclose(ours[t], state, rtol=0, atol=1e-5)


def test_goal_is_tip_height_one(env):
    params = {"m1": jnp.float32(1.0), "m2": jnp.float32(1.0)}
    assert float(env.goal_error(jnp.zeros(4), params)) == pytest.approx(3.0)  # hanging: tip at -2
    assert float(env.goal_error(jnp.array([math.pi, 0.0, 0.0, 0.0]), params)) == 0.0  # upright: tip at +2
    features = env.features(jnp.array([0.1, -0.2, 0.3, 0.4]), params)
    np.testing.assert_allclose(features, [0.5, -1.0, math.cos(0.1) + math.cos(-0.1), 0.3, 0.4], rtol=1e-6)
