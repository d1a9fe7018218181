"""random-grid with other numbers of agents per group (thesis §7.7.4, generalization)."""

import jax
import numpy as np
import pytest

from nsrl.envs.base import EnvError
from nsrl.envs.multiagent import make
from nsrl.envs.multiagent.random_grid import RandomGrid


def test_default_is_the_original_ten_per_group():
    env = make("random-grid")
    assert env.group_sizes == (10, 10, 10) and env.max_agents == 30
    params = env.sample_params(jax.random.PRNGKey(0), "rlu")
    assert np.asarray(params["agent_mask"]).all()
    np.testing.assert_array_equal(params["group"], np.repeat(np.arange(3), 10))


def test_unequal_groups_are_padded_to_the_largest_and_masked():
    env = RandomGrid(group_sizes=(2, 5, 3))
    assert env.max_agents == 15
    params = env.sample_params(jax.random.PRNGKey(1), "url")
    mask = np.asarray(params["agent_mask"])
    group = np.asarray(params["group"])
    assert params["start"].shape == (15, 2)
    assert [int(mask[group == g].sum()) for g in range(3)] == [2, 5, 3]
    # the real agents of each group are its first slots
    assert mask.reshape(3, 5).tolist()[0] == [True, True, False, False, False]
    # padded agents never move
    state = env.init(params)
    moved = env.step(state, np.ones((15, 2), np.float32), params)
    np.testing.assert_array_equal(np.asarray(moved)[~mask], np.asarray(state)[~mask])
    assert not np.allclose(np.asarray(moved)[mask], np.asarray(state)[mask])


@pytest.mark.parametrize("sizes", [0, (1, 2), (3, 0, 3), (2.5, 2, 2)])
def test_bad_group_sizes_are_rejected(sizes):
    with pytest.raises(EnvError, match="group_sizes"):
        RandomGrid(group_sizes=sizes)
