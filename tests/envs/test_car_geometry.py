"""Car safety, goal and features at hand-placed cars (reference §3.1).

Expected values are worked out by hand from the rule in the reference: safety circles of
radius 1.1 at the centre and ±0.9 along the heading, radius 0.2 at the 4 corners; against
the back car (x ∈ [0.1, 1.9], y ∈ [−2.5, 2.5]) only the left face x = 0.1 and the top face
y = 2.5 count, against the front car only the left face and the bottom face y = d − 2.5.
Per circle, face distance = coordinate gap − radius and penetration = relu(−max(faces));
the boundary term is how far the corners are beyond x = 2.5 or x = −5.

With θ = π/2 the car points along +y: corners are at (x ± 0.9, y ± 2.5) and the big
circles at (x, y), (x, y ± 0.9).
"""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from nsrl.envs import make

UP = math.pi / 2
D_FAR = 30.0  # front car far away, so only the back car can be hit
# Back car, car at (1, 3) pointing up:
#   circle (1, 3.0) r1.1:   left 0.1-1-1.1 = -2.0, top 3.0-2.5-1.1 = -0.6 -> 0.6
#   circle (1, 3.9) r1.1:   top 3.9-3.6 = +0.3                            -> 0
#   circle (1, 2.1) r1.1:   top 2.1-3.6 = -1.5                            -> 1.5
#   corner (1.9, 5.5) r0.2: top 5.5-2.7 = +2.8                            -> 0
#   corner (0.1, 5.5) r0.2: top +2.8                                      -> 0
#   corner (0.1, 0.5) r0.2: left 0.1-0.1-0.2 = -0.2, top 0.5-2.7 = -2.2   -> 0.2
#   corner (1.9, 0.5) r0.2: left -2.0, top -2.2                           -> 2.0
BACK_OVERLAP = 0.6 + 1.5 + 0.2 + 2.0


@pytest.fixture(scope="module")
def car():
    return make("car")


@pytest.fixture(scope="module")
def evaluate(car):
    """Jitted (safety, goal components, features) at a state and gap d."""

    @jax.jit
    def at(state, d):
        params = {"d": d}
        return (car.safety_error(state, params), car.goal_error_components(state, params),
                car.features(state, params))

    def call(x, y, theta, d):
        safety, goal, features = at(np.array([x, y, theta], np.float32), np.float32(d))
        return float(safety), np.asarray(goal), np.asarray(features)

    return call


def test_start_state_is_safe_with_the_bumper_gaps_as_clearances(evaluate):
    safety, goal, features = evaluate(1.0, 5.21, UP, 12.0)
    assert safety == 0.0
    np.testing.assert_allclose(goal, [1.8, 0.0], atol=1e-6)  # x − (−0.8), heading exact
    # d1 = (d − 2.5) − front bumper y (7.71); d2 = back bumper y (2.71) − 2.5
    np.testing.assert_allclose(features, [1.0, 5.21, 5 * UP, 12.0 - 2.5 - 7.71, 0.21], atol=1e-5)


def test_heading_error_is_weighted_beyond_the_tolerance(evaluate):
    _, goal, _ = evaluate(1.0, 5.21, UP + 0.2, 12.0)
    np.testing.assert_allclose(goal, [1.8, 5 * (0.2 - 0.05)], atol=1e-5)


def test_overlap_with_the_back_car(evaluate):
    safety, _, _ = evaluate(1.0, 3.0, UP, D_FAR)
    assert safety == pytest.approx(BACK_OVERLAP, abs=1e-5)


def test_overlap_with_the_front_car_mirrors_the_back_car(evaluate):
    # Car at y = d − 3: the mirror image of y = 3 against the back car, so the same depth.
    d = 12.0
    safety, _, features = evaluate(1.0, d - 3.0, UP, d)
    assert safety == pytest.approx(BACK_OVERLAP, abs=1e-5)
    assert features[3] < 0  # negative front clearance inside the front car


@pytest.mark.parametrize(("x", "expected"), [(-4.5, 0.4), (2.0, 0.4), (-4.0, 0.0)])
def test_road_boundary(evaluate, x, expected):
    # Mid-gap (y = 10, d = 20) keeps the circles clear of both parked cars; the corners at
    # x ± 0.9 cross x = −5 (by 0.4 at x = −4.5) or x = 2.5 (by 0.4 at x = 2.0).
    safety, _, _ = evaluate(x, 10.0, UP, 20.0)
    assert safety == pytest.approx(expected, abs=1e-5)


def test_goal_state_has_zero_goal_error(evaluate):
    safety, goal, _ = evaluate(-2.0, 10.0, UP + 0.04, 20.0)
    assert safety == 0.0
    np.testing.assert_array_equal(goal, [0.0, 0.0])


def test_only_the_two_faces_count(evaluate):
    # A car left of the parked lane (x = −1.5) at the back car's height is safe: the left
    # face gap 0.1 − (−1.5) − 1.1 = 0.5 > 0 for every big circle, 0.1 − (−0.6) − 0.2 > 0
    # for the corners, though it is "below" the top face.
    safety, _, _ = evaluate(-1.5, 0.0, UP, D_FAR)
    assert safety == 0.0
