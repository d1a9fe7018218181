"""The RL environments of the baselines: the authors' observation, reward, horizon, success rule."""

from __future__ import annotations

import numpy as np
import pytest

from nsrl.baselines.rl_envs import TASKS, RLGymEnv, evaluate_policy, is_success, task
from nsrl.envs import EnvError


def test_every_benchmark_has_an_rl_task() -> None:
    assert set(TASKS) == {"car", "quad", "quad_po", "pendulum", "cartpole", "acrobot", "mountain_car", "swimmer"}
    with pytest.raises(EnvError):
        task("nope")


def test_car_observation_carries_the_previous_step() -> None:
    env = RLGymEnv("car", "train")
    assert env.observation_space.shape == (10,)
    assert env.horizon == 100 and RLGymEnv("car", "test").horizon == 1000
    obs, _ = env.reset(seed=3)
    np.testing.assert_allclose(obs[:5], obs[5:])  # no previous step yet
    assert abs(obs[2] - np.pi / 2) < 0.05  # θ unscaled (the guards' feature is 5θ)
    nxt, *_ = env.step(np.array([5.0, 0.0], np.float32))
    np.testing.assert_allclose(nxt[5:], obs[:5], rtol=1e-6)
    assert nxt[1] > obs[1]  # drove forward


def test_car_reward_has_the_collision_penalty() -> None:
    env = RLGymEnv("car", {"d": 12.0})
    env.reset(seed=0)
    rewards, infos = [], []
    for _ in range(6):  # straight ahead into the front car (1.79 m of bumper gap)
        _, r, terminated, truncated, info = env.step(np.array([5.0, 0.0], np.float32))
        rewards.append(r)
        infos.append(info)
    assert rewards[0] > -2.0  # safe: only the goal term
    assert min(rewards) < -10.0  # a step with safety error > 0.02 costs L = 10
    assert infos[-1]["safety_error"] > 0.05


def test_episode_truncates_at_the_horizon_and_reports_success() -> None:
    env = RLGymEnv("mountain_car", "train", horizon=5)
    env.reset(seed=1)
    for i in range(5):
        _, _, terminated, truncated, info = env.step(np.zeros(1, np.float32))
    assert truncated and not terminated
    assert info["is_success"] is False


def test_mountain_car_uses_the_rl_training_power_range() -> None:
    assert task("mountain_car").ranges("train")["power"] == (5e-4, 15e-4)
    assert task("mountain_car").ranges("test")["power"] == (3e-4, 5e-4)


def test_bang_bang_reaches_the_mountain_top() -> None:
    # The authors' reference controller: full force in the direction of the velocity.
    def policy(obs: np.ndarray, start: np.ndarray) -> np.ndarray:
        return np.where(obs[:, 1:2] >= 0, 1.0, -1.0)

    train = evaluate_policy("mountain_car", policy, "train", episodes=50, seed=0)
    idle = evaluate_policy("mountain_car", lambda o, s: np.zeros((len(o), 1)), "train", episodes=50, seed=0)
    assert train.success > 0.9 and train.goal_reached > 0.9
    assert 0 < train.mean_time_to_goal < 300
    assert idle.success == 0.0


def test_success_rule_matches_nsrl_eval() -> None:
    np.testing.assert_array_equal(is_success([0.05, 0.051, 0.0, np.nan], [0.0, 0.0, 0.1, 0.0]),
                                  [True, False, False, False])
