"""The Arb back-end encloses every point: random points of random balls map inside the image."""

from __future__ import annotations

import math
import random

import pytest

from nsrl.verify.numbers import ARB, FLOAT, Box, arb_bounds, arb_from_bounds

UNARY = ["sin", "cos", "atan", "sqr", "abs", "relu"]


def _check(lo_hi, f_arb, f_float, rng, samples=40):
    enclosure = arb_bounds(f_arb(*[arb_from_bounds(lo, hi) for lo, hi in lo_hi]))
    for _ in range(samples):
        point = [rng.uniform(lo, hi) for lo, hi in lo_hi] if rng.random() < 0.8 else [rng.choice(b) for b in lo_hi]
        value = f_float(*point)
        assert enclosure[0] - 1e-12 <= value <= enclosure[1] + 1e-12, (lo_hi, point, value, enclosure)


@pytest.mark.parametrize("name", UNARY + ["tan"])
def test_unary_enclosures(name):
    rng = random.Random(name)
    for _ in range(200):
        centre = rng.uniform(-1.4, 1.4) if name == "tan" else rng.uniform(-6, 6)
        width = rng.choice((0.0, 1e-6, 0.01, 0.3, 2.0 if name != "tan" else 0.1))
        _check([(centre - width, centre + width)], getattr(ARB, name), getattr(FLOAT, name), rng)


def test_binary_and_piecewise_enclosures():
    rng = random.Random(1)
    for _ in range(300):
        a = sorted(rng.uniform(-3, 3) for _ in range(2))
        b = sorted(rng.uniform(-3, 3) for _ in range(2))
        c = sorted(rng.uniform(-1, 1) for _ in range(2))
        _check([a, b], ARB.maximum, FLOAT.maximum, rng)
        _check([a, b], ARB.minimum, FLOAT.minimum, rng)
        _check([a], lambda x: ARB.clip(x, -1.0, 0.5), lambda x: FLOAT.clip(x, -1.0, 0.5), rng)
        _check([c, a, b], ARB.select, FLOAT.select, rng)
        _check([[4 * a[0], 4 * a[1]]], lambda x: ARB.abs_wrapped(x, 2 * math.pi),
               lambda x: FLOAT.abs_wrapped(x, 2 * math.pi), rng)


def test_arb_bounds_round_outward_and_box_helpers():
    x = arb_from_bounds(0.1, 0.3)
    lo, hi = arb_bounds(x)
    assert lo <= 0.1 and hi >= 0.3
    box = Box(("a", "b"), (0.0, 1.0), (2.0, 1.0))
    low, high = box.split(0)
    assert low.high[0] == high.low[0] == 1.0 and low.volume(box) == pytest.approx(0.5)
    assert box.volume(box) == 1.0 and len(box.corners()) == 2 and not box.is_empty()
