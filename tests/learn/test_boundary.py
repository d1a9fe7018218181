"""passing_boundary: bisection towards the edge of a passing region, from either side."""

from __future__ import annotations

import pytest

from nsrl.learn.boundary import passing_boundary


@pytest.mark.parametrize("failing, passing", [(0.0, 1.0), (1.0, 0.0)])
def test_it_ends_on_the_passing_side_of_the_boundary(failing, passing):
    edge = 0.3 if passing > failing else 0.7
    passes = (lambda v: v >= edge) if passing > failing else (lambda v: v <= edge)
    found = passing_boundary(passes, failing, passing, 10)
    assert passes(found) and abs(found - edge) <= 2 ** -10


def test_no_halvings_return_the_passing_value():
    assert passing_boundary(lambda v: v > 0.5, 0.0, 1.0, 0) == 1.0
