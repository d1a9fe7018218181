"""The JAX export of PPO / RecurrentPPO actors agrees with Stable-Baselines3's own ``predict``."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("stable_baselines3", reason="the baselines extra is not installed: "
                    'pip install -e ".[baselines]" torch==2.13.0')
pytest.importorskip("sb3_contrib", reason="the baselines extra is not installed: "
                    'pip install -e ".[baselines]" torch==2.13.0')

import jax.numpy as jnp  # noqa: E402
import torch  # noqa: E402

from nsrl.baselines import jax_policy, ppo, rl_envs  # noqa: E402

CONFIG = {"learning_rate": 1e-3, "ent_coef": 0.0, "n_epochs": 3, "clip_range": 0.2, "nminibatches": 1}


@pytest.fixture(scope="module", params=[("ppo", "car"), ("ppo-lstm", "pendulum")])
def trained(request):
    algo, env_name = request.param
    model = ppo.train(algo, env_name, CONFIG, 128, seed=0)
    # sb3 initialises the action layer with gain 0.01 (actions ≈ 0); redraw it large so that
    # the comparison sees large actions and the clipping to the action box.
    torch.manual_seed(0)
    with torch.no_grad():
        model.policy.action_net.weight.normal_(0.0, 10.0)
        model.policy.action_net.bias.normal_(0.0, 1.0)
    return algo, env_name, model


def test_actions_match_predict(trained) -> None:
    algo, env_name, model = trained
    weights = jax_policy.export_policy(model)
    rng = np.random.default_rng(0)
    batch, dim = 5, model.observation_space.shape[0]
    carry, state = jax_policy.initial_carry(weights, batch), None
    clipped = 0
    for t in range(6):  # a short sequence: the LSTM state is carried across steps
        obs = rng.normal(scale=2.0, size=(batch, dim)).astype(np.float32)
        start = np.full(batch, t == 0)
        if algo == "ppo":
            expected = model.predict(obs, deterministic=True)[0]
        else:
            expected, state = model.predict(obs, state=state, episode_start=start, deterministic=True)
        carry, action = jax_policy.apply(weights, carry, jnp.asarray(obs))
        np.testing.assert_allclose(np.asarray(action), expected, rtol=1e-4, atol=1e-5)
        clipped += int(np.sum(np.isclose(np.abs(expected), model.action_space.high)))
    assert clipped > 0  # the clipping branch was exercised


def test_batched_evaluation_matches_predict_rollouts(trained) -> None:
    algo, env_name, model = trained
    weights = jax_policy.export_policy(model)
    n, horizon = 6, 40
    slow = rl_envs.evaluate_policy(env_name, ppo.policy_fn(model, algo), "train", n, seed=3, horizon=horizon)
    fast = rl_envs.evaluate_jax_policy(env_name, jax_policy.apply, weights, jax_policy.initial_carry(weights, n),
                                       "train", n, seed=3, horizon=horizon)
    assert fast.episodes == slow.episodes == n
    assert fast.success == slow.success and fast.goal_reached == slow.goal_reached
    for field in ("mean_safety_error", "mean_final_goal_error", "mean_return"):
        assert getattr(fast, field) == pytest.approx(getattr(slow, field), rel=1e-3, abs=1e-4), field
    assert np.isnan(fast.mean_time_to_goal) == np.isnan(slow.mean_time_to_goal)


def test_evaluate_defaults_to_the_batched_path(trained) -> None:
    algo, env_name, model = trained
    fast = ppo.evaluate(model, algo, env_name, "train", 4)
    slow = ppo.evaluate(model, algo, env_name, "train", 4, batched=False)
    assert fast.success == slow.success
    assert fast.mean_final_goal_error == pytest.approx(slow.mean_final_goal_error, rel=1e-3, abs=1e-4)


def test_unsupported_architecture_is_refused() -> None:
    class Fake:
        class policy:  # noqa: N801
            features_extractor = object()

    with pytest.raises(jax_policy.ExportError):
        jax_policy.export_policy(Fake())
