"""E-step and M-step of the student's EM against hand-computed values (thesis eqs. 5.11–5.15)."""

import numpy as np
import pytest

from nsrl.learn.em import VARIANCE_FLOOR, ModeGaussians, e_step, fit_modes, init_modes, m_step


def test_e_step_matches_hand_computed_posterior():
    # One action dimension, two modes with means ±1, variance 1 (above the floor), equal priors.
    modes = ModeGaussians(np.array([[-1.0], [1.0]]), np.ones((2, 1)), np.array([0.5, 0.5]))
    resp = e_step(np.array([[0.0], [1.0]]), modes)
    # a = 0 is equidistant; a = 1: N(1;1,1)/(N(1;-1,1)+N(1;1,1)) = 1 / (1 + e^{-2}).
    assert resp[0] == pytest.approx([0.5, 0.5])
    assert resp[1, 1] == pytest.approx(1.0 / (1.0 + np.exp(-2.0)))
    assert resp.sum(axis=1) == pytest.approx([1.0, 1.0])


def test_e_step_floors_the_variance():
    tight = ModeGaussians(np.array([[0.0], [3.0]]), np.array([[1e-6], [1e-6]]), np.array([0.5, 0.5]))
    resp = e_step(np.array([[1.0]]), tight)
    # With the floor, log-odds = ((1-3)^2 - (1-0)^2) / (2 * 0.2) = 3 / 0.4.
    expected = 1.0 / (1.0 + np.exp(-3.0 / (2 * VARIANCE_FLOOR)))
    assert resp[0, 0] == pytest.approx(expected)


def test_m_step_is_the_weighted_closed_form():
    actions = np.array([[1.0, 2.0], [3.0, 6.0], [5.0, 0.0]])
    weights = np.array([1.0, 1.0, 2.0])
    resp = np.array([[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]])
    prev = ModeGaussians(np.zeros((2, 2)), np.ones((2, 2)), np.array([0.5, 0.5]))
    modes = m_step(actions, weights, resp, prev)
    # Mode 0: weights 1 and 0.5 on segments 0 and 1 -> mean (1*[1,2] + 0.5*[3,6]) / 1.5.
    assert modes.mean[0] == pytest.approx([2.5 / 1.5, 5.0 / 1.5])
    mean1 = (0.5 * np.array([3.0, 6.0]) + 2.0 * np.array([5.0, 0.0])) / 2.5
    assert modes.mean[1] == pytest.approx(mean1)
    var0 = (1.0 * (np.array([1.0, 2.0]) - modes.mean[0]) ** 2 + 0.5 * (np.array([3.0, 6.0]) - modes.mean[0]) ** 2) / 1.5
    assert modes.var[0] == pytest.approx(var0)
    assert modes.prior == pytest.approx([1.5 / 4.0, 2.5 / 4.0])


def test_empty_mode_keeps_its_parameters():
    prev = ModeGaussians(np.array([[7.0]]).repeat(2, 0), np.ones((2, 1)), np.array([0.5, 0.5]))
    modes = m_step(np.array([[1.0]]), np.array([1.0]), np.array([[1.0, 0.0]]), prev)
    assert modes.mean[1, 0] == 7.0


def test_fit_modes_separates_two_clusters():
    rng = np.random.default_rng(0)
    a = np.concatenate([rng.normal([4, 4], 0.2, (20, 2)), rng.normal([-4, 2], 0.2, (20, 2))])
    modes, resp = fit_modes(a, np.ones(40), 2, 3, rng)
    assert sorted(np.round(modes.mean[:, 0]).tolist()) == [-4.0, 4.0]
    assert (resp.max(axis=1) > 0.99).all()
    assert init_modes(a, np.ones(40), 3, rng).mean.shape == (3, 2)
