"""The PettingZoo parallel-API adapter passes PettingZoo's own checker."""

import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from nsrl.envs.multiagent import make
from nsrl.envs.multiagent.pettingzoo_env import ParallelAdapter, parallel_env
from nsrl.envs.multiagent.unlabeled_goals import UnlabeledGoals
from nsrl.errors import UserInputError


class ShortUnlabeled(UnlabeledGoals):
    horizon = 15


def test_full_episodes_end_by_truncation():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the checker warns on inconsistent agent bookkeeping
        parallel_api_test(ParallelAdapter(ShortUnlabeled(name="short-unlabeled")), num_cycles=40)


def test_formation_with_every_group_present():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(parallel_env("random-cross", setting="0,1,2,3"), num_cycles=10)


def test_absent_groups_are_not_agents():
    env = parallel_env("random-cross", setting="0,2")
    obs, infos = env.reset(seed=1)
    assert env.agents == [f"agent_{i}" for i in list(range(10)) + list(range(20, 30))]
    assert set(obs) == set(env.agents) == set(infos)
    first = obs["agent_0"]
    assert first["node"].shape == (2,) and first["relative"].shape == (40, 2)
    np.testing.assert_array_equal(first["present"], np.repeat([1, 0, 1, 0], 10))
    assert env.observation_space("agent_0").contains(first)
    actions = {a: env.action_space(a).sample() for a in env.agents}
    obs, rewards, terminations, truncations, _ = env.step(actions)
    assert set(rewards) == set(env.agents) and len(set(rewards.values())) == 1  # shared reward
    assert not any(terminations.values()) and not any(truncations.values())
    again, _ = env.reset(seed=1)
    np.testing.assert_array_equal(again["agent_0"]["node"], first["node"])
    other, _ = env.reset(seed=1, options={"setting": "1"})
    assert env.agents == [f"agent_{i}" for i in range(10, 20)] and set(other) == set(env.agents)


def test_bad_setting_is_a_user_error():
    with pytest.raises(UserInputError):
        parallel_env("random-grid", setting="zzz")
    with pytest.raises(UserInputError):
        ParallelAdapter(make("random-grid")).reset(options={"setting": "rrl"})
