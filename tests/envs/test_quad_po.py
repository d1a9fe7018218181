"""QuadPO (reference §3.3): contract, the fixed zig-zag tunnel, position-only features."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from env_contract import assert_deterministic, assert_jit_vmap_grad, assert_splits_sample_within_ranges, episodes

from nsrl.envs import make


@pytest.fixture(scope="module")
def env():
    return make("quad_po")


def reference_tunnel(n):
    """Reference §3.3: from (1, 5), ±0.8 per segment, turn when floor <= 0.5 or ceiling >= 10."""
    floor, ceiling, rising, out = 1.0, 5.0, True, []
    for _ in range(n):
        step = 0.8 if rising else -0.8
        floor, ceiling = floor + step, ceiling + step
        if floor <= 0.5 or ceiling >= 10.0:
            rising = not rising
        out.append((floor, ceiling))
    return np.array(out)


def test_contract(env):
    assert_splits_sample_within_ranges(env)
    assert_deterministic(env, "train")
    assert_jit_vmap_grad(env, "test", jnp.array([3.9, -2.8]))


def test_tunnel_is_the_fixed_zigzag(env):
    params, states = episodes(env, "test", jax.random.PRNGKey(0), n=2)
    floor, ceiling = np.asarray(params["floor"]), np.asarray(params["ceiling"])
    np.testing.assert_array_equal(floor[0], floor[1])  # the same tunnel in every episode
    expected = reference_tunnel(120)
    np.testing.assert_allclose(floor[0, :120], expected[:, 0], atol=1e-4)
    np.testing.assert_allclose(ceiling[0, :120], expected[:, 1], atol=1e-4)
    np.testing.assert_allclose([floor[0, :120].min(), floor[0, :120].max()], [0.2, 6.6], atol=1e-4)
    np.testing.assert_allclose([ceiling[0, :120].min(), ceiling[0, :120].max()], [4.2, 10.6], atol=1e-4)
    np.testing.assert_array_equal(params["segments"], [120.0, 120.0])


def test_features_are_position_only_and_objective_uses_a_wider_window(env):
    params, _ = episodes(env, "train", jax.random.PRNGKey(0), n=1)
    one = {k: v[0] for k, v in params.items()}
    state = jnp.array([10.3, 6.0, 2.0, 1.0, 0.0])
    np.testing.assert_allclose(env.features(state, one), [10.3 / 5.0, 6.0], rtol=1e-6)
    # Segments overlapping [10.3, 12.3] are 7, 8, 9 (x from 10 to 13).
    lows, highs = np.asarray(one["floor"])[7:10], np.asarray(one["ceiling"])[7:10]
    centre = 0.5 * (lows.max() + highs.min())
    assert float(env.objective(state, one)) == pytest.approx(0.01 * abs(6.0 - centre), abs=1e-6)
