"""The environment contract on the car: jit, vmap and grad work; gradients are right.

The finite-difference check runs in float64 (``jax.enable_x64``). In float32 a central
difference of step h on this cost (~240, summed over 50 steps) has a rounding error of about
240 · 6e-8 / h, which against the smaller gradient component (~6) forces a tolerance of order
1e-3 whatever h is: too loose to catch a subtly wrong derivative. In float64 the two agree to
~1e-8 (checked at rtol 1e-6).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsrl.envs import make

FUNCTIONS = ("features", "safety_error", "goal_error")


@pytest.fixture(scope="module")
def car():
    return make("car")


@pytest.fixture(scope="module")
def episodes(car):
    """A batch of 8 test-split episodes: stacked params and initial states."""

    @jax.jit
    def draw(key):
        key_params, key_init = jax.random.split(key)
        params = car.sample_params_batch(key_params, "test", 8)
        return params, jax.vmap(car.init)(jax.random.split(key_init, 8), params)

    return draw(jax.random.PRNGKey(0))


def _one(params, i):
    return {k: v[i] for k, v in params.items()}


def test_init_and_params_follow_the_split(car, episodes):
    params, states = episodes
    assert states.shape == (8, car.state_dim)
    assert bool(jnp.all((params["d"] >= 11.0) & (params["d"] <= 12.0)))
    assert bool(jnp.all(jnp.abs(states[:, 0] - 1.0) <= 0.04))
    assert bool(jnp.all(jnp.abs(states[:, 2] - math.pi / 2) <= 0.04))


@pytest.mark.parametrize("name", FUNCTIONS)
def test_vmap_agrees_with_one_call_per_episode(car, episodes, name):
    # Eager (un-jitted) calls cost ~1 s each to dispatch op by op, so both sides are jitted.
    params, states = episodes
    fn = getattr(car, name)
    jitted = jax.jit(fn)
    one_by_one = np.stack([np.asarray(jitted(states[i], _one(params, i))) for i in range(8)])
    batched = jax.jit(jax.vmap(fn))(states, params)
    assert batched.shape == (8,) + one_by_one.shape[1:]
    assert bool(jnp.all(jnp.isfinite(batched)))
    np.testing.assert_allclose(batched, one_by_one, rtol=1e-6, atol=1e-7)


def test_step_jit_vmap_and_shape(car, episodes):
    params, states = episodes
    actions = jnp.tile(jnp.array([2.0, 3.0]), (8, 1))
    batched = jax.jit(jax.vmap(car.step))(states, actions, params)
    assert batched.shape == states.shape
    np.testing.assert_allclose(jax.jit(car.step)(states[3], actions[3], _one(params, 3)), batched[3], rtol=1e-6)
    # the state moves by at most |v|·dt per step
    assert float(jnp.max(jnp.linalg.norm(batched[:, :2] - states[:, :2], axis=1))) <= 2.0 * car.dt + 1e-6


@pytest.mark.parametrize("name", ("step",) + FUNCTIONS)
def test_grad_is_finite_and_nonzero(car, episodes, name):
    params, states = episodes
    # A state that touches the back car and points away from the goal, so every function
    # has a non-zero gradient there.
    state = jnp.array([0.9, 3.2, math.pi / 2 + 0.3])
    p = _one(params, 0)
    if name == "step":
        grad = jax.jit(jax.grad(lambda s: jnp.sum(car.step(s, jnp.array([1.0, 2.0]), p))))(state)
    else:
        grad = jax.jit(jax.grad(lambda s: jnp.sum(getattr(car, name)(s, p))))(state)
    assert grad.shape == state.shape
    assert bool(jnp.all(jnp.isfinite(grad)))
    assert float(jnp.max(jnp.abs(grad))) > 0.0


def _rollout_cost(car, action, params, steps=50):
    """Summed safety plus goal error along a constant-action rollout (a teacher-like cost)."""
    start = jnp.array([1.0, 5.21, math.pi / 2 + 0.02], dtype=action.dtype)

    def body(state, _):
        state = car.step(state, action, params)
        return state, car.safety_error(state, params) + car.goal_error(state, params)

    return jnp.sum(jax.lax.scan(body, start, None, length=steps)[1])


def test_rollout_gradient_matches_central_differences(car):
    with jax.enable_x64(True):
        params = {"d": jnp.asarray(11.5, jnp.float64)}
        # Reversing and steering right drives into the back car: safety and goal both count.
        action = jnp.array([-3.0, -2.0], jnp.float64)
        cost = jax.jit(lambda a: _rollout_cost(car, a, params))
        assert float(cost(action)) > 1.0  # the back car is hit, so the safety terms are live
        grad = np.asarray(jax.jit(jax.grad(lambda a: _rollout_cost(car, a, params)))(action))
        h = 1e-6
        offsets = h * np.eye(2)
        numeric = np.array([
            (float(cost(action + offsets[i])) - float(cost(action - offsets[i]))) / (2 * h)
            for i in range(2)
        ])
    assert np.all(np.abs(grad) > 1e-3)
    np.testing.assert_allclose(grad, numeric, rtol=1e-6, atol=1e-8)


def test_scan_rollout_is_batched_with_vmap(car, episodes):
    params, _ = episodes
    actions = jnp.array([[-3.0, -2.0], [2.0, 4.0]])
    cost = jax.jit(lambda a: _rollout_cost(car, a, _one(params, 0)))
    costs = jax.jit(jax.vmap(cost))(actions)
    assert costs.shape == (2,)
    np.testing.assert_allclose(costs, [cost(actions[0]), cost(actions[1])], rtol=1e-5)
