"""Zonotope (first-order, mean-value) enclosure of the closed loop, for long oscillating horizons.

Interval boxes lose the correlation between state components: a box that is rotated by the
dynamics is re-enclosed by a larger axis-aligned box at every step (the *wrapping effect*),
so over the hundreds of steps of a pendulum swing-up, a mountain-car swing or a balancing
cartpole the enclosures grow until they cover the state range. Here the set of states of a
symbolic state is a *zonotope*

    Z = { c + G ε : ε ∈ [−1, 1]^m }

over the vector ``y = (state, episode parameters)``. The first ``p`` columns of ``G`` belong
to the initial box's coordinates (symbols that contraction at guards may shrink); the
others carry accumulated error. One Euler step ``y' = f(y)`` of a mode with a constant
action is enclosed by the mean-value form

    f(y) ∈ f(c) + J(X) (y − c),    X = box hull of Z,                      (mean-value theorem)

where ``J(X)`` is an interval enclosure of the (generalised, Clarke) Jacobian of ``f`` over
``X``, computed by forward-mode differentiation in Arb ball arithmetic (:class:`Dual`). With
``y − c = G ε`` this gives ``Z' = c' + mid(J G) ε + diag(r) η`` with ``c' = mid f(c)`` and
``r_i`` the radii of row ``i`` of the ball matrix ``J·G`` plus that of ``f(c)_i``: the linear
part is carried exactly (no wrapping), only the second-order remainder becomes new error
generators. ``max_error_generators`` bounds their number by Girard's reduction (the least
significant error columns are replaced by their box hull). Every quantity is an Arb ball
or a float bound rounded outward, so ``Z'`` contains the image of ``Z``.

Modes whose action reads the features (affine actions) are not supported by this enclosure;
they stay with the box enclosure of :mod:`nsrl.verify.reach`. Nonsmooth steps are fine where
they are Lipschitz (``clip``, ``max``, ``abs``: the derivative enclosure is the hull of the
one-sided derivatives, which contains Clarke's generalised Jacobian); a ``select`` whose
condition is undecided over ``X`` (a discontinuity) makes the step fall back to the plain
interval image of the hull, which is always sound.

Guards, safety, goal and stopping are decided exactly as in the box enclosure, on the box
hull of ``Z`` (exact for the coordinate features of pendulum, mountain car and cartpole);
where a guard may or may not fire, each branch is contracted by shaving the initial-box
symbols ``ε_1..ε_p`` and re-centred so that its symbols range over ``[−1, 1]`` again. A
branch that partly reaches the goal is bisected along its initial symbols and the pieces
entirely at the goal are dropped. Branches are kept apart (a discrete-time switch one step
earlier or later lands one step of a different action away); with more than
``max_symbolic_states`` of them the propagation fails and the driver splits the initial box
(``merge=True`` merges instead, by Girard's convex-hull enclosure of two zonotopes).

Only the may-analysis (the proof) uses zonotopes; refutations under a fixed adversary stay
with the box must-analysis of :class:`~nsrl.verify.reach.Propagator`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from flint import arb

from nsrl.envs.base import GOAL_REACHED_TOL
from nsrl.verify.guards import STAY
from nsrl.verify.numbers import ARB, ArbOps, Box, Number, arb_from_bounds
from nsrl.verify.reach import FAILED, PROVED, Bounds2, Propagator, ReachResult, Strategy, shave


class _Unbounded(Exception):
    """An enclosure is not finite (the propagation then fails)."""


class NotSmooth(Exception):
    """The step is not Lipschitz over the box (an undecided ``select``): no Jacobian."""


# ----------------------------------------------------------------------------- Dual numbers
def _value(a: Number) -> arb:
    return a.v if isinstance(a, Dual) else (a if isinstance(a, arb) else arb(a))


class Dual:
    """A ball ``v`` with a ball gradient ``g`` (forward-mode derivatives over a box)."""

    __slots__ = ("v", "g")

    def __init__(self, v: arb, g: list[arb]) -> None:
        self.v = v
        self.g = g

    def _lift(self, other: Number) -> "Dual":
        if isinstance(other, Dual):
            return other
        return Dual(_value(other), [_ZERO] * len(self.g))

    def __add__(self, other: Number) -> "Dual":
        if isinstance(other, Dual):
            return Dual(self.v + other.v, [a + b for a, b in zip(self.g, other.g)])
        return Dual(self.v + other, self.g)

    __radd__ = __add__

    def __sub__(self, other: Number) -> "Dual":
        if isinstance(other, Dual):
            return Dual(self.v - other.v, [a - b for a, b in zip(self.g, other.g)])
        return Dual(self.v - other, self.g)

    def __rsub__(self, other: Number) -> "Dual":
        return Dual(other - self.v, [-a for a in self.g])

    def __neg__(self) -> "Dual":
        return Dual(-self.v, [-a for a in self.g])

    def __mul__(self, other: Number) -> "Dual":
        if isinstance(other, Dual):
            return Dual(self.v * other.v, [self.v * b + other.v * a for a, b in zip(self.g, other.g)])
        return Dual(self.v * other, [a * other for a in self.g])

    __rmul__ = __mul__

    def __truediv__(self, other: Number) -> "Dual":
        if isinstance(other, Dual):
            v = self.v / other.v
            return Dual(v, [(a - v * b) / other.v for a, b in zip(self.g, other.g)])
        return Dual(self.v / other, [a / other for a in self.g])

    def __rtruediv__(self, other: Number) -> "Dual":
        v = other / self.v
        return Dual(v, [-(v * a) / self.v for a in self.g])

    def __pow__(self, exponent: int) -> "Dual":
        if exponent == 2:
            return DUAL.sqr(self)
        raise NotImplementedError("Dual: only squares are supported")


_ZERO = arb(0)


def _chain(a: Number, value: arb, slope: arb) -> Number:
    """``φ(a)`` for a Dual ``a`` with ``φ(a.v) = value`` and ``φ' ∈ slope`` over ``a.v``."""
    if not isinstance(a, Dual):
        return value
    return Dual(value, [slope * g for g in a.g])


def _hull_lists(a: list[arb], b: list[arb]) -> list[arb]:
    return [x.union(y) for x, y in zip(a, b)]


class DualOps(ArbOps):
    """The ``Ops`` vocabulary on :class:`Dual` numbers (and plain balls, as constants)."""

    name = "dual"

    @staticmethod
    def sin(a: Number) -> Number:
        v = _value(a)
        return _chain(a, v.sin(), v.cos())

    @staticmethod
    def cos(a: Number) -> Number:
        v = _value(a)
        return _chain(a, v.cos(), -v.sin())

    @staticmethod
    def tan(a: Number) -> Number:
        v = _value(a)
        t = v.tan()
        return _chain(a, t, 1 + t * t)

    @staticmethod
    def atan(a: Number) -> Number:
        v = _value(a)
        return _chain(a, v.atan(), 1 / (1 + v * v))

    @staticmethod
    def sqrt(a: Number) -> Number:
        v = _value(a)
        s = v.sqrt()
        return _chain(a, s, 1 / (2 * s))

    @staticmethod
    def sqr(a: Number) -> Number:
        v = _value(a)
        return _chain(a, ArbOps.sqr(v), 2 * v)

    @staticmethod
    def maximum(a: Number, b: Number) -> Number:
        va, vb = _value(a), _value(b)
        if bool(va >= vb):
            return a
        if bool(vb >= va):
            return b
        if not isinstance(a, Dual) and not isinstance(b, Dual):
            return va.max(vb)
        da = a if isinstance(a, Dual) else b._lift(a)  # type: ignore[union-attr]
        db = b if isinstance(b, Dual) else a._lift(b)  # type: ignore[union-attr]
        # Where the two may cross, max is Lipschitz with slopes in the hull of both.
        return Dual(va.max(vb), _hull_lists(da.g, db.g))

    @staticmethod
    def minimum(a: Number, b: Number) -> Number:
        va, vb = _value(a), _value(b)
        if bool(va <= vb):
            return a
        if bool(vb <= va):
            return b
        if not isinstance(a, Dual) and not isinstance(b, Dual):
            return va.min(vb)
        da = a if isinstance(a, Dual) else b._lift(a)  # type: ignore[union-attr]
        db = b if isinstance(b, Dual) else a._lift(b)  # type: ignore[union-attr]
        return Dual(va.min(vb), _hull_lists(da.g, db.g))

    @classmethod
    def abs(cls, a: Number) -> Number:
        v = _value(a)
        if bool(v >= 0):
            return a
        if bool(v <= 0):
            return -a
        if not isinstance(a, Dual):
            return ArbOps.abs(v)
        return Dual(ArbOps.abs(v), [g.union(-g) for g in a.g])

    @classmethod
    def relu(cls, a: Number) -> Number:
        return cls.maximum(a, _ZERO)

    @classmethod
    def clip(cls, a: Number, low: float, high: float) -> Number:
        return cls.minimum(cls.maximum(a, arb(low)), arb(high))

    @staticmethod
    def select(condition: Number, if_nonneg: Number, otherwise: Number) -> Number:
        c = _value(condition)
        if bool(c >= 0):
            return if_nonneg
        if bool(c < 0):
            return otherwise
        raise NotSmooth("select with an undecided condition")

    @staticmethod
    def abs_wrapped(a: Number, period: float) -> Number:
        raise NotSmooth("abs_wrapped is not differentiated")


DUAL = DualOps()


# ----------------------------------------------------------------------------- zonotopes
def _up(x: float) -> float:
    return math.nextafter(x, math.inf)


def _ball_bounds(b: arb) -> tuple[float, float]:
    """``(mid, rad)`` as floats with ``b ⊆ [mid − rad, mid + rad]`` (``rad`` rounded up)."""
    if not b.is_finite():
        return 0.0, math.inf
    m = b.mid()
    mid = float(m)
    # |b − mid| ≤ rad(b) + |mid(b) − mid| (the float conversion of the midpoint may round).
    rad = _up(_up(float(b.rad())) + _up(abs(float(m - mid))))
    return mid, rad


# Unit roundoff of float64 and a factor that covers the relative rounding error of the
# error bounds themselves (sums of k non-negative terms: (k − 1)·u relative, k ≪ 10⁴ here).
_U = 2.0 ** -53
_INFLATE = 1.0 + 1e-12
_TINY = 1e-300  # absolute slack per bound: covers underflow to subnormals


def _gamma(k: int) -> float:
    """Higham's γ_k = k·u / (1 − k·u): |fl(Σ_{i≤k} x_i y_i) − Σ x_i y_i| ≤ γ_k Σ |x_i y_i|."""
    return k * _U / (1.0 - k * _U)


def _bound(values: np.ndarray) -> np.ndarray:
    """Round a non-negative error bound computed in floats up to a sure upper bound
    (NaN, from ``0·∞`` with an unbounded enclosure, becomes ``∞``)."""
    out = np.nextafter(values * _INFLATE + _TINY, np.inf)
    return np.where(np.isnan(out), np.inf, out)


@dataclass
class Zonotope:
    """``{c + G ε : ε ∈ [−1, 1]^m}``; columns ``0..p−1`` are initial-box symbols."""

    center: np.ndarray  # (N,)
    gens: np.ndarray  # (N, m)
    n_init: int

    @property
    def dim(self) -> int:
        return int(self.center.shape[0])

    def hull(self, init_box: Bounds2 | None = None) -> Bounds2:
        """Float bounds of the box hull, optionally with the initial symbols restricted to
        ``init_box`` (a sub-box of ``[−1, 1]^p``)."""
        g = self.gens
        if init_box is None:
            mid = self.center
            rad = _bound(np.abs(g).sum(axis=1))
        else:
            p = self.n_init
            lo = np.array([b[0] for b in init_box])
            hi = np.array([b[1] for b in init_box])
            m_e, r_e = 0.5 * (lo + hi), 0.5 * (hi - lo)
            gp = g[:, :p]
            mid = self.center + gp @ m_e
            # rounding of c + G_p m_e (γ_{p+1}), of m_e and r_e themselves (≤ 2u of |m_e| + r_e)
            slack = _gamma(p + 1) * (np.abs(self.center) + np.abs(gp) @ np.abs(m_e)) \
                + np.abs(gp) @ ((np.abs(m_e) + r_e) * (4 * _U))
            rad = _bound(np.abs(gp) @ r_e + np.abs(g[:, p:]).sum(axis=1) + slack)
        low = np.nextafter(mid - rad, -np.inf)
        high = np.nextafter(mid + rad, np.inf)
        return list(zip(low.tolist(), high.tolist()))

    def restrict(self, init_box: Bounds2) -> "Zonotope":
        """The zonotope with the initial symbols restricted to ``init_box`` (⊆ [−1, 1]^p),
        re-centred so that the new symbols range over ``[−1, 1]``."""
        p, g = self.n_init, self.gens
        lo = np.array([b[0] for b in init_box])
        hi = np.array([b[1] for b in init_box])
        m_e = 0.5 * (lo + hi)
        # [m_e − r_e, m_e + r_e] ⊇ [lo, hi] exactly
        r_e = np.nextafter(np.maximum(hi - m_e, m_e - lo), np.inf)
        gp = g[:, :p]
        center = self.center + gp @ m_e
        scaled = gp * r_e
        error = _gamma(p + 1) * (np.abs(self.center) + np.abs(gp) @ np.abs(m_e)) + _U * np.abs(scaled).sum(axis=1)
        gens = np.concatenate([scaled, g[:, p:]], axis=1)
        return Zonotope(center, gens, p).add_box(_bound(error))

    def add_box(self, radii: np.ndarray) -> "Zonotope":
        """Minkowski sum with the box ``Π [−r_i, r_i]`` (a diagonal block of new error columns)."""
        keep = radii > 0
        if not keep.any():
            return self
        block = np.diag(radii)[:, keep]
        return Zonotope(self.center, np.concatenate([self.gens, block], axis=1), self.n_init)

    def reduce(self, max_error: int) -> "Zonotope":
        """Girard's reduction: keep at most ``max_error`` error columns by replacing the
        least significant ones (smallest ‖g‖₁ − ‖g‖∞) with their box hull."""
        p, n = self.n_init, self.dim
        errors = self.gens[:, p:]
        if errors.shape[1] <= max_error:
            return self
        a = np.abs(errors)
        order = np.argsort(a.sum(axis=0) - a.max(axis=0), kind="stable")
        n_box = errors.shape[1] - max(0, max_error - n)
        boxed, kept = order[:n_box], np.sort(order[n_box:])
        radii = _bound(a[:, boxed].sum(axis=1))
        gens = np.concatenate([self.gens[:, :p], errors[:, kept]], axis=1)
        return Zonotope(self.center, gens, p).add_box(radii)


def hull_zonotopes(a: Zonotope, b: Zonotope) -> Zonotope:
    """A zonotope containing ``a ∪ b`` (Girard's convex-hull enclosure).

    With the columns paired (the shorter list padded with zeros),
    ``⟨(c_a + c_b)/2; (G_a + G_b)/2, (c_a − c_b)/2, (G_a − G_b)/2⟩`` contains both: symbols
    ``β = 1, ε' = ε`` give ``a``, ``β = −1, ε' = −ε`` give ``b``. Columns the two share (a
    common history) cancel in the difference. Each half rounds once (≤ u relative); that is
    added as a box. The first ``p`` columns stay the initial symbols.
    """
    p = a.n_init
    m = max(a.gens.shape[1], b.gens.shape[1])
    ga = np.pad(a.gens, ((0, 0), (0, m - a.gens.shape[1])))
    gb = np.pad(b.gens, ((0, 0), (0, m - b.gens.shape[1])))
    center = 0.5 * (a.center + b.center)
    mean = 0.5 * (ga + gb)
    diff = 0.5 * (ga - gb)
    cdiff = 0.5 * (a.center - b.center)
    error = 2 * _U * (np.abs(center) + np.abs(mean).sum(axis=1) + np.abs(diff).sum(axis=1) + np.abs(cdiff))
    diff = diff[:, np.abs(diff).max(axis=0) > 0]
    gens = np.concatenate([mean, cdiff[:, None], diff], axis=1)
    return Zonotope(center, gens, p).add_box(_bound(error))


def zonotope_of_box(box: Box, model, param_names: tuple[str, ...]) -> Zonotope:
    """The initial zonotope of ``(initial_state(box), params)`` (mean-value form of the
    initial-state map around the box centre; exact for the benchmarks' affine maps)."""
    dims = [i for i, w in enumerate(box.widths) if w > 0]
    p = len(dims)
    balls = box.to_arb()
    # Dual variables: one gradient entry per non-degenerate box dimension (x_i = mid + rad·ε).
    rads = [balls[i].rad() for i in dims]

    def var(i: int, value: arb) -> Number:
        if i not in dims:
            return value
        k = dims.index(i)
        return Dual(value, [arb(rads[k]) if j == k else _ZERO for j in range(p)])

    named = {name: var(i, balls[i]) for i, name in enumerate(box.names)}
    centre = {name: arb(balls[i].mid()) for i, name in enumerate(box.names)}
    params = {n: named[n] for n in param_names}
    state = model.initial_state(DUAL, {n: named[n] for n in model.init_names}, params)
    state_c = model.initial_state(ARB, {n: centre[n] for n in model.init_names},
                                  {n: centre[n] for n in param_names})
    outs = list(state) + [params[n] for n in param_names]
    outs_c = list(state_c) + [centre[n] for n in param_names]
    center, gens, errors = [], [], []
    for out, out_c in zip(outs, outs_c):
        mid, rad = _ball_bounds(_value(out_c))
        row = []
        grads = out.g if isinstance(out, Dual) else [_ZERO] * p
        for g in grads:
            gm, gr = _ball_bounds(g)
            row.append(gm)
            rad += gr
        center.append(mid)
        gens.append(row)
        errors.append(_up(rad))
    z = Zonotope(np.array(center, dtype=float), np.array(gens, dtype=float).reshape(len(center), p), p)
    return z.add_box(_bound(np.array(errors)))


# ----------------------------------------------------------------------------- propagation
@dataclass
class _ZSym:
    mode: int
    switches: int
    steps_lo: int
    steps_hi: int
    zono: Zonotope
    box: Bounds2  # box hull of ``zono`` (state dims then parameter dims)


class AffinePropagator(Propagator):
    """:class:`~nsrl.verify.reach.Propagator` whose may-analysis (the proof) uses zonotopes.

    The must-analysis (refutation under a fixed adversary) is the box one of the parent.
    """

    #: error columns kept per zonotope before Girard's reduction (in units of the dimension)
    error_columns_per_dim: int = 8
    #: pieces a branch that partly reaches the goal may be cut into
    goal_pieces: int = 4
    #: merge branches (Girard's hull) above ``max_symbolic_states`` instead of failing; off by
    #: default: in our runs the merged hulls grew too fast to pay off, and splitting the
    #: initial box did better
    merge: bool = False

    def run(self, init_box: Box, strategy: Strategy | None = None, deadline: float | None = None) -> ReachResult:
        if strategy is not None:
            return super().run(init_box, strategy, deadline)
        tables, limits, model = self.tables, self.limits, self.model
        if any(w is not None for w in tables.weights):
            return ReachResult(FAILED, reason="affine enclosure: modes with affine actions are not supported")
        n = self.n_state
        z0 = zonotope_of_box(init_box, model, self.param_names)
        max_error = self.error_columns_per_dim * z0.dim
        current = [_ZSym(tables.start, 0, 0, 0, z0, z0.hull())]
        max_branches = 1
        all_goal = True
        unit = [(-1.0, 1.0)] * z0.n_init

        def fail(reason: str, t: int, box: Bounds2) -> ReachResult:
            return ReachResult(FAILED, reason=reason, step=t, max_branches=max_branches, steps=t,
                               failed_widths=tuple(h - l for l, h in box))

        for t in range(self.bounds.max_steps):
            if not current:
                break
            if deadline is not None and time.time() > deadline:
                return fail("out of time", t, current[0].box)
            children: list[_ZSym] = []
            for sym in current:
                outcomes = self._outcomes(sym.box, sym, None)  # type: ignore[arg-type]
                if not outcomes:
                    reason = self._stop_short(sym.box, False, t)
                    if reason:
                        return fail(reason, t, sym.box)
                    continue
                branches: list[tuple[int, Zonotope, Bounds2]] = []
                if len(outcomes) == 1:
                    branches = [(outcomes[0], sym.zono, sym.box)]
                else:
                    for o in outcomes:
                        part = shave(unit, lambda e, o=o: o in self._outcomes(sym.zono.hull(e), sym, None),
                                     limits.shave_iterations) if z0.n_init else unit
                        if part is None:
                            continue
                        z = sym.zono if part == unit else sym.zono.restrict(part)
                        branches.append((o, z, z.hull()))
                for o, zono, box in branches:
                    if o == STAY:
                        mode, entries, lo, hi = sym.mode, sym.switches, sym.steps_lo + 1, sym.steps_hi + 1
                    else:
                        mode = tables.outgoing[sym.mode][o][0]
                        entries, lo, hi = sym.switches + 1, 1, 1
                        if mode == tables.end:
                            reason = self._stop_short(box, False, t)
                            if reason:
                                return fail(reason, t, box)
                            continue
                        if entries > self.bounds.max_switches:
                            all_goal = False
                            continue
                    try:
                        nxt = self._step(zono, box, mode).reduce(max_error)
                    except _Unbounded:
                        return fail(f"enclosure not finite at step {t + 1}", t, box)
                    next_box = nxt.hull()
                    state, params = self._split(next_box)
                    worst = model.worst_margin(ARB, state, params)
                    if worst is not None and not bool(worst <= 0):
                        return fail(f"possible safety violation at step {t + 1} in mode "
                                    f"{tables.mode_name(mode)}", t, next_box)
                    if any(not (h - l <= limits.max_width) for l, h in next_box[:n]):
                        return fail(f"enclosure too wide at step {t + 1}", t, next_box)
                    goal = model.goal_error(ARB, state, params)
                    if bool(goal < GOAL_REACHED_TOL):
                        continue
                    pieces = [(nxt, next_box)]
                    if not bool(goal >= GOAL_REACHED_TOL):
                        # Part of the branch reaches the goal and stops there; keep the pieces
                        # that may not (the zonotope bisected along its initial symbols).
                        pieces = self._not_at_goal(nxt)
                        if not pieces:
                            continue
                    if t + 1 >= self.bounds.max_steps:
                        all_goal = False
                        continue
                    children.extend(_ZSym(mode, entries, lo, hi, z, b) for z, b in pieces)
            current = self._merge_z(children, limits.max_symbolic_states) if self.merge else children
            if self.trace is not None:
                self.trace(t + 1, current)
            max_branches = max(max_branches, len(current))
            if len(current) > limits.max_symbolic_states:
                return fail(f"more than {limits.max_symbolic_states} symbolic states at step {t + 1}", t,
                            current[0].box)
        else:
            if current:
                all_goal = False
        return ReachResult(PROVED, complete=all_goal, max_branches=max_branches)

    def _step(self, zono: Zonotope, box: Bounds2, mode: int) -> Zonotope:
        """Enclosure of one step of ``mode`` (constant action) from ``zono`` with hull ``box``."""
        n, big_n = self.n_state, zono.dim
        action = self._actions[mode]
        balls = [arb_from_bounds(lo, hi) for lo, hi in box]
        dt = self.bounds.dt
        disturbance = self.perturbation.step_disturbance(dt)
        try:
            one = arb(1)
            duals = [Dual(b, [one if j == i else _ZERO for j in range(big_n)]) for i, b in enumerate(balls)]
            image = self.model.step(DUAL, duals[:n], action, dict(zip(self.param_names, duals[n:])), dt)
        except NotSmooth:
            # Fallback: the interval image of the hull as a fresh box (sound, loses correlation).
            state, params = self._split(box)
            nxt = self.model.step(ARB, state, action, params, dt)
            bounds = [_ball_bounds(v) for v in nxt] + [_ball_bounds(b) for b in balls[n:]]
            center = np.array([m for m, _ in bounds])
            radii = np.array([r for _, r in bounds])
            radii[:n] += disturbance
            return Zonotope(center, np.zeros((big_n, zono.n_init)), zono.n_init).add_box(_bound(radii))
        # Mean-value form around the centre: f(y) ∈ f(c) + J(X)·(y − c), y − c = G ε.
        f_c = self.model.step(ARB, [arb(v) for v in zono.center[:n]], action,
                              dict(zip(self.param_names, (arb(v) for v in zono.center[n:]))), dt)
        j_mid = np.eye(big_n)
        j_rad = np.zeros((big_n, big_n))
        center = zono.center.copy()
        error = np.zeros(big_n)
        for i, v in enumerate(image):
            if isinstance(v, Dual):
                for k, g in enumerate(v.g):
                    j_mid[i, k], j_rad[i, k] = _ball_bounds(g)
            else:  # does not depend on the state over this box
                j_mid[i, i] = 0.0
            center[i], error[i] = _ball_bounds(_value(f_c[i]))
        g = zono.gens
        abs_g = np.abs(g)
        if not (np.isfinite(j_rad).all() and np.isfinite(j_mid).all() and np.isfinite(abs_g).all()):
            raise _Unbounded("the Jacobian or the generators are not finite")
        gens = j_mid @ g
        # |J·G − fl(J_mid·G)| ≤ J_rad·|G| + γ_N·|J_mid|·|G| entry-wise; summed over the columns.
        error += (j_rad @ abs_g).sum(axis=1) + _gamma(big_n) * (np.abs(j_mid) @ abs_g).sum(axis=1)
        error[:n] += disturbance
        return Zonotope(center, gens, zono.n_init).add_box(_bound(error))

    def _not_at_goal(self, zono: Zonotope) -> list[tuple[Zonotope, Bounds2]]:
        """Pieces covering the part of ``zono`` whose goal error may be ≥ the reached tolerance.

        A zonotope elongated along the flow crosses the goal surface over several steps, and
        no axis-aligned contraction of its symbols removes the part that has arrived. Here it
        is first contracted (3B shaving of its initial symbols) and then, if it still
        straddles the goal, bisected (up to ``goal_pieces`` pieces) along the initial symbol
        that moves the state most (in units of ``state_scale``); pieces entirely at the goal
        are dropped.
        """
        p = zono.n_init
        scales = np.array(self._scales)
        out: list[tuple[Zonotope, Bounds2]] = []
        if p:
            # First the cheap contraction of the symbols (one piece).
            unit = [(-1.0, 1.0)] * p
            rest = shave(unit, lambda e: not bool(
                self.model.goal_error(ARB, *self._split(zono.hull(e))) < GOAL_REACHED_TOL),
                self.limits.shave_iterations)
            if rest is None:
                return out
            if rest != unit:
                zono = zono.restrict(rest)
        stack = [(zono, zono.hull())]
        while stack:
            z, box = stack.pop()
            goal = self.model.goal_error(ARB, *self._split(box))
            if bool(goal < GOAL_REACHED_TOL):
                continue
            if bool(goal >= GOAL_REACHED_TOL) or p == 0 or len(out) + len(stack) + 2 > self.goal_pieces:
                out.append((z, box))
                continue
            weight = (np.abs(z.gens[: self.n_state, :p]) / scales[:, None]).sum(axis=0)
            j = int(np.argmax(weight))
            for half in ((-1.0, 0.0), (0.0, 1.0)):
                sub = [(-1.0, 1.0)] * p
                sub[j] = half
                piece = z.restrict(sub)
                stack.append((piece, piece.hull()))
        return out

    def _merge_z(self, children: list[_ZSym], cap: int) -> list[_ZSym]:
        """Keep branches apart; above ``cap`` merge the closest pairs (same mode and entries)."""
        while len(children) > cap:
            best: tuple[float, int, int] | None = None
            for i in range(len(children)):
                for j in range(i + 1, len(children)):
                    a, b = children[i], children[j]
                    if (a.mode, a.switches) != (b.mode, b.switches):
                        continue
                    excess = self._excess(a.box, b.box)
                    if best is None or excess < best[0]:
                        best = (excess, i, j)
            if best is None:
                break
            _, i, j = best
            a, b = children[i], children.pop(j)
            zono = hull_zonotopes(a.zono, b.zono).reduce(self.error_columns_per_dim * a.zono.dim)
            children[i] = _ZSym(a.mode, a.switches, min(a.steps_lo, b.steps_lo), max(a.steps_hi, b.steps_hi),
                                zono, zono.hull())
        return children


__all__ = ["AffinePropagator", "Dual", "DualOps", "NotSmooth", "Zonotope", "hull_zonotopes", "zonotope_of_box"]
