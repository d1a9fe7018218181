"""Adaptive teaching whose grown guards get their thresholds refitted by coordinate descent.

Algorithm 1 (:mod:`nsrl.learn.guards`) fixes each threshold when its atom is added. A
mountain-car left push that starts while the car still moves right first gets a position
atom fitted to the widest swings, then a velocity atom; with the velocity atom in place the
position atom need only exclude the segment's first steps. Here, after the greedy growth,
each atom's threshold is searched again with the other atoms fixed, on the timing cost
alone (no centring term), over the switching values and 33 quantiles of its feature, taking
the middle of equally good values, until none moves. The library is patched from outside.

On twelve synthetic swings of widths 0.15–0.5 the greedy guard ``10x ≤ −8.41 ∧ 100v ≥ 0.013``
never fires on the six narrowest; the refitted ``10x ≤ −5.40 ∧ 100v ≥ −0.023`` fires at
every turn (``--synthetic``).

Usage: python benchmarks/experiments/refit_guard_thresholds.py ENV SEED OUT_POLICY
       python benchmarks/experiments/refit_guard_thresholds.py --synthetic
(BENCHMARKS.md, issue 4, session 11.)
"""

from __future__ import annotations

import sys
from collections.abc import Callable

import numpy as np
from fit_report import fit_and_report

from nsrl.learn import guards, student
from nsrl.learn.guards import Atom, EdgeFit, PathGuard

QUANTILES = 33
_fit_transition = guards.fit_transition


def _middle_of_best(costs: np.ndarray) -> int:
    """The middle index of the run of tied lowest costs around the first minimum."""
    c = int(np.argmin(costs))
    tied = np.abs(costs - costs[c]) <= 1e-9 * max(1.0, abs(float(costs[c])))
    lo, hi = c, c
    while lo > 0 and tied[lo - 1]:
        lo -= 1
    while hi + 1 < len(costs) and tied[hi + 1]:
        hi += 1
    return (lo + hi) // 2


def refit(guard: PathGuard, window: np.ndarray, valid: np.ndarray, candidates: list[np.ndarray],
          timing: Callable[[np.ndarray], np.ndarray], max_sweeps: int = 5) -> PathGuard:
    """Coordinate descent over the thresholds of ``guard`` on the timing cost."""
    neg_inf = np.full(window.shape[:2], -np.inf)
    pos_inf = np.full(window.shape[:2], np.inf)
    for _ in range(max_sweeps):
        changed = False
        for pi in range(len(guard.paths)):
            for ai in range(len(guard.paths[pi])):
                path, atom = guard.paths[pi], guard.paths[pi][ai]
                others = [p for j, p in enumerate(guard.paths) if j != pi]
                a_val = PathGuard(tuple(others)).values(window) if others else neg_inf
                rest = [at for k, at in enumerate(path) if k != ai]
                b_val = np.min([at.values(window) for at in rest], axis=0) if rest else pos_inf
                thresholds = candidates[atom.feature]
                xf = window[..., atom.feature][None]
                atom_vals = thresholds[:, None, None] - xf if atom.op == "<=" else xf - thresholds[:, None, None]
                vals = np.where(valid[None], np.maximum(a_val[None], np.minimum(b_val[None], atom_vals)), -np.inf)
                choice = float(thresholds[_middle_of_best(timing(vals))])
                if choice != atom.threshold:
                    new_path = path[:ai] + (Atom(atom.feature, atom.op, choice),) + path[ai + 1:]
                    guard = PathGuard(tuple(new_path if j == pi else p for j, p in enumerate(guard.paths)))
                    changed = True
        if not changed:
            break
    return guard


def fit_transition_refitted(window, valid, steps, pos_w, neg_w, max_atoms, extension, late_cost=1.0) -> EdgeFit:
    """:func:`nsrl.learn.guards.fit_transition`, then :func:`refit` when the guard has 2+ atoms."""
    fit = _fit_transition(window, valid, steps, pos_w, neg_w, max_atoms, extension, late_cost)
    if fit.guard.size < 2:
        return fit
    keep = (pos_w > 1e-6) | (neg_w > 1e-6)
    window, valid, steps, pos_w, neg_w = window[keep], valid[keep], steps[keep], pos_w[keep], neg_w[keep]
    idx, positives = np.arange(len(steps)), pos_w > 1e-6
    x_switch = window[idx, steps - 1]
    x_before = window[idx, np.maximum(steps - 2, 0)]
    candidates = [np.unique(np.concatenate([
        guards._candidates(x_switch[positives, f], x_before[positives, f]),
        np.round(np.quantile(window[..., f][valid], np.linspace(0, 1, QUANTILES)), 6)]))
        for f in range(window.shape[-1])]

    last = (steps - 1)[:, None]

    def timing(vals: np.ndarray) -> np.ndarray:
        """The library's cost (eq. 5.13) without its centring term."""
        at_switch = np.take_along_axis(vals, np.broadcast_to(last, vals.shape[:2] + (1,)), axis=-1)[..., 0]
        centring = np.abs(np.where(np.isfinite(at_switch), at_switch, 0.0)) @ pos_w
        return guards._timing_cost(vals, valid, steps, pos_w, neg_w, extension, late_cost) - centring

    guard = refit(fit.guard, window, valid, candidates, timing)
    values = guard.values(x_switch)
    noise = float(np.sqrt((pos_w * values ** 2).sum() / max(float(pos_w.sum()), 1e-12)))
    cost = float(guards._timing_cost(np.where(valid, guard.values(window), -np.inf)[None], valid, steps,
                                     pos_w, neg_w, extension, late_cost)[0])
    return EdgeFit(guard, cost * guards.COMPLEXITY_FACTOR ** (guard.size - 1), max(noise, 0.02), fit.positive_mass)


def synthetic() -> None:
    """Twelve left pushes of widths 0.15–0.5, features (10x, 100v), switching at the left turn."""
    omega, extension = 0.05, 20
    turn = int(round(np.pi / omega))
    t = np.arange(1, turn + extension + 1)
    amplitudes = np.linspace(0.15, 0.5, 12)
    window = np.stack([np.stack([10 * (-0.5 + a * np.cos(omega * t)),
                                 100 * (-a * omega * np.sin(omega * t) + 0.004 * np.exp(-t / 5.0))], -1)
                       for a in amplitudes])
    valid, steps, ones = np.ones(window.shape[:2], bool), np.full(12, turn), np.ones(12)
    for name, fit in (("greedy", _fit_transition(window, valid, steps, ones, 0 * ones, 2, extension)),
                      ("refitted", fit_transition_refitted(window, valid, steps, ones, 0 * ones, 2, extension))):
        fire = (fit.guard.values(window) >= 0) & valid
        first = np.where(fire.any(1), fire.argmax(1), -1)
        print(f"{name}: {fit.guard.to_guard()}; fires at the turn on {(first == steps - 1).sum()} of 12")


def main(argv: list[str]) -> None:
    if argv == ["--synthetic"]:
        synthetic()
        return
    env_name, seed, out = argv
    student.fit_transition = fit_transition_refitted  # fit_student looks the name up in its module
    fit_and_report(env_name, int(seed), out)


if __name__ == "__main__":
    main(sys.argv[1:])
