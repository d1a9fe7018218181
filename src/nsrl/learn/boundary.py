"""Bisection for where a property of a machine stops holding as one of its numbers moves.

The post-processing steps (:mod:`nsrl.learn.clearance`, :mod:`nsrl.learn.centering`) move one
guard threshold at a time and ask whether the machine still keeps its validation success.
"""

from __future__ import annotations

from collections.abc import Callable


def passing_boundary(passes: Callable[[float], bool], failing: float, passing: float, steps: int) -> float:
    """Bisection between a ``failing`` and a ``passing`` value (in either order): the passing
    value closest to the boundary after ``steps`` halvings."""
    for _ in range(steps):
        middle = 0.5 * (failing + passing)
        if passes(middle):
            passing = middle
        else:
            failing = middle
    return passing
