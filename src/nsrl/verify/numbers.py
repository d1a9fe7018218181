"""Number back-ends: one model definition, evaluated on floats, NumPy arrays or intervals.

The verification models of :mod:`nsrl.verify.models` are written once against the small
vocabulary of an ``Ops`` object (``sin``, ``maximum``, ``clip``, ``select``...) plus Python's
arithmetic operators. The same function then runs

* on Python floats (:data:`FLOAT`) — the pure-Python simulator used to replay counterexamples;
* on NumPy arrays (:data:`NUMPY`) — batched adversarial simulation (falsification);
* on python-flint ``arb`` balls (:data:`ARB`) — rigorous enclosures for proofs.

Soundness of the interval back-end rests on Arb: every operation returns a ball that contains
the exact real result for every real input in the argument balls (outward rounding is Arb's
job, not ours). Python floats that enter an ``arb`` operation are converted exactly. The model
semantics that is *proved* is therefore the real-number evaluation of the model formulas with
the simulator's double-precision constants; the float32/float64 simulators differ from it only
by their own rounding, which counterexamples are required to clear by a margin.

Boxes (:class:`Box`) are kept as pairs of Python floats and rounded outward whenever an
``arb`` enclosure is turned back into bounds, so splitting, hulls and contraction are plain
float bookkeeping that never shrinks a set.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from flint import arb

Number = Any  # float | np.ndarray | arb


class FloatOps:
    """Python floats with the ``math`` module (the reference, pure-Python path)."""

    name = "float"
    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    tan = staticmethod(math.tan)
    atan = staticmethod(math.atan)
    sqrt = staticmethod(math.sqrt)

    @staticmethod
    def const(value: float) -> float:
        return float(value)

    @staticmethod
    def maximum(a: float, b: float) -> float:
        return a if a >= b else b

    @staticmethod
    def minimum(a: float, b: float) -> float:
        return a if a <= b else b

    @staticmethod
    def abs(a: float) -> float:
        return abs(a)

    @classmethod
    def relu(cls, a: float) -> float:
        return a if a > 0.0 else 0.0

    @classmethod
    def clip(cls, a: float, low: float, high: float) -> float:
        return low if a < low else high if a > high else a

    @staticmethod
    def select(condition: float, if_nonneg: float, otherwise: float) -> float:
        """``if_nonneg`` where ``condition ≥ 0``, else ``otherwise``."""
        return if_nonneg if condition >= 0.0 else otherwise

    @staticmethod
    def sqr(a: float) -> float:
        return a * a

    @staticmethod
    def abs_wrapped(a: float, period: float) -> float:
        """``|mod(a + period/2, period) − period/2|`` (an angle's distance from 0)."""
        half = 0.5 * period
        return abs(math.fmod(math.fmod(a + half, period) + period, period) - half)


class NumpyOps:
    """Element-wise NumPy arrays: many simulations in lock-step."""

    name = "numpy"
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    tan = staticmethod(np.tan)
    atan = staticmethod(np.arctan)
    sqrt = staticmethod(np.sqrt)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)
    abs = staticmethod(np.abs)

    @staticmethod
    def const(value: float) -> float:
        return float(value)

    @staticmethod
    def relu(a: np.ndarray) -> np.ndarray:
        return np.maximum(a, 0.0)

    @staticmethod
    def clip(a: np.ndarray, low: float, high: float) -> np.ndarray:
        return np.clip(a, low, high)

    @staticmethod
    def select(condition: np.ndarray, if_nonneg: np.ndarray, otherwise: np.ndarray) -> np.ndarray:
        return np.where(condition >= 0.0, if_nonneg, otherwise)

    @staticmethod
    def sqr(a: np.ndarray) -> np.ndarray:
        return a * a

    @staticmethod
    def abs_wrapped(a: np.ndarray, period: float) -> np.ndarray:
        half = 0.5 * period
        return np.abs(np.mod(a + half, period) - half)


def _arb(value: Number) -> arb:
    return value if isinstance(value, arb) else arb(value)


class ArbOps:
    """Rigorous ball arithmetic (python-flint ``arb``, 53-bit working precision)."""

    name = "arb"

    @staticmethod
    def const(value: float) -> arb:
        return arb(value)

    @staticmethod
    def sin(a: Number) -> arb:
        return _arb(a).sin()

    @staticmethod
    def cos(a: Number) -> arb:
        return _arb(a).cos()

    @staticmethod
    def tan(a: Number) -> arb:
        return _arb(a).tan()

    @staticmethod
    def atan(a: Number) -> arb:
        return _arb(a).atan()

    @staticmethod
    def sqrt(a: Number) -> arb:
        return _arb(a).sqrt()

    @staticmethod
    def maximum(a: Number, b: Number) -> arb:
        return _arb(a).max(_arb(b))

    @staticmethod
    def minimum(a: Number, b: Number) -> arb:
        return _arb(a).min(_arb(b))

    @staticmethod
    def abs(a: Number) -> arb:
        x = _arb(a)
        if x >= 0:
            return x
        if x <= 0:
            return -x
        # Arb's own |x| of a ball straddling 0 is symmetric about 0; [0, max|x|] is tighter.
        return _ZERO.union(x.upper()).union((-x).upper())

    @staticmethod
    def relu(a: Number) -> arb:
        return _arb(a).max(_ZERO)

    @staticmethod
    def clip(a: Number, low: float, high: float) -> arb:
        return _arb(a).max(arb(low)).min(arb(high))

    @staticmethod
    def select(condition: Number, if_nonneg: Number, otherwise: Number) -> arb:
        c = _arb(condition)
        if c >= 0:
            return _arb(if_nonneg)
        if c < 0:
            return _arb(otherwise)
        return _arb(if_nonneg).union(_arb(otherwise))

    @staticmethod
    def sqr(a: Number) -> arb:
        # From the endpoints: a ball product x·x (or python-flint's x**2, which can even be
        # NaN for a ball around 0) is not tight and not non-negative.
        x = _arb(a)
        low, high = x.lower(), x.upper()
        low_sq, high_sq = low * low, high * high
        if x >= 0 or x <= 0:
            return low_sq.union(high_sq)
        return _ZERO.union(low_sq).union(high_sq)

    @classmethod
    def abs_wrapped(cls, a: Number, period: float) -> arb:
        """``|mod(a + period/2, period) − period/2|``, evaluated piece by piece.

        Over a ball that crosses a wrap point the two sides map to opposite ends of
        ``[−period/2, period/2)``; taking ``|·|`` of each piece before the union keeps
        the enclosure tight (both ends are far from 0).
        """
        x = _arb(a) + 0.5 * period
        p = arb(period)
        k_low = (x.lower() / p).floor()
        k_high = (x.upper() / p).floor()
        if not (k_low.is_exact() and k_high.is_exact()):
            return arb(0).union(arb(0.5 * period))
        lo, hi = int(k_low.unique_fmpz()), int(k_high.unique_fmpz())
        if hi - lo > 1:
            return arb(0).union(arb(0.5 * period))
        half = arb(0.5 * period)
        if lo == hi:
            return cls.abs(x - lo * p - half)
        # Split at the wrap point (lo + 1)·period; each side is one affine piece.
        cut = (lo + 1) * p
        left = arb_from_bounds(arb_bounds(x)[0], arb_bounds(cut)[1]) - lo * p - half
        right = arb_from_bounds(arb_bounds(cut)[0], arb_bounds(x)[1]) - hi * p - half
        left_abs, right_abs = cls.abs(left), cls.abs(right)
        return left_abs.union(right_abs)


_ZERO = arb(0)

FLOAT = FloatOps()
NUMPY = NumpyOps()
ARB = ArbOps()


# ----------------------------------------------------------------------------- intervals
def arb_from_bounds(low: float, high: float) -> arb:
    """The ball enclosing the float interval ``[low, high]`` (exact endpoints)."""
    if low == high:
        return arb(low)
    return arb(low).union(arb(high))


def arb_bounds(value: Number) -> tuple[float, float]:
    """Float bounds ``(low, high)`` that enclose ``value``, rounded outward."""
    if not isinstance(value, arb):
        v = float(value)
        return v, v
    if not value.is_finite():
        return -math.inf, math.inf
    low = math.nextafter(float(value.lower()), -math.inf)
    high = math.nextafter(float(value.upper()), math.inf)
    return low, high


def certainly_nonneg(value: Number) -> bool:
    """``value ≥ 0`` for every point of the enclosure."""
    return bool(value >= 0)


def certainly_negative(value: Number) -> bool:
    """``value < 0`` for every point of the enclosure."""
    return bool(value < 0)


def certainly_positive(value: Number) -> bool:
    return bool(value > 0)


def certainly_nonpositive(value: Number) -> bool:
    return bool(value <= 0)


@dataclass(frozen=True)
class Box:
    """An axis-aligned box ``[low_i, high_i]`` over named dimensions (float bounds)."""

    names: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self) -> None:
        if not (len(self.names) == len(self.low) == len(self.high)):
            raise ValueError("Box: names, low and high must have the same length")

    @classmethod
    def from_ranges(cls, ranges: dict[str, tuple[float, float]]) -> "Box":
        names = tuple(ranges)
        return cls(names, tuple(float(ranges[n][0]) for n in names), tuple(float(ranges[n][1]) for n in names))

    @property
    def dim(self) -> int:
        return len(self.names)

    @property
    def widths(self) -> tuple[float, ...]:
        return tuple(h - l for l, h in zip(self.low, self.high))

    @property
    def center(self) -> tuple[float, ...]:
        return tuple(0.5 * (l + h) for l, h in zip(self.low, self.high))

    def is_empty(self) -> bool:
        return any(not (l <= h) for l, h in zip(self.low, self.high))

    def volume(self, reference: "Box | None" = None) -> float:
        """Product of widths; relative to ``reference`` (dimensions of zero reference width count as 1)."""
        vol = 1.0
        for i, w in enumerate(self.widths):
            if reference is None:
                vol *= w
            else:
                ref = reference.widths[i]
                vol *= (w / ref) if ref > 0 else 1.0
        return vol

    def as_dict(self) -> dict[str, tuple[float, float]]:
        return {n: (l, h) for n, l, h in zip(self.names, self.low, self.high)}

    def to_arb(self) -> list[arb]:
        return [arb_from_bounds(l, h) for l, h in zip(self.low, self.high)]

    def corners(self) -> list[tuple[float, ...]]:
        points: list[tuple[float, ...]] = [()]
        for l, h in zip(self.low, self.high):
            points = [p + (v,) for p in points for v in ((l, h) if h > l else (l,))]
        return points

    def split(self, axis: int) -> tuple["Box", "Box"]:
        """Bisect along ``axis``; the halves share the midpoint (their union is the box)."""
        mid = 0.5 * (self.low[axis] + self.high[axis])
        low_half = Box(self.names, self.low, self.high[:axis] + (mid,) + self.high[axis + 1:])
        high_half = Box(self.names, self.low[:axis] + (mid,) + self.low[axis + 1:], self.high)
        return low_half, high_half

    def replace(self, axis: int, low: float, high: float) -> "Box":
        return Box(self.names, self.low[:axis] + (low,) + self.low[axis + 1:],
                   self.high[:axis] + (high,) + self.high[axis + 1:])

    def contains(self, point: Sequence[float]) -> bool:
        return all(l <= p <= h for l, p, h in zip(self.low, point, self.high))

    def to_json(self) -> dict[str, list[float]]:
        return {n: [l, h] for n, l, h in zip(self.names, self.low, self.high)}


def hull_bounds(a: Sequence[tuple[float, float]], b: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """Component-wise interval hull of two bound lists."""
    return [(min(x[0], y[0]), max(x[1], y[1])) for x, y in zip(a, b)]


def bounds_of(values: Iterable[Number]) -> list[tuple[float, float]]:
    return [arb_bounds(v) for v in values]
