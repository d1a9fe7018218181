"""Guard centering: each threshold moves to the middle of the range that training shows safe.

EM fits a guard's threshold to where the teachers switched, and any threshold that lets the
validation episodes (training split) succeed is as good as another to training. Many lie at
an edge of that range: one step further and a stroke ends too early or too late for the
gait to work. A harder test setting shifts the trajectories, and a threshold at the edge is
the first to fall off it. The swimmer's seed 12 ends its ``m3`` stroke on ``theta3 ≥ 1.118``,
0.08 rad from where its validation episodes stop swimming (1.194); with the test's shorter
links its strokes are over sooner, a cycle covers 0.34 units instead of 0.74, and it swims
8.6 of the 10 units in the 50 s.

So after learning, one atom ``f ≤ c`` or ``f ≥ c`` of a mode-to-mode guard at a time (the
others as they stand), the interval of thresholds around ``c`` that keeps the validation
success is searched, within the values ``f`` takes over the validation episodes, and the
threshold moves to its middle, the largest margin training can show either way:

    [lo, hi] ∋ c = the thresholds whose machine keeps the validation success
                   (from c outwards: a scan of SCAN_STEPS to the edge of f's range, then
                   BISECTIONS halvings of the first failing step)
    c ← (lo + hi) / 2      (where that keeps the validation success)

An atom that the validation episodes bound on neither side (any value in ``f``'s range
succeeds) is left as it is: training says nothing about where it belongs; so is a machine
that succeeds in no validation episode. Start edges are
left too: the start always switches, to the largest guard. This reads only training
episodes. It is an inductive bias (maximum margin), not part of the thesis' algorithm, and
it is off on every benchmark (``AdaptiveConfig.center_guards``, ``nsrl train --center-guards
on``): on the swimmer it mended seeds 10 and 12 (0.060 and 0.000 → 1.000 at test) and broke seeds 0 and 15
(1.000 → 0.000) and held-out seed 18 (0.543 → 0.003); training success does not tell good
margins from bad ones there (docs/benchmarks/swimmer.md, session 29).
"""

from __future__ import annotations

from collections.abc import Collection, Iterator
from dataclasses import asdict, dataclass, replace

import numpy as np

from nsrl.envs.base import Array, Env, EvalCaps, Params
from nsrl.evaluation import record_episodes, success_rate
from nsrl.learn.boundary import passing_boundary
from nsrl.programs.statemachine import END, START, And, Guard, Or, StateMachine, Threshold

#: scan steps from the learned threshold to the edge of the feature's range, each side
SCAN_STEPS = 6
#: halvings of the first failing scan step
BISECTIONS = 3

Path = tuple[int, ...]  # child indices from a guard's root to one of its atoms


@dataclass(frozen=True)
class CenteredAtom:
    """One atom :func:`center_guards` moved, with the interval it searched."""

    source: str
    target: str
    feature: str
    op: str
    learned: float  #: the threshold before centering
    low: float  #: the lowest threshold found to keep the validation success
    high: float  #: the highest
    low_open: bool  #: ``low`` is the edge of the feature's range, not a failing threshold
    high_open: bool
    centered: float  #: the threshold now, ``(low + high) / 2``

    def to_dict(self) -> dict:
        return asdict(self)

    def to_text(self) -> str:
        low = f"{self.low:.3f}" + (" (range edge)" if self.low_open else "")
        high = f"{self.high:.3f}" + (" (range edge)" if self.high_open else "")
        return (f"{self.source} → {self.target}: {self.feature} {self.op} {self.learned:.3f} → {self.centered:.3f} "
                f"(succeeds on [{low}, {high}])")


def _atoms(guard: Guard, path: Path = ()) -> Iterator[tuple[Path, Guard]]:
    if isinstance(guard, (And, Or)):
        for k, child in enumerate(guard.children):
            yield from _atoms(child, path + (k,))
    else:
        yield path, guard


def _with_atom(guard: Guard, path: Path, atom: Guard) -> Guard:
    if not path:
        return atom
    assert isinstance(guard, (And, Or))
    children = list(guard.children)
    children[path[0]] = _with_atom(children[path[0]], path[1:], atom)
    return type(guard)(tuple(children))


def _atom(machine: StateMachine, edge: int, path: Path) -> Threshold:
    atom = dict(_atoms(machine.transitions[edge].guard))[path]
    assert isinstance(atom, Threshold)
    return atom


def with_threshold(machine: StateMachine, edge: int, path: Path, threshold: float) -> StateMachine:
    """``machine`` with the atom at ``path`` of transition ``edge`` set to ``threshold``."""
    transitions = list(machine.transitions)
    t = transitions[edge]
    atom = replace(_atom(machine, edge, path), threshold=float(threshold))
    transitions[edge] = replace(t, guard=_with_atom(t.guard, path, atom))
    return replace(machine, transitions=tuple(transitions))


def feature_ranges(env: Env, machine: StateMachine, params: Params, inits: Array, caps: EvalCaps
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The smallest and largest value of each feature over the episodes ``(params, inits)``."""
    recorded = record_episodes(env, machine, params, inits, caps, caps.max_steps)
    reached = recorded.features[recorded.states_taken()]
    return reached.min(axis=0), reached.max(axis=0)


def _edge_of_success(keeps, learned: float, bound: float) -> tuple[float, bool]:
    """The threshold farthest from ``learned`` towards ``bound`` that ``keeps`` the success,
    and whether it is ``bound`` itself (no failing threshold found on that side)."""
    good = learned
    for k in range(1, SCAN_STEPS + 1):
        value = learned + (bound - learned) * k / SCAN_STEPS
        if keeps(value):
            good = value
            continue
        return passing_boundary(keeps, value, good, BISECTIONS), False
    return good, True


def center_guards(env: Env, machine: StateMachine, params: Params, inits: Array, caps: EvalCaps,
                  features: Collection[int] | None = None) -> tuple[StateMachine, list[CenteredAtom]]:
    """Move each threshold atom of the mode-to-mode guards (on ``features`` only, where given),
    in order, to the middle of the interval of thresholds whose machine keeps the success rate
    over the episodes ``(params, inits)`` at least the learned machine's (module docstring).
    Returns the machine and the atoms moved."""
    def success(m: StateMachine) -> float:
        return success_rate(env, m, params, inits, caps)

    required = success(machine)
    if required == 0.0:
        return machine, []  # every threshold keeps a success rate of 0: no evidence anywhere
    lowest, highest = feature_ranges(env, machine, params, inits, caps)
    centered: list[CenteredAtom] = []
    for edge, t in enumerate(machine.transitions):
        if t.source == START or t.target == END:
            continue
        for path, atom in list(_atoms(t.guard)):
            if not isinstance(atom, Threshold) or (features is not None and atom.feature not in features):
                continue
            learned = _atom(machine, edge, path).threshold
            f = atom.feature

            def keeps(value: float, m: StateMachine = machine) -> bool:
                return success(with_threshold(m, edge, path, value)) >= required

            high, high_open = _edge_of_success(keeps, learned, max(float(highest[f]), learned))
            low, low_open = _edge_of_success(keeps, learned, min(float(lowest[f]), learned))
            if low_open and high_open:
                continue  # unbounded by the episodes: no evidence where it belongs
            middle = (low + high) / 2
            if abs(middle - learned) < 1e-9 or not keeps(middle):
                continue
            machine = with_threshold(machine, edge, path, middle)
            centered.append(CenteredAtom(t.source, t.target, env.feature_names[f], atom.op, learned,
                                         low, high, low_open, high_open, middle))
    return machine, centered
