"""Clearance tightening: guards on obstacle clearances use the room training shows is safe.

A guard ``f ≤ c`` on a clearance feature ``f`` (a free distance to an obstacle, such as the
car's front and back gaps ``d1`` and ``d2``) leaves a mode once the obstacle is ``c`` away. In
the training split's wide spaces a teacher may turn back long before it has to, and EM fits
``c`` to where the teachers turned: nothing in wide spaces penalises a large ``c``. In tighter
spaces the unneeded margins of the strokes add up (on the car, front plus back margin beyond
the spot's free length) and the machine chatters in place. So after learning, each such guard
is moved to the closest approach that the validation episodes (training split) show to be
safe, plus a fixed margin:

    c ← min(c, c_safe + margin),   c_safe = the smallest c' ∈ [0, c] whose machine still has
                                  the learned machine's validation success (bisection).

This reads only training episodes. It is an inductive bias, "use the space, keep a margin",
not part of the thesis' algorithm; environments opt in through ``Env.clearance_features``
and :class:`nsrl.learn.adaptive.AdaptiveConfig` sets the margin (``None`` turns it off).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from nsrl.envs.base import Array, Env, EvalCaps, Params
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import START, StateMachine, Threshold, Transition
from nsrl.rollout import evaluate_batch


@dataclass(frozen=True)
class TightenedGuard:
    """One guard moved by :func:`tighten_clearance_guards`."""

    source: str
    target: str
    feature: str
    learned: float  #: the threshold EM fitted
    closest_safe: float  #: the smallest threshold with the learned validation success
    tightened: float  #: the threshold in the returned machine

    def describe(self) -> str:
        return (f"{self.source} → {self.target}: {self.feature} ≤ {self.learned:.3f} → {self.tightened:.3f} "
                f"(closest safe {self.closest_safe:.3f})")


def tighten_clearance_guards(env: Env, machine: StateMachine, params: Params, inits: Array, caps: EvalCaps,
                             margin: float, bisection_steps: int = 10
                             ) -> tuple[StateMachine, list[TightenedGuard]]:
    """Move every mode-to-mode guard ``f ≤ c`` on one of ``env.clearance_features`` to
    ``min(c, c_safe + margin)``, one guard after another in the machine's order.

    ``c_safe`` is found by bisection on ``[0, c]`` over the episodes ``(params, inits)``: the
    smallest threshold whose success rate is at least the learned machine's. Start guards
    (which only pick the first mode) and compound guards are left alone. Returns the machine
    and the guards whose threshold changed.
    """
    if margin < 0:
        raise ValueError(f"clearance margin must be non-negative, got {margin}")
    clearance = {env.feature_index(name) for name in env.clearance_features}
    if not clearance:
        return machine, []

    def success(candidate: StateMachine) -> float:
        outcome = evaluate_batch(env, compile_machine(candidate), params, inits, caps)
        return float(np.asarray(outcome.success).mean())

    required = success(machine)
    changes: list[TightenedGuard] = []
    for transition in machine.transitions:
        guard = transition.guard
        if (transition.source == START or not isinstance(guard, Threshold) or guard.op != "<="
                or guard.feature not in clearance or guard.threshold <= 0):
            continue

        def with_threshold(value: float, edge: Transition = transition) -> StateMachine:
            return machine.replace_guard(edge.source, edge.target, replace(edge.guard, threshold=value))

        low, high = 0.0, float(guard.threshold)  # success(high) ≥ required; low is not known to be
        if success(with_threshold(low)) >= required:
            high = low
        else:
            for _ in range(bisection_steps):
                middle = 0.5 * (low + high)
                if success(with_threshold(middle)) >= required:
                    high = middle
                else:
                    low = middle
        tightened = min(float(guard.threshold), high + margin)
        if tightened < guard.threshold:
            machine = with_threshold(tightened)
            changes.append(TightenedGuard(transition.source, transition.target, env.feature_names[guard.feature],
                                          float(guard.threshold), high, tightened))
    return machine, changes
