"""Contract checks shared by the benchmark tests (``tests/envs/test_<name>.py``).

Each check compiles as little as possible: one jitted function per check, batched with
``vmap``, because compiling dominates the cost of these tests.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs import Env

BATCH = 8


@functools.lru_cache(maxsize=None)
def _drawer(env: Env, split: str, n: int):
    @jax.jit
    def draw(key):
        kp, ki = jax.random.split(key)
        params = env.sample_params_batch(kp, split, n)
        return params, jax.vmap(env.init)(jax.random.split(ki, n), params)

    return draw


def episodes(env: Env, split: str, key: jax.Array, n: int = BATCH) -> tuple[dict, jax.Array]:
    """``n`` parameter draws of ``split`` and matching initial states (compiled once)."""
    return _drawer(env, split, n)(key)


def assert_splits_sample_within_ranges(env: Env, n: int = 64) -> None:
    """Every named parameter of every split lies in the split's range; ranges are used."""
    for split, ranges in env.splits.items():
        params = env.sample_params_batch(jax.random.PRNGKey(3), split, n)
        for name, (low, high) in ranges.items():
            values = np.asarray(params[name])
            assert values.shape == (n,), (split, name)
            assert np.all((values >= low - 1e-6) & (values <= high + 1e-6)), (split, name, values)
            if high > low:
                assert values.std() > 0.1 * (high - low) / np.sqrt(12.0), (split, name)


def assert_deterministic(env: Env, split: str) -> None:
    """Same key → identical episodes and steps; another key → different initial states."""
    p1, s1 = episodes(env, split, jax.random.PRNGKey(7))
    p2, s2 = episodes(env, split, jax.random.PRNGKey(7))
    _, s3 = episodes(env, split, jax.random.PRNGKey(8))
    for name in p1:
        np.testing.assert_array_equal(p1[name], p2[name])
    np.testing.assert_array_equal(s1, s2)
    assert not np.allclose(s1, s3)
    assert s1.shape == (BATCH, env.state_dim)


def rollout_loss(env: Env, action: jax.Array, dt: jax.Array, state: jax.Array, params: dict,
                 steps: int) -> jax.Array:
    """A smooth scalar of a short constant-action rollout (scanned, as learners do)."""

    def body(s, _):
        s = env.step(s, action, params, dt)
        return s, env.safety_error(s, params) + env.goal_error(s, params) + env.objective(s, params)

    final, costs = jax.lax.scan(body, state, None, length=steps)
    return jnp.sum(final) + jnp.sum(costs) + jnp.sum(env.features(final, params))


def assert_jit_vmap_grad(env: Env, split: str, action: jax.Array, steps: int = 5,
                         check_single: bool = True) -> tuple[jax.Array, jax.Array]:
    """``jit(vmap(value_and_grad))`` of :func:`rollout_loss` over a batch of episodes works:
    gradients with respect to the action and the step size are finite and not all zero and,
    with ``check_single``, batch element 2 equals a batch of that episode alone (a second
    compile). Returns the loss values and the action gradients."""
    params, states = episodes(env, split, jax.random.PRNGKey(0))
    dt = jnp.asarray(0.5 * (env.dt + env.max_dt) if env.max_dt > env.dt else env.dt, states.dtype)
    fn = jax.jit(jax.vmap(jax.value_and_grad(lambda a, h, s, p: rollout_loss(env, a, h, s, p, steps),
                                             argnums=(0, 1)), in_axes=(None, None, 0, 0)))
    values, (grad_action, grad_dt) = fn(action, dt, states, params)
    assert values.shape == (BATCH,)
    assert np.all(np.isfinite(values)) and np.all(np.isfinite(grad_action)) and np.all(np.isfinite(grad_dt))
    assert grad_action.shape == (BATCH,) + action.shape
    assert np.abs(np.asarray(grad_action)).max() > 0.0 and np.abs(np.asarray(grad_dt)).max() > 0.0
    if check_single:
        one = {k: v[2:3] for k, v in params.items()}
        value_one, _ = fn(action, dt, states[2:3], one)
        np.testing.assert_allclose(value_one[0], values[2], rtol=1e-5)
    return values, grad_action


def assert_step_is_pure(env: Env, split: str, action: jax.Array) -> None:
    """``step`` at the default dt equals ``step`` at ``env.dt``, and does not mutate inputs."""
    params, states = episodes(env, split, jax.random.PRNGKey(1), n=2)
    one = {k: v[0] for k, v in params.items()}
    before = np.asarray(states[0]).copy()
    step = jax.jit(env.step)
    a = step(states[0], action, one)
    b = step(states[0], action, one, env.dt)
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    np.testing.assert_array_equal(states[0], before)
    assert a.shape == (env.state_dim,)
    assert env.features(a, one).shape == (env.feature_dim,)
