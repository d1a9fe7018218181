"""Clearance tightening: guards on obstacle clearances use the room training shows is safe.

A guard ``f ≤ c`` on a clearance feature ``f`` (a free distance to an obstacle, such as the
car's front and back gaps ``d1`` and ``d2``) leaves a mode once the obstacle is ``c`` away. In
the training split's wide spaces a teacher may turn back long before it has to, and EM fits
``c`` to where the teachers turned: nothing in wide spaces penalises a large ``c``. In tighter
spaces the unneeded margins of the strokes add up (on the car, front plus back margin beyond
the spot's free length) and the machine chatters in place. So after learning, each such guard
is moved to the closest approach that the validation episodes (training split) show to be
safe, plus a fixed margin:

    c ← c_safe + margin,   c_safe = the smallest c' ∈ [0, c] whose machine still has the
                           learned machine's validation success (bisection).

The move lowers most guards. It raises a guard that EM fitted closer than ``c_safe + margin``
(since session 27; until then only lowering), where the raised machine keeps the validation
success: such a guard leaves no margin, and in tight spaces, which need more strokes, the
car grazes the parked cars (seed 11: summed penetrations of 0.050–0.068, against the 0.05
that success allows).

Before that, :func:`rewrite_receding_guards` applies the same bias to strokes that end on the
wrong gap. A guard ``f ≥ c`` on a clearance ends a mode once the obstacle it drives away from
is ``c`` behind it: the stroke ends on the room it has gained, not on how close it has come
to the obstacle ahead. In the training split's wide spaces the two agree; in tighter spaces
they do not (on the car, seeds 14 and 15 learned reverse strokes that end on ``d1 ≥ 1.59`` and
``d1 ≥ 1.39``; in the test's spots they back up twice and then pull out into the front car).
So each such guard is replaced by ``g ≤ c'`` on another clearance ``g``, the stroke ending
``c'`` from what it approaches, with ``c'`` the closest approach the validation episodes show
safe plus the margin, where that keeps the learned machine's validation success:

    c'_safe = the smallest c' whose machine keeps the validation success (a scan of
              [0, the largest g seen in the mode] for the first passing value, then bisection)
    f ≥ c  ←  g ≤ c'_safe + margin   (or c'_safe where the margin loses success)

:func:`rewrite_stroke_ends` (since session 28) does the same for strokes that end on the
agent's own state, a guard on a feature that is not a clearance (on the car its position
``x``, ``y`` or heading ``5θ``): in a tighter space a reverse stroke that ends at a learned
depth ``y ≤ c`` may not back up far enough for the next forward stroke, which then ends at
once, and the car inches forward into the front car (seeds 19, 46, 64, 73). Such a guard
becomes ``g ≤ c'`` on the clearance ``g`` the mode approaches (the one that shrinks on
average over the mode's validation steps), ``c'`` found as above. It is kept only where the
validation episodes show the stroke ending on that guard, and where the closest safe
``c'_safe`` is no larger than the closest approach at which the learned guard ended a
validation stroke: a stroke that must stop short of where the learned one stopped is not one
the clearance made safe (seed 41 needed 0.41 where its learned stroke came to 0.37, and its
rewrite lost 6.5 % of its test episodes).

This reads only training episodes. It is an inductive bias, "use the space, keep a margin",
not part of the thesis' algorithm; environments opt in through ``Env.clearance_features``
and :class:`nsrl.learn.adaptive.AdaptiveConfig` sets the margin (``None`` turns all three
off; ``clearance_rewrite=False`` and ``stroke_end_rewrite=False`` turn off one rewrite each).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass, replace

import numpy as np

from nsrl.envs.base import Array, Env, EvalCaps, Params
from nsrl.evaluation import RecordedEpisodes, record_episodes, success_rate
from nsrl.learn.boundary import passing_boundary
from nsrl.programs.statemachine import START, StateMachine, Threshold, Transition


#: a guard is raised to ``c_safe + margin`` only if that moves it by more than this
RAISE_TOLERANCE = 1e-3


@dataclass(frozen=True)
class TightenedGuard:
    """One guard moved by :func:`tighten_clearance_guards` (down, or up to keep the margin)."""

    source: str
    target: str
    feature: str
    learned: float  #: the threshold EM fitted
    closest_safe: float  #: the smallest threshold with the learned validation success
    tightened: float  #: the threshold in the returned machine

    def describe(self) -> str:
        return (f"{self.source} → {self.target}: {self.feature} ≤ {self.learned:.3f} → {self.tightened:.3f} "
                f"(closest safe {self.closest_safe:.3f})")


@dataclass(frozen=True)
class RewrittenGuard:
    """One guard replaced by :func:`rewrite_receding_guards`."""

    source: str
    target: str
    feature: str  #: the feature the learned guard ``feature op learned`` reads
    learned: float
    new_feature: str  #: the clearance the new guard ``new_feature ≤ threshold`` reads
    closest_safe: float  #: the smallest threshold with the learned validation success
    threshold: float  #: the new guard's threshold in the returned machine
    op: str = ">="  #: the learned guard's comparison

    def describe(self) -> str:
        op = "≥" if self.op == ">=" else "≤"
        return (f"{self.source} → {self.target}: {self.feature} {op} {self.learned:.3f} → {self.new_feature} ≤ "
                f"{self.threshold:.3f} (closest safe {self.closest_safe:.3f})")


def _closest_safe_end(passes: Callable[[float], bool], largest: float, scan_points: int,
                      bisection_steps: int) -> float | None:
    """The smallest threshold that ``passes``: the first of ``scan_points`` evenly spaced
    values in ``(0, largest]`` that passes, then bisection below it; ``None`` if none passes."""
    scan = [largest * (k + 1) / scan_points for k in range(scan_points)]
    first = next((k for k, value in enumerate(scan) if passes(value)), None)
    if first is None:
        return None
    low = 0.0 if first == 0 else scan[first - 1]
    return passing_boundary(passes, low, scan[first], bisection_steps)


def _end_on_approach(env: Env, machine: StateMachine, edge: Transition,
                     candidates: Iterable[tuple[int, float, float]], success: Callable[[StateMachine], float],
                     required: float, margin: float, scan_points: int, bisection_steps: int
                     ) -> tuple[StateMachine, RewrittenGuard] | None:
    """``edge``'s guard replaced by ``g ≤ c'`` for the first candidate ``(g, largest, most)``
    that works: ``c'`` the closest safe threshold (found by :func:`_closest_safe_end` on
    ``(0, largest]``) plus ``margin``, or without the margin where that loses success. A
    candidate fails where ``largest`` is not positive, no threshold keeps ``required``, or the
    closest safe one exceeds ``most``; ``None`` where every candidate fails."""
    learned = edge.guard
    assert isinstance(learned, Threshold)
    for feature, largest, most in candidates:
        if not largest > 0:
            continue

        def ending_at(value: float, g: int = feature) -> StateMachine:
            return machine.replace_guard(edge.source, edge.target, Threshold(g, "<=", value))

        high = _closest_safe_end(lambda v: success(ending_at(v)) >= required, largest, scan_points, bisection_steps)
        if high is None or high > most:
            continue
        threshold = high + margin if success(ending_at(high + margin)) >= required else high
        return ending_at(threshold), RewrittenGuard(
            edge.source, edge.target, env.feature_names[learned.feature], float(learned.threshold),
            env.feature_names[feature], high, threshold, op=learned.op)
    return None


def _rewrite_edges(env: Env, machine: StateMachine, params: Params, inits: Array, caps: EvalCaps, margin: float,
                   scan_points: int, bisection_steps: int, record_steps: int,
                   eligible: Callable[[Transition], bool],
                   candidates: Callable[[StateMachine, Transition, RecordedEpisodes], Iterable[tuple[int, float, float]]]
                   ) -> tuple[StateMachine, list[RewrittenGuard]]:
    """The rewrites' shared loop: each ``eligible`` edge, in the machine's order, ends on the
    first of its ``candidates`` that works (:func:`_end_on_approach`), read from the
    validation episodes under the machine as rewritten so far."""
    success = lambda candidate: success_rate(env, candidate, params, inits, caps)
    required = success(machine)
    changes: list[RewrittenGuard] = []
    recorded: RecordedEpisodes | None = None  # of the current machine; recorded again after each rewrite
    for transition in machine.transitions:
        if transition.source == START or not isinstance(transition.guard, Threshold) or not eligible(transition):
            continue
        recorded = recorded or record_episodes(env, machine, params, inits, caps, record_steps)
        rewrite = _end_on_approach(env, machine, transition, candidates(machine, transition, recorded), success,
                                   required, margin, scan_points, bisection_steps)
        if rewrite is not None:
            machine, change = rewrite
            changes.append(change)
            recorded = None
    return machine, changes


def rewrite_receding_guards(env: Env, machine: StateMachine, params: Params, inits: Array, caps: EvalCaps,
                            margin: float, scan_points: int = 16, bisection_steps: int = 10,
                            record_steps: int = 2000) -> tuple[StateMachine, list[RewrittenGuard]]:
    """Replace every mode-to-mode guard ``f ≥ c`` on one of ``env.clearance_features`` by
    ``g ≤ c'`` on another clearance ``g`` (the first, in feature order, that works), one guard
    after another in the machine's order.

    ``c'`` is the closest safe approach plus ``margin`` (or the closest safe approach alone
    where the margin loses success): the smallest threshold whose success rate over the
    episodes ``(params, inits)`` is at least the learned machine's, found by scanning
    ``scan_points`` values up to the largest ``g`` seen in the guard's source mode (the first
    ``record_steps`` steps of each episode) and bisecting below the first that passes. A guard
    with no passing value stays. Start guards and compound guards are left alone. Returns the
    machine and the guards replaced.
    """
    if margin < 0:
        raise ValueError(f"clearance margin must be non-negative, got {margin}")
    clearance = sorted(env.feature_index(name) for name in env.clearance_features)
    if len(clearance) < 2:
        return machine, []

    def receding(edge: Transition) -> bool:
        return edge.guard.op == ">=" and edge.guard.feature in clearance  # type: ignore[union-attr]

    def others(current: StateMachine, edge: Transition, recorded: RecordedEpisodes):
        seen = recorded.features[:, :-1][recorded.in_mode(current.mode_index(edge.source))]
        return ((f, float(seen[:, f].max()) if len(seen) else 0.0, math.inf)
                for f in clearance if f != edge.guard.feature)  # type: ignore[union-attr]

    return _rewrite_edges(env, machine, params, inits, caps, margin, scan_points, bisection_steps, record_steps,
                          receding, others)


def rewrite_stroke_ends(env: Env, machine: StateMachine, params: Params, inits: Array, caps: EvalCaps,
                        margin: float, scan_points: int = 16, bisection_steps: int = 10,
                        record_steps: int = 2000) -> tuple[StateMachine, list[RewrittenGuard]]:
    """Replace every mode-to-mode guard ``f ≥ c`` or ``f ≤ c`` on a feature that is not one of
    ``env.clearance_features`` by ``g ≤ c'`` on the clearance ``g`` its source mode approaches
    (the first, by how fast it shrinks on average over the mode's validation steps, that
    works), one guard after another in the machine's order.

    ``c'`` is found as in :func:`rewrite_receding_guards`. A guard stays where no validation
    stroke ends on it, where no value passes, or where the closest safe ``c'`` exceeds the
    smallest ``g`` at which the learned guard ended a validation stroke (the rewritten stroke
    would have to stop short of the learned one). Start guards and compound guards are left
    alone. Returns the machine and the guards replaced.
    """
    if margin < 0:
        raise ValueError(f"clearance margin must be non-negative, got {margin}")
    clearance = [env.feature_index(name) for name in env.clearance_features]
    if not clearance:
        return machine, []

    def on_own_state(edge: Transition) -> bool:
        return edge.guard.feature not in clearance  # type: ignore[union-attr]

    def approached(current: StateMachine, edge: Transition, recorded: RecordedEpisodes):
        source = current.mode_index(edge.source)
        active = recorded.in_mode(source)
        ends = recorded.switches(source, current.mode_index(edge.target))
        if not active.any() or not len(ends):
            return ()  # no validation stroke ends on this guard
        seen = recorded.features[:, :-1][active]
        shrink = (recorded.features[:, 1:] - recorded.features[:, :-1])[active].mean(axis=0)
        return ((f, float(seen[:, f].max()), float(ends[:, f].min()))
                for f in sorted((f for f in clearance if shrink[f] < 0), key=lambda f: shrink[f]))

    return _rewrite_edges(env, machine, params, inits, caps, margin, scan_points, bisection_steps, record_steps,
                          on_own_state, approached)


def tighten_clearance_guards(env: Env, machine: StateMachine, params: Params, inits: Array, caps: EvalCaps,
                             margin: float, bisection_steps: int = 10, skip: Collection[tuple[str, str]] = ()
                             ) -> tuple[StateMachine, list[TightenedGuard]]:
    """Move every mode-to-mode guard ``f ≤ c`` on one of ``env.clearance_features`` to
    ``c_safe + margin``, one guard after another in the machine's order: down always, up
    (by more than ``RAISE_TOLERANCE``) only where the raised machine keeps the success rate.

    ``c_safe`` is found by bisection on ``[0, c]`` over the episodes ``(params, inits)``: the
    smallest threshold whose success rate is at least the learned machine's. Start guards
    (which only pick the first mode), compound guards and the edges ``(source, target)`` in
    ``skip`` (those :func:`rewrite_receding_guards` and :func:`rewrite_stroke_ends` have just
    set) are left alone. Returns the
    machine and the guards whose threshold changed.
    """
    if margin < 0:
        raise ValueError(f"clearance margin must be non-negative, got {margin}")
    clearance = {env.feature_index(name) for name in env.clearance_features}
    if not clearance:
        return machine, []
    success = lambda candidate: success_rate(env, candidate, params, inits, caps)
    required = success(machine)
    changes: list[TightenedGuard] = []
    for transition in machine.transitions:
        guard = transition.guard
        if (transition.source == START or not isinstance(guard, Threshold) or guard.op != "<="
                or guard.feature not in clearance or guard.threshold <= 0
                or (transition.source, transition.target) in skip):
            continue

        def with_threshold(value: float, edge: Transition = transition) -> StateMachine:
            return machine.replace_guard(edge.source, edge.target, replace(edge.guard, threshold=value))

        low, high = 0.0, float(guard.threshold)  # success(high) ≥ required; low is not known to be
        if success(with_threshold(low)) >= required:
            high = low
        else:
            high = passing_boundary(lambda v: success(with_threshold(v)) >= required, low, high, bisection_steps)
        tightened = high + margin
        if tightened < guard.threshold or (tightened > guard.threshold + RAISE_TOLERANCE
                                           and success(with_threshold(tightened)) >= required):
            machine = with_threshold(tightened)
            changes.append(TightenedGuard(transition.source, transition.target, env.feature_names[guard.feature],
                                          float(guard.threshold), high, tightened))
    return machine, changes
