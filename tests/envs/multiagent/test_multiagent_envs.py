"""The chapter-7 environments: sampling, dynamics, loss, masks, jit/vmap/grad."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsrl.envs.base import EnvError
from nsrl.envs.multiagent import make, names
from nsrl.envs.multiagent.base import box_formation, clip_norm
from nsrl.envs.multiagent.random_cross import start_centers
from nsrl.errors import UserInputError

FORMATION = ["random-cross", "random-grid"]


def test_registry_lists_every_task_and_rejects_unknown_names():
    assert names() == ["random-cross", "random-grid", "random-grid-noisy", "unlabeled-goals"]
    assert make("random-cross") is make("random-cross")
    with pytest.raises(UserInputError, match="unknown multi-agent environment"):
        make("random-crossing")


def test_original_constants():
    for name, horizon, rounds, d0, bptt in [("random-cross", 200, 1, 5, "episode"),
                                            ("random-grid", 200, 1, 2, "episode"),
                                            ("unlabeled-goals", 100, 2, 5, "step")]:
        env = make(name)
        assert (env.horizon, env.comm_defaults.rounds, env.comm_defaults.degree_bound,
                env.comm_defaults.bptt) == (horizon, rounds, d0, bptt)
        assert env.dt == 0.1 and env.max_speed == 2.0
    assert make("random-cross").noise_std == 0.05 and make("unlabeled-goals").noise_std == 0.0
    assert make("random-cross").test_settings == ("0", "1", "0,2", "0,1", "0,1,2", "0,1,2,3")
    assert make("random-grid").test_settings == ("rlu", "url", "ull", "rrd")
    assert make("random-grid-noisy").link_failure == 0.5


def test_box_formation_keeps_spacing_and_stays_in_the_box():
    points = np.asarray(box_formation(jax.random.PRNGKey(0), 10, jnp.array([3.0, -1.0]), 1.25, 0.5))
    assert np.all(np.abs(points - [3.0, -1.0]) <= 1.25)
    gaps = np.linalg.norm(points[:, None] - points[None], axis=-1) + np.eye(10) * 9
    assert gaps.min() >= 0.5


@pytest.mark.parametrize("setting,present", [("0", [0]), ("0,2", [0, 2]), ("1,3,0", [0, 1, 3])])
def test_cross_setting_places_groups_in_their_boxes(setting, present):
    env = make("random-cross")
    params = env.sample_params(jax.random.PRNGKey(1), setting)
    mask = np.asarray(params["agent_mask"])
    assert mask.sum() == 10 * len(present)
    centers = np.asarray(start_centers())
    start, goals = np.asarray(params["start"]), np.asarray(params["goals"])
    for g in range(4):
        block = slice(10 * g, 10 * g + 10)
        assert mask[block].all() == (g in present) and mask[block].any() == (g in present)
        assert np.all(np.abs(start[block] - centers[g]) <= 1.25 + 1e-6)
        assert np.all(np.abs(goals[block] + centers[g]) <= 1.25 + 1e-6)  # the opposite box
    np.testing.assert_allclose(centers, [[-7, 0], [0, -7], [7, 0], [0, 7]], atol=1e-5)


def test_cross_training_groups_follow_the_original_distribution():
    env = make("random-cross")
    present = np.asarray(jax.vmap(env.sample_setting)(jax.random.split(jax.random.PRNGKey(2), 4000)))
    assert present.any(axis=1).all()
    # one group for sure (uniform), each other one with probability 0.33
    np.testing.assert_allclose(present.mean(axis=0), 0.25 + 0.75 * 0.33, atol=0.03)


def test_grid_settings_and_training_distribution():
    env = make("random-grid")
    np.testing.assert_allclose(env.setting_array("rlu"), [[0, 0], [-14, 0], [14, 14]])
    np.testing.assert_allclose(env.setting_array("rrd"), [[0, 0], [14, 0], [14, -14]])
    goals = np.asarray(jax.vmap(env.sample_setting)(jax.random.split(jax.random.PRNGKey(3), 4000)))
    left_center = np.all(goals[:, 0] == 0, axis=1)
    right_center = np.all(goals[:, 2] == 0, axis=1)
    assert not np.any(left_center & right_center)
    # P(side to centre) = 0.5 less half of the 0.25 where both drew it
    assert abs(left_center.mean() - 0.375) < 0.03 and abs(right_center.mean() - 0.375) < 0.03
    assert abs((goals[:, 1, 0] < 0).mean() - 0.5) < 0.03
    assert set(np.unique(goals[:, 0, 1])) == {-14.0, 0.0, 14.0}


@pytest.mark.parametrize("name,setting", [("random-cross", "4"), ("random-cross", "a"),
                                          ("random-grid", "rll"), ("random-grid", "ulx"),
                                          ("random-grid", "ul"), ("unlabeled-goals", "x")])
def test_bad_settings_are_user_errors(name, setting):
    with pytest.raises(EnvError):
        make(name).sample_params(jax.random.PRNGKey(0), setting)


def test_formation_loss_matches_the_ramp_penalties():
    env = make("random-grid")
    params = env.sample_params(jax.random.PRNGKey(0), "rlu")
    # only agents 0, 1 (group 0) and 10 (group 1) are real
    params = dict(params, agent_mask=jnp.isin(jnp.arange(30), jnp.array([0, 1, 10])))
    state = params["goals"]
    state = state.at[1].set(state[0] + jnp.array([0.05, 0.0]))  # intra 5·(2 − 0.05/0.1) = 7.5
    state = state.at[10].set(state[0] + jnp.array([0.0, -1.0]))  # inter with agent 0: 25·(2 − 1/2)
    gap_1_10 = float(jnp.linalg.norm(state[10] - state[1]))
    parts = env.loss_components(state, jnp.zeros((30, 2)), state, params)
    assert float(parts["intra_collision"]) == pytest.approx(7.5, rel=1e-4)
    assert float(parts["inter_collision"]) == pytest.approx(37.5 + 25 * (2 - gap_1_10 / 2), rel=1e-4)
    expected_distance = float(jnp.linalg.norm(state[1] - params["goals"][1])
                              + jnp.linalg.norm(state[10] - params["goals"][10]))
    assert float(parts["distance"]) == pytest.approx(expected_distance, rel=1e-5)
    apart = state.at[10].set(state[0] + jnp.array([0.0, -4.5]))  # beyond 2 d_c: no penalty
    assert float(env.loss_components(apart, jnp.zeros((30, 2)), apart, params)["inter_collision"]) == 0.0
    total = env.loss(state, jnp.zeros((30, 2)), state, params)
    assert float(total) == pytest.approx(float(sum(parts.values())))


def test_speed_is_norm_clipped_and_padding_is_frozen():
    env = make("random-cross")
    params = env.sample_params(jax.random.PRNGKey(4), "0,2")
    state = env.init(params)
    action = jnp.tile(jnp.array([30.0, 40.0]), (40, 1))
    moved = env.step(state, action, params) - state
    real = np.asarray(params["agent_mask"])
    np.testing.assert_allclose(np.asarray(moved)[real], np.tile([0.12, 0.16], (20, 1)), atol=1e-5)
    assert np.all(np.asarray(moved)[~real] == 0)
    slow = jnp.full((40, 2), 0.5)
    np.testing.assert_allclose(clip_norm(slow, 2.0), slow)


@pytest.mark.parametrize("name", FORMATION)
def test_padded_agents_never_affect_real_agents(name):
    env = make(name)
    setting = "0,2" if name == "random-cross" else "rlu"
    params = env.sample_params(jax.random.PRNGKey(5), setting)
    if name == "random-grid":  # pad the mid group by hand: the mask alone decides
        params = dict(params, agent_mask=jnp.arange(30) // 10 != 1)
    real = params["agent_mask"]
    junk = jax.random.normal(jax.random.PRNGKey(6), (env.max_agents, 2)) * 3
    other = dict(params, start=jnp.where(real[:, None], params["start"], junk),
                 goals=jnp.where(real[:, None], params["goals"], -junk))
    action = jax.random.normal(jax.random.PRNGKey(7), (env.max_agents, 2)) * 3
    other_action = jnp.where(real[:, None], action, 10 * junk)
    for p, a in ((params, action), (other, other_action)):
        s = env.init(p)
        ns = env.step(s, a, p)
        results = (np.asarray(ns)[np.asarray(real)], float(env.loss(s, a, ns, p)),
                   np.asarray(env.observe(jax.random.PRNGKey(8), s, p).edge)[np.ix_(np.asarray(real), np.asarray(real))])
        if p is params:
            first = results
    np.testing.assert_array_equal(first[0], results[0])
    assert first[1] == results[1]
    np.testing.assert_array_equal(first[2], results[2])


def test_relative_observations_are_noisy_offsets():
    env = make("random-cross")
    params = env.sample_params(jax.random.PRNGKey(9), "0,1,2,3")
    state = env.init(params)
    obs = env.observe(jax.random.PRNGKey(10), state, params)
    exact = state[None, :, :] - state[:, None, :]
    noise = np.asarray(obs.edge - exact)
    assert 0.045 < noise.std() < 0.055 and abs(noise.mean()) < 0.005
    np.testing.assert_allclose(obs.node, params["goals"] - state)


def test_links_exclude_self_padding_and_fail_half_the_time():
    params = make("random-cross").sample_params(jax.random.PRNGKey(11), "0,2")
    links = np.asarray(make("random-cross").links(jax.random.PRNGKey(0), params))
    real = np.asarray(params["agent_mask"])
    assert links.sum() == 20 * 19 and not links.diagonal().any()
    assert not links[~real].any() and not links[:, ~real].any()
    noisy = make("random-grid-noisy")
    p = noisy.sample_params(jax.random.PRNGKey(12))
    many = np.asarray(jax.vmap(lambda k: noisy.links(k, p))(jax.random.split(jax.random.PRNGKey(13), 200)))
    assert not many[:, np.eye(30, dtype=bool)].any()
    assert abs(many.sum() / (200 * 30 * 29) - 0.5) < 0.01


def test_unlabeled_goals_observation_order_and_coverage_loss():
    env = make("unlabeled-goals")
    params = env.sample_params(jax.random.PRNGKey(14))
    start, goals = np.asarray(params["start"]), np.asarray(params["goals"])
    assert np.all(np.abs(start) <= 2.0) and np.all(np.abs(goals) <= 8.0)
    node = np.asarray(env.node_observation(params["start"], params))
    assert node.shape == (10, 22)
    np.testing.assert_allclose(node[:, :2], start)
    distances = np.linalg.norm(node[:, 2:].reshape(10, 10, 2), axis=-1)
    assert np.all(np.diff(distances, axis=1) >= 0)  # nearest first
    distinct = 50.0 * jnp.eye(10)  # every agent picks a different goal
    assert float(env.loss(params["start"], distinct, params["start"], params)) == pytest.approx(-10.0)
    same = jnp.tile(50.0 * jnp.eye(10)[3], (10, 1))
    assert float(env.loss(params["start"], same, params["start"], params)) == pytest.approx(-1.0, abs=1e-4)
    # moving toward goal 3 at full speed
    moved = env.step(params["start"], same, params) - params["start"]
    direction = goals[3] - start
    np.testing.assert_allclose(moved, 0.2 * direction / np.linalg.norm(direction, axis=1, keepdims=True), atol=1e-4)


def test_jit_vmap_grad_through_a_rollout():
    # (the teacher's tests differentiate through formation episodes)
    env = make("unlabeled-goals")

    def episode(actions, key):
        params = env.sample_params(key)

        def step(state, a):
            nxt = env.step(state, a, params)
            return nxt, env.loss(state, a, nxt, params)

        return jnp.sum(jax.lax.scan(step, env.init(params), actions)[1])

    actions = 0.1 * jnp.ones((20, env.max_agents, env.action_dim))
    keys = jax.random.split(jax.random.PRNGKey(15), 3)
    losses, grads = jax.jit(jax.vmap(jax.value_and_grad(episode), in_axes=(None, 0)))(actions, keys)
    assert losses.shape == (3,) and grads.shape == (3, *actions.shape)
    assert np.all(np.isfinite(np.asarray(grads))) and float(jnp.abs(grads).sum()) > 0
