"""Each verification model restates its JAX simulator: same numbers on points, and the Arb
image of a box contains the model on random points of the box (float64 comparisons)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsrl.envs import make
from nsrl.verify.models import model_for, model_names
from nsrl.verify.numbers import ARB, FLOAT, arb_bounds, arb_from_bounds

# (state low, state high, action range, parameter ranges) for random tests
RANGES = {
    "car": ([-3.0, -1.0, 0.0], [2.0, 15.0, 3.2], 6.0, {"d": (10.0, 14.0)}),
    "pendulum": ([-7.0, -8.0], [7.0, 8.0], 6.0, {"mass": (1.0, 5.0)}),
    "mountain_car": ([-1.25, -0.08], [0.65, 0.08], 6.0, {"power": (3e-4, 1e-3)}),
    "cartpole": ([-3.0, -3.0, -0.5, -3.0, 0.0], [3.0, 3.0, 0.5, 3.0, 10.0], 6.0,
                 {"length": (0.5, 1.0), "duration": (5.0, 300.0), "angle_limit": (0.15, 0.21)}),
}


def _all_outputs(model, ops, state, action, params):
    out = list(model.step(ops, state, action, params, model.dt))
    features, margins = model.observe(ops, state, params)
    return out + list(features) + list(margins) + list(model.goal_components(ops, state, params))


@pytest.mark.parametrize("name", model_names())
def test_model_matches_simulator_on_points(name):
    env, model = make(name), model_for(name)
    assert model.state_names == env.state_names and model.feature_names == env.feature_names
    assert model.param_names == env.param_names and model.dt == env.dt
    low, high, amax, prange = RANGES[name]
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        for i in range(60):
            s = rng.uniform(low, high)
            if name == "mountain_car" and i % 4 == 0:  # exercise the left wall
                s[0], s[1] = -1.2 - rng.uniform(0, 0.01), -abs(s[1])
            a = rng.uniform(-amax, amax, env.action_dim)
            p = {k: rng.uniform(*v) for k, v in prange.items()}
            jp = {k: jnp.float64(v) for k, v in p.items()}
            js = jnp.asarray(s, jnp.float64)
            expected = np.concatenate([
                np.asarray(env.step(js, jnp.asarray(a, jnp.float64), jp)), np.asarray(env.features(js, jp)),
                [float(env.safety_error(js, jp))], np.asarray(env.goal_error_components(js, jp))])
            got_step = model.step(FLOAT, list(s), list(a), p, model.dt)
            got = np.concatenate([got_step, model.features(FLOAT, list(s), p),
                                  [model.safety_error(FLOAT, list(s), p)], model.goal_components(FLOAT, list(s), p)])
            np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
            # The point enclosure contains the simulator's float64 result.
            balls = _all_outputs(model, ARB, [ARB.const(v) for v in s], [ARB.const(v) for v in a],
                                 {k: ARB.const(v) for k, v in p.items()})
            floats = _all_outputs(model, FLOAT, list(s), list(a), p)
            for ball, value in zip(balls, floats):
                lo, hi = arb_bounds(ball)
                assert lo - 1e-12 <= value <= hi + 1e-12


@pytest.mark.parametrize("name", model_names())
def test_box_image_contains_random_points(name):
    model = model_for(name)
    low, high, amax, prange = RANGES[name]
    rng = np.random.default_rng(1)
    for _ in range(40):
        centre = rng.uniform(low, high)
        width = rng.choice([1e-4, 1e-2, 0.1]) * (np.asarray(high) - np.asarray(low))
        s_box = [(c - w / 2, c + w / 2) for c, w in zip(centre, width)]
        a = list(rng.uniform(-amax, amax, len(model.action_names)))
        p_box = {k: (lambda c, w: (c - w, c + w))(rng.uniform(*v), 0.01 * (v[1] - v[0])) for k, v in prange.items()}
        balls = _all_outputs(model, ARB, [arb_from_bounds(*b) for b in s_box], [ARB.const(v) for v in a],
                             {k: arb_from_bounds(*b) for k, b in p_box.items()})
        enclosures = [arb_bounds(b) for b in balls]
        for _ in range(30):
            s = [rng.uniform(*b) for b in s_box]
            p = {k: rng.uniform(*b) for k, b in p_box.items()}
            for (lo, hi), value in zip(enclosures, _all_outputs(model, FLOAT, s, a, p)):
                assert lo - 1e-9 <= value <= hi + 1e-9


def test_initial_boxes_follow_env_init():
    car = model_for("car")
    ranges = car.init_ranges()
    assert ranges["theta0"][0] == pytest.approx(math.pi / 2 - 0.04)
    with jax.enable_x64(True):
        env = make("car")
        states = jax.vmap(env.init, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(0), 200),
                                                       {"d": jnp.float64(11.5)})
    states = np.asarray(states)
    assert np.all(states[:, 0] >= ranges["x0"][0]) and np.all(states[:, 0] <= ranges["x0"][1])
    assert np.all(states[:, 2] >= ranges["theta0"][0]) and np.all(states[:, 2] <= ranges["theta0"][1])
    assert np.allclose(states[:, 1], car.initial_state(FLOAT, {"x0": 1.0, "theta0": 1.5}, {"d": 11.5})[1])
