"""Quad (reference §3.2): contract, tunnel sampling, sensing and safety against plain-Python
transcriptions of the reference rules, and the finite-train / infinite-test convention."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from env_contract import (assert_deterministic, assert_jit_vmap_grad, assert_splits_sample_within_ranges,
                          assert_step_is_pure, episodes)

from nsrl.envs import EnvError, EvalCaps, make
from nsrl.envs.quad import MAX_SEGMENTS, SEGMENT_LENGTH, TURN_HIGH_RANGE, TURN_LOW_RANGE, X_OFFSET
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import evaluate_batch


@pytest.fixture(scope="module")
def env():
    return make("quad")


def segments(params, n):
    """(x0, x1, floor, ceiling) of the first n segments as Python floats."""
    return [(3.0 + i, 4.0 + i, float(params["floor"][i]), float(params["ceiling"][i])) for i in range(n)]


def reference_features(x, y, segs):
    """Reference §3.2 sensing, as loops over the segments."""
    y_floor, y_ceiling = 0.0, 12.0
    for x0, x1, lo, hi in segs:
        if x0 <= x + 0.6 and x <= x1:
            y_floor, y_ceiling = max(y_floor, lo), min(y_ceiling, hi)
    to_floor = to_ceiling = 10.0
    found_floor = found_ceiling = False
    for x0, x1, lo, hi in segs:
        if x <= x1 and x0 <= x + 10.0:
            if not found_floor and lo > y:
                to_floor, found_floor = max(x0 - x, 0.0), True
            if not found_ceiling and hi < y:
                to_ceiling, found_ceiling = max(x0 - x, 0.0), True
    return [x / 5.0, 5.0 * (y - y_floor), 5.0 * (y_ceiling - y), to_ceiling, to_floor], (y_floor, y_ceiling)


def reference_safety(x, y, segs):
    error = 3.0 * (max(0.0, -y) + max(0.0, y - 12.0))
    for x0, x1, lo, hi in segs:
        if x0 <= x <= x1:
            error += max(0.0, min(x - x0, x1 - x, lo - y)) + max(0.0, min(x - x0, x1 - x, y - hi))
    return error


def test_contract(env):
    assert_splits_sample_within_ranges(env)
    assert_deterministic(env, "test")
    assert_step_is_pure(env, "train", jnp.array([3.0, -4.0]))
    assert_jit_vmap_grad(env, "test", jnp.array([3.0, -4.0]))


def test_tunnel_follows_the_zigzag_rule(env):
    params, states = episodes(env, "test", jax.random.PRNGKey(5))
    floor, ceiling = np.asarray(params["floor"]), np.asarray(params["ceiling"])
    assert floor.shape == (8, MAX_SEGMENTS)
    np.testing.assert_allclose(ceiling - floor, 4.0, atol=1e-4)
    np.testing.assert_allclose(floor[:, 0], 1.8, atol=1e-6)
    np.testing.assert_allclose(np.abs(np.diff(floor, axis=1)), 0.8, atol=1e-4)
    rising = np.diff(floor, axis=1) > 0
    turned = rising[:, 1:] != rising[:, :-1]
    # A turn follows a floor at or below the low turn height or a ceiling at or above the high one.
    low_turns = turned & ~rising[:, :-1]
    high_turns = turned & rising[:, :-1]
    assert np.all(floor[:, 1:-1][low_turns] <= TURN_LOW_RANGE[1] + 1e-4)
    assert np.all(ceiling[:, 1:-1][high_turns] >= TURN_HIGH_RANGE[0] - 1e-4)
    assert floor.min() > TURN_LOW_RANGE[0] - 0.8 and ceiling.max() < TURN_HIGH_RANGE[1] + 0.8
    assert turned[:, :80].sum(axis=1).min() >= 4  # an 80-segment tunnel zig-zags several times
    assert not np.allclose(floor[0], floor[1])  # tunnels are random per episode
    np.testing.assert_allclose(states[:, 1], 3.8, atol=0.04 + 1e-6)  # start at the first gap's centre


def test_sensing_safety_and_objective_match_reference_loops(env):
    params, _ = episodes(env, "train", jax.random.PRNGKey(6), n=1)
    one = {k: v[0] for k, v in params.items()}
    segs = segments(one, 40)
    rng = np.random.default_rng(0)
    xs = rng.uniform(2.0, 48.0, 300)
    ys = rng.uniform(-1.0, 13.0, 300)
    states = jnp.stack([jnp.asarray(xs), jnp.asarray(ys), jnp.full(300, 2.0), jnp.zeros(300), jnp.zeros(300)], axis=1)
    features = np.asarray(jax.jit(jax.vmap(env.features, in_axes=(0, None)))(states, one))
    safety = np.asarray(jax.jit(jax.vmap(env.safety_error, in_axes=(0, None)))(states, one))
    objective = np.asarray(jax.jit(jax.vmap(env.objective, in_axes=(0, None)))(states, one))
    for i, (x, y) in enumerate(zip(xs.astype(np.float32), ys.astype(np.float32))):
        expected, (y_floor, y_ceiling) = reference_features(float(x), float(y), segs)
        np.testing.assert_allclose(features[i], expected, rtol=1e-5, atol=1e-4)
        assert safety[i] == pytest.approx(reference_safety(float(x), float(y), segs), abs=1e-4)
        assert objective[i] == pytest.approx(0.01 * abs(y - (y_floor + y_ceiling) / 2), abs=1e-6)
    assert (safety > 0).mean() > 0.2 and (safety == 0).mean() > 0.2  # both cases exercised


def test_proportional_controller_dynamics(env):
    params, _ = episodes(env, "train", jax.random.PRNGKey(0), n=1)
    one = {k: v[0] for k, v in params.items()}
    state = jnp.array([3.0, 3.8, 2.0, 1.0, 0.0])
    new = env.step(state, jnp.array([3.75, -4.93]), one, 0.05)
    accel = (1.0 - 0.4 * 3.75) * (0.4 * -4.93)
    np.testing.assert_allclose(new, [3.1, 3.85, 2.0, 1.0 + 0.05 * accel, 0.05], rtol=1e-6)


def test_finite_train_and_infinite_test(env):
    train, _ = episodes(env, "train", jax.random.PRNGKey(0), n=1)
    test, _ = episodes(env, "test", jax.random.PRNGKey(0), n=1)
    train, test = ({k: v[0] for k, v in p.items()} for p in (train, test))
    assert not bool(env.is_infinite(train)) and bool(env.is_infinite(test))
    at_43 = jnp.array([43.0, 5.0, 2.0, 0.0, 20.0])
    assert float(env.goal_error(at_43, train)) == 0.0
    # In a test episode the same state still has 80 segments and 41.5 - 20 s to go.
    np.testing.assert_allclose(env.goal_error_components(at_43, test), [40.0, 21.5], rtol=1e-6)


def test_executor_ignores_end_transitions_only_in_infinite_episodes(env):
    machine = StateMachine.from_dict({
        "format": "nsrl.statemachine/1", "env": "quad", "features": list(env.feature_names),
        "actions": list(env.action_names),
        "modes": [{"name": "level", "action": [0.0, -5.0]}],
        "transitions": [{"from": "start", "to": "level", "guard": {"feature": "0.2x", "op": ">=", "threshold": -1.0}},
                        {"from": "level", "to": "end", "guard": {"feature": "0.2x", "op": ">=", "threshold": 1.0}}],
    })
    caps = EvalCaps(max_switches=5, steps_per_mode=10_000, max_steps=2000)
    for split, infinite in (("train", False), ("test", True)):
        params, states = episodes(env, split, jax.random.PRNGKey(1), n=2)
        out = evaluate_batch(env, compile_machine(machine), params, states, caps)
        final_x = np.asarray(out.final_state[:, 0])
        if infinite:
            assert np.all(final_x > 20.0), final_x  # the end transition at x >= 5 was ignored
        else:
            assert np.all(final_x < 5.2), final_x


def test_segment_count_is_validated(env):
    with pytest.raises(EnvError, match="segments"):
        env.sample_params(jax.random.PRNGKey(0), {"segments": 500})


def test_clearance_shrinks_the_safe_gap_but_not_what_the_sensors_see(env):
    params = env.sample_params(jax.random.PRNGKey(0), "train")
    assert float(params["clearance"]) == 0.0  # both splits demand none
    demanding = env.sample_params(jax.random.PRNGKey(0), {"clearance": 0.5})
    np.testing.assert_array_equal(demanding["floor"], params["floor"])  # same tunnel draw
    floor, ceiling = float(params["floor"][2]), float(params["ceiling"][2])
    x = X_OFFSET + 2.5  # the middle of segment 2
    near_floor = jnp.asarray([x, floor + 0.3, 2.0, 0.0, 0.0])
    near_ceiling = jnp.asarray([x, ceiling - 0.3, 2.0, 0.0, 0.0])
    centre = jnp.asarray([x, 0.5 * (floor + ceiling), 2.0, 0.0, 0.0])
    for state in (near_floor, near_ceiling):
        assert float(env.safety_error(state, params)) == 0.0
        # 0.3 inside the demanded 0.5: the centre point penetrates the raised box by 0.2
        np.testing.assert_allclose(float(env.safety_error(state, demanding)), 0.2, atol=1e-5)
    assert float(env.safety_error(centre, demanding)) == 0.0
    np.testing.assert_array_equal(env.features(near_floor, demanding), env.features(near_floor, params))
    with pytest.raises(EnvError, match="clearance"):
        env.sample_params(jax.random.PRNGKey(0), {"clearance": 2.5})


def tunnel_geometry(count):
    """Start and end x of every padded segment, and the mask of the real ones."""
    index = jnp.arange(MAX_SEGMENTS)
    starts = X_OFFSET + SEGMENT_LENGTH * index
    return starts, starts + SEGMENT_LENGTH, index < count


def _all_segment_safety(env, state, params):
    """Safety over every padded segment: the formula before sensing was windowed."""
    x, y = state[0], state[1]
    starts, ends, real = tunnel_geometry(params["segments"])
    inside_x = jnp.minimum(x - starts, ends - x)
    below = jax.nn.relu(jnp.minimum(inside_x, params["floor"] - y))
    above = jax.nn.relu(jnp.minimum(inside_x, y - params["ceiling"]))
    world = jax.nn.relu(-y) + jax.nn.relu(y - 12.0)
    return jnp.sum(jnp.where(real, below + above, 0.0)) + 3.0 * world


def _all_segment_objective(env, state, params):
    """The objective's tunnel centre over every padded segment."""
    x, y = state[0], state[1]
    starts, ends, real = tunnel_geometry(params["segments"])
    near = real & (starts <= x + env.centre_window) & (x <= ends)
    lo = jnp.maximum(0.0, jnp.max(jnp.where(near, params["floor"], -jnp.inf)))
    hi = jnp.minimum(12.0, jnp.min(jnp.where(near, params["ceiling"], jnp.inf)))
    return 0.01 * jnp.abs(y - 0.5 * (lo + hi))


def _all_segment_distances(env, state, params):
    """The distance sensors over every padded segment."""
    x, y = state[0], state[1]
    starts, ends, real = tunnel_geometry(params["segments"])
    ahead = real & (x <= ends) & (starts <= x + 10.0)
    gap = jax.nn.relu(starts - x)
    return jnp.stack([jnp.min(jnp.where(ahead & (params["ceiling"] < y), gap, 10.0)),
                      jnp.min(jnp.where(ahead & (params["floor"] > y), gap, 10.0))])


@pytest.mark.parametrize("name", ["quad", "quad_po"])
def test_windowed_tunnel_terms_equal_the_all_segment_scan_with_gradients(name):
    # Segment boundaries, the noisy start below x = 3, and the region past the tunnel's end.
    env = make(name)
    params, _ = episodes(env, "test", jax.random.PRNGKey(3), n=1)
    one = {k: v[0] for k, v in params.items()}
    n_seg = int(one["segments"])
    rng = np.random.default_rng(1)
    xs = np.concatenate([np.arange(2.9, 3.0 + n_seg + 12.0, 0.5), rng.uniform(2.9, 3.0 + n_seg + 12.0, 200),
                         3.0 + np.arange(n_seg + 2) - 0.6, 3.0 + np.arange(n_seg + 2) - 1e-4])
    ys = rng.uniform(-0.5, 12.5, xs.size)
    states = jnp.stack([jnp.asarray(xs), jnp.asarray(ys), jnp.full(xs.size, 2.0), jnp.zeros(xs.size),
                        jnp.zeros(xs.size)], axis=1).astype(jnp.float32)
    pairs = [(env.safety_error, _all_segment_safety), (env.objective, _all_segment_objective)]
    for windowed, full in pairs:
        reference = partial(full, env)
        got, want = (np.asarray(jax.jit(jax.vmap(f, in_axes=(0, None)))(states, one)) for f in (windowed, reference))
        np.testing.assert_array_equal(got, want)
        g_got, g_want = (np.asarray(jax.jit(jax.vmap(jax.grad(f), in_axes=(0, None)))(states, one))
                         for f in (windowed, reference))
        np.testing.assert_array_equal(g_got, g_want)
    # The sensors (piecewise constant in the state, so no gradient to compare), near the end too.
    sensors = np.asarray(jax.jit(jax.vmap(lambda s, p: jnp.stack(env.distances_ahead(s, p)), in_axes=(0, None)))(
        states, one))
    np.testing.assert_array_equal(sensors, np.asarray(jax.jit(jax.vmap(partial(_all_segment_distances, env),
                                                                       in_axes=(0, None)))(states, one)))
    assert (sensors < 10.0).any() and (sensors == 10.0).any()
    assert (np.asarray(jax.vmap(env.safety_error, in_axes=(0, None))(states, one)) > 0).any()
