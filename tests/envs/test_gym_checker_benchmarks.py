"""Every control benchmark's Gymnasium adapter (``nsrl/Quad-v0``, ...) passes ``check_env``."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import nsrl.envs  # noqa: F401  (registers the gym ids)
from nsrl.envs import make

GYM_IDS = {
    "quad": "nsrl/Quad-v0",
    "quad_po": "nsrl/QuadPO-v0",
    "pendulum": "nsrl/Pendulum-v0",
    "cartpole": "nsrl/Cartpole-v0",
    "acrobot": "nsrl/Acrobot-v0",
    "mountain_car": "nsrl/MountainCar-v0",
    "swimmer": "nsrl/Swimmer-v0",
}


@pytest.mark.filterwarnings("ignore:.*(Box observation space|symmetric and normalized space).*:UserWarning")
@pytest.mark.parametrize("name", sorted(GYM_IDS))
def test_adapter_passes_the_gymnasium_checker(name):
    env = make(name)
    assert env.gym_id == GYM_IDS[name]
    gym_env = gymnasium.make(env.gym_id)
    check_env(gym_env.unwrapped, skip_render_check=True)
    assert gym_env.observation_space.shape == (env.feature_dim,)
    assert gym_env.action_space.shape == (env.action_dim,)
    obs, _ = gym_env.reset(seed=0, options={"split": "test"})
    obs2, reward, terminated, truncated, info = gym_env.step(np.zeros(env.action_dim, np.float32))
    assert obs.shape == obs2.shape == (env.feature_dim,) and np.isfinite(obs2).all()
    assert reward <= 0.0 and not truncated
