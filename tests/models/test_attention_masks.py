"""Mask builders and communication-degree metrics."""

import jax.numpy as jnp
import numpy as np

from nsrl.models import communication_degrees, nearest_neighbours, top_k_selection


def test_nearest_neighbours_among_allowed_senders():
    positions = jnp.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0], [3.0, 0.0], [0.5, 0.0]])
    allowed = ~jnp.eye(5, dtype=bool)
    chosen = np.asarray(nearest_neighbours(positions, allowed, 2))
    assert set(np.flatnonzero(chosen[0])) == {4, 1}
    assert set(np.flatnonzero(chosen[3])) == {1, 4}
    blocked = allowed.at[0, 4].set(False)
    assert set(np.flatnonzero(np.asarray(nearest_neighbours(positions, blocked, 2))[0])) == {1, 2}


def test_top_k_never_selects_disallowed_entries_even_when_few_are_allowed():
    scores = jnp.arange(16.0).reshape(4, 4)
    allowed = jnp.zeros((4, 4), bool).at[0, 1].set(True)
    chosen = np.asarray(top_k_selection(scores, allowed, 3))
    assert chosen.sum() == 1 and chosen[0, 1]


def test_degrees_count_listeners_and_speakers_of_real_agents():
    attention = jnp.zeros((1, 4, 4))
    # receivers 0, 1, 2 all listen to sender 3; receiver 0 also to 1
    attention = attention.at[0, 0, 3].set(0.5).at[0, 0, 1].set(0.5).at[0, 1, 3].set(1).at[0, 2, 3].set(1)
    real = jnp.array([True, True, True, True])
    max_in, max_out = communication_degrees(attention, real)
    assert float(max_in) == 2 and float(max_out) == 3
    max_in, max_out = communication_degrees(attention, real.at[3].set(False))
    assert float(max_in) == 1 and float(max_out) == 1
    tiny = attention.at[0, 0, 1].set(1e-7)
    assert float(communication_degrees(tiny, real)[0]) == 1
