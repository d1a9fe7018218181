"""One start mode: a split of the start that few training episodes take is dropped.

The start pseudo-mode's edges pick the first mode from the initial state (reference §2.8:
the start always switches, to the arg-max guard). EM fits them to where the teachers began,
so a handful of teachers that began differently can leave a split on a feature that, in the
training split, carries little: the car's seed 7 starts in a forward mode with no gap guard
when its initial heading is above 1.594 rad (the heading's noise is ±0.04 rad), and its seed
18 reverses first when the front gap is below 1.83 m (3 % of training spots). Few training
episodes take such a branch, so training says little about it, and in the tighter test spots
it is the branch that fails (seed 7: 0.854 at test, seed 18: 0.922).

So after learning, where the start has edges to more than one mode, every start edge but the
one to the mode most validation episodes begin in is dropped, if the validation success holds:

    start → m_major only,   m_major = the most common first mode over the validation episodes

The remaining edge's guard is kept as it is; as the start's only edge it always fires. This
reads only training episodes. It is an inductive bias (Occam's razor on the start, as edge
pruning is on the other edges), not part of the thesis' algorithm; environments opt in
through ``LearnDefaults.budget`` (``single_start``), the car does.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace

import jax
import numpy as np

from nsrl.envs.base import Array, Env, EvalCaps, Params
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import END, START, StateMachine, guard_to_text
from nsrl.evaluation import success_rate
from nsrl.rollout import record_rollout


@dataclass(frozen=True)
class StartChoice:
    """What :func:`keep_majority_start` did."""

    mode: str  #: the start's only target now
    share: float  #: the fraction of the episodes that began in it
    dropped: tuple[str, ...]  #: the start edges dropped, as text

    def describe(self) -> str:
        return (f"start → {self.mode} for every episode ({100 * self.share:.1f} % began there); dropped "
                + "; ".join(self.dropped))


def first_modes(env: Env, machine: StateMachine, params: Params, inits: Array, caps: EvalCaps) -> list[str]:
    """The mode each episode ``(params, inits)`` begins in (``end`` if the start ends it)."""
    arrays = compile_machine(machine)
    runs = jax.vmap(lambda p, x: record_rollout(env, arrays, p, x, caps, 1))(params, inits)
    names = machine.mode_names
    return [names[i] if i < len(names) else END for i in np.asarray(runs.modes[:, 0]).tolist()]


def keep_majority_start(env: Env, machine: StateMachine, params: Params, inits: Array, caps: EvalCaps
                        ) -> tuple[StateMachine, StartChoice | None]:
    """Drop every start edge but the one to the most common first mode over the episodes
    ``(params, inits)`` (ties: the lower-numbered mode), if the success rate over them stays
    at least the learned machine's. Returns the machine and what was done (``None``: the
    start has edges to one mode only, or the success rate would drop)."""
    starts = [t for t in machine.transitions if t.source == START]
    if len({t.target for t in starts}) < 2:
        return machine, None
    counts = Counter(first_modes(env, machine, params, inits, caps))
    order = {m.name: i for i, m in enumerate(machine.modes)}
    major = min(counts, key=lambda name: (-counts[name], order.get(name, len(order))))
    if major == END:
        return machine, None
    kept = tuple(t for t in machine.transitions if t.source != START or t.target == major)
    candidate = replace(machine, transitions=kept)

    if success_rate(env, candidate, params, inits, caps) < success_rate(env, machine, params, inits, caps):
        return machine, None
    dropped = tuple(f"start → {t.target} if {guard_to_text(t.guard, machine.feature_names)}"
                    for t in starts if t.target != major)
    return candidate, StartChoice(major, counts[major] / sum(counts.values()), dropped)
