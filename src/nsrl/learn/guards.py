"""Synthesis of switching conditions (thesis §5.5.6, Algorithm 1, objective eq. 5.13).

Each transition m_i → m_j is fitted on its own. Its data are the teacher's segments with
their EM labels: a segment in mode i followed by a segment in mode j is a *positive*
example (weight p_i·p_j·w_k) — the guard should fire exactly at its last state; a segment
in mode i followed by anything else is a *negative* example (weight p_i·(1 − p_j)·w_k) —
the guard must not fire before the segment ends. The cost of a guard prices eq. 5.13 in
steps: by how many steps it fires too early or too late (the authors' pricing, reference
§2.3), plus its absolute value at positive switching states, which centres thresholds on
the observed switching points. The spread of guard values at those states becomes the
probabilistic student's guard noise.

Guards are grown greedily as decision trees (Algorithm 1): start from "Switch"; each step
expands one leaf with an atom ``x[f] ≤ α`` or ``x[f] ≥ α`` — expanding a Switch leaf
conjoins the atom to that path (∧), expanding a Don't-switch leaf adds a new switching path
(∨). Every structure choice (leaf, feature, direction) is enumerated; the threshold α is
fitted numerically by exhaustive search over the breakpoints of the piecewise-constant
cost, which is exact for these atoms. A guard with k atoms pays a factor 1.02^(k−1)
(reference §1) so that smaller guards win ties.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from nsrl.programs.statemachine import And, Guard, Or, Threshold

COMPLEXITY_FACTOR = 1.02
START_MARGIN = 0.1


@dataclass(frozen=True)
class Atom:
    feature: int
    op: str  # "<=" or ">="
    threshold: float

    def values(self, x: np.ndarray) -> np.ndarray:
        return self.threshold - x[..., self.feature] if self.op == "<=" else x[..., self.feature] - self.threshold


@dataclass(frozen=True)
class PathGuard:
    """A guard as a disjunction of conjunctive switching paths (decision-tree leaves)."""

    paths: tuple[tuple[Atom, ...], ...]

    def values(self, x: np.ndarray) -> np.ndarray:
        return np.max([np.min([a.values(x) for a in p], axis=0) for p in self.paths], axis=0)

    @property
    def size(self) -> int:
        return sum(len(p) for p in self.paths)

    def to_guard(self) -> Guard:
        def conj(path: tuple[Atom, ...]) -> Guard:
            atoms = [Threshold(a.feature, a.op, float(a.threshold)) for a in path]
            return atoms[0] if len(atoms) == 1 else And(tuple(atoms))

        parts = [conj(p) for p in self.paths]
        return parts[0] if len(parts) == 1 else Or(tuple(parts))


@dataclass
class EdgeFit:
    guard: PathGuard
    cost: float
    noise_std: float  # spread of guard values at switching states, for the probabilistic student
    positive_mass: float


def _timing_cost(values: np.ndarray, valid: np.ndarray, steps: np.ndarray, pos_w: np.ndarray,
                 neg_w: np.ndarray, extension: int, late_cost: float = 1.0) -> np.ndarray:
    """Cost of candidate guards with values (C, N, L) on the segment windows (eq. 5.13).

    A positive example pays the number of steps by which the guard fires before or after the
    segment's last state (``extension + 1`` if it never fires), each late step priced
    ``late_cost``; a negative example pays the
    steps by which it fires early, and 1 if it fires exactly at the end. A positive also pays
    the guard's absolute value at its switching state, which centres thresholds there.
    """
    fire = (values >= 0.0) & valid[None]
    any_fire = fire.any(axis=-1)
    first = np.argmax(fire, axis=-1)  # (C, N)
    last = (steps - 1)[None, :]
    early = any_fire & (first < last)
    on_time = any_fire & (first == last)
    offset = np.abs(first - last)
    late = any_fire & (first > last)
    pos_cost = (np.where(early, offset, 0) + late_cost * np.where(late, offset, 0)
                + late_cost * np.where(~any_fire, extension + 1, 0))
    neg_cost = np.where(early, offset, 0) + on_time.astype(float)
    at_switch = np.take_along_axis(values, last[..., None].repeat(values.shape[0], 0), axis=-1)[..., 0]
    return pos_cost @ pos_w + neg_cost @ neg_w + np.abs(np.where(np.isfinite(at_switch), at_switch, 0.0)) @ pos_w


def _candidates(x_switch: np.ndarray, x_before: np.ndarray) -> np.ndarray:
    """Thresholds worth trying on one feature: switching values and midpoints to the step before.

    The cost is piecewise constant in α between observed feature values (plus a piecewise
    linear centring term), so searching these breakpoints fits α exactly.
    """
    c = np.concatenate([x_switch, 0.5 * (x_switch + x_before)])
    return np.unique(np.round(c, 6))


def fit_transition(window: np.ndarray, valid: np.ndarray, steps: np.ndarray, pos_w: np.ndarray,
                   neg_w: np.ndarray, max_atoms: int, extension: int, late_cost: float = 1.0,
                   features: Sequence[int] | None = None) -> EdgeFit:
    """Algorithm 1 for one transition. ``window`` (N, L, F), weights (N,); atoms read only
    the feature indices ``features`` (``None``: all)."""
    keep = (pos_w > 1e-6) | (neg_w > 1e-6)
    window, valid, steps, pos_w, neg_w = window[keep], valid[keep], steps[keep], pos_w[keep], neg_w[keep]
    n, length, n_feat = window.shape
    readable = range(n_feat) if features is None else features
    idx = np.arange(n)
    positives = pos_w > 1e-6
    x_switch = window[idx, steps - 1]  # (N, F)
    x_before = window[idx, np.maximum(steps - 2, 0)]
    neg_inf = np.full((n, length), -np.inf)
    pos_inf = np.full((n, length), np.inf)

    current: PathGuard | None = None
    current_cost = np.inf
    while current is None or current.size < max_atoms:
        # Each move is G' = max(A, min(B, atom)); A = other paths' value, B = the prefix's value.
        moves: list[tuple[np.ndarray, np.ndarray, Callable[[Atom], PathGuard]]] = []
        if current is None:
            moves.append((neg_inf, pos_inf, lambda atom: PathGuard(((atom,),))))
        else:
            current_values = current.values(window)
            for pi, path in enumerate(current.paths):
                others = [p for j, p in enumerate(current.paths) if j != pi]
                a_val = PathGuard(tuple(others)).values(window) if others else neg_inf
                b_val = np.min([at.values(window) for at in path], axis=0)
                moves.append((a_val, b_val, lambda atom, pi=pi, cur=current: PathGuard(
                    tuple(p + (atom,) if j == pi else p for j, p in enumerate(cur.paths)))))
                for cut in range(len(path)):
                    prefix = path[:cut]
                    b_pre = np.min([at.values(window) for at in prefix], axis=0) if prefix else pos_inf
                    moves.append((current_values, b_pre, lambda atom, prefix=prefix, cur=current: PathGuard(
                        cur.paths + (prefix + (atom,),))))
        best: tuple[float, PathGuard | None] = (np.inf, None)
        for a_val, b_val, build in moves:
            for f in readable:
                thresholds = _candidates(x_switch[positives, f], x_before[positives, f])
                xf = window[..., f][None]  # (1, N, L)
                for op in ("<=", ">="):
                    atom_vals = thresholds[:, None, None] - xf if op == "<=" else xf - thresholds[:, None, None]
                    vals = np.where(valid[None], np.maximum(a_val[None], np.minimum(b_val[None], atom_vals)), -np.inf)
                    costs = _timing_cost(vals, valid, steps, pos_w, neg_w, extension, late_cost)
                    c = int(np.argmin(costs))
                    if costs[c] < best[0]:
                        best = (float(costs[c]), build(Atom(f, op, float(thresholds[c]))))
        if best[1] is None:
            break
        penalised = best[0] * COMPLEXITY_FACTOR ** (best[1].size - 1)
        if current is not None and penalised >= current_cost:
            break
        current, current_cost = best[1], penalised
    switch_values = current.values(x_switch)
    mass = float(pos_w.sum())
    noise = float(np.sqrt((pos_w * switch_values ** 2).sum() / max(mass, 1e-12)))
    return EdgeFit(current, current_cost, max(noise, 0.02), mass)


def fit_start_transition(first_features: np.ndarray, pos_w: np.ndarray, neg_w: np.ndarray,
                         features: Sequence[int] | None = None) -> EdgeFit:
    """A start edge: positive on initial states whose first segment is in the target mode;
    its atom reads one of the feature indices ``features`` (``None``: any).

    The start pseudo-mode always takes its largest guard, so a hinge with margin 0.1 on the
    initial states suffices (reference §2.3).
    """
    readable = range(first_features.shape[1]) if features is None else features
    best: tuple[float, Atom | None] = (np.inf, None)
    for f in readable:
        x = first_features[:, f]
        thresholds = np.unique(np.concatenate([x - START_MARGIN, x + START_MARGIN, x]))
        for op in ("<=", ">="):
            vals = thresholds[:, None] - x[None] if op == "<=" else x[None] - thresholds[:, None]
            cost = (np.maximum(START_MARGIN - vals, 0) @ pos_w) + (np.maximum(vals + START_MARGIN, 0) @ neg_w)
            c = int(np.argmin(cost))
            if cost[c] < best[0]:
                best = (float(cost[c]), Atom(f, op, float(thresholds[c])))
    guard = PathGuard(((best[1],),))
    return EdgeFit(guard, best[0], 0.02, float(pos_w.sum()))
