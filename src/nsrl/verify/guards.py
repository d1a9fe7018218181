"""Guards and switching over any number type (thesis §3.1.1, eq. 3.1; reference §2.8).

:class:`Tables` is a state machine indexed for the verifier: modes ``0..K-1``, the start
pseudo-mode ``K`` as a source, the end pseudo-mode ``K`` as a target, and every source's
outgoing edges in the fixed tie order (modes by index, end last). :func:`guard_value`
evaluates a guard tree with any ``Ops`` back-end. :func:`possible_outcomes` is the interval
version of the switching rule: given enclosures of the outgoing guard values it returns
every outcome (stay, or switch to a target) that *some* point of the enclosure could take
— an over-approximation, which is what both proofs (may-analysis) and refutations
(must-analysis) need, since a branch that is kept although impossible only costs precision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from nsrl.programs.statemachine import END, START, And, Guard, Linear, StateMachine, Threshold
from nsrl.verify.numbers import Number

STAY = -1


def guard_value(ops, guard: Guard, features: list[Number]) -> Number:
    """The real value of ``guard`` at ``features`` (≥ 0: the guard holds)."""
    if isinstance(guard, Threshold):
        x = features[guard.feature]
        return guard.threshold - x if guard.op == "<=" else x - guard.threshold
    if isinstance(guard, Linear):
        if ops.name == "arb":
            norm = ops.sqrt(sum((ops.const(w) * w for w in guard.weights), ops.const(0.0)))
        else:
            norm = math.sqrt(sum(w * w for w in guard.weights))
        total: Number = ops.const(guard.bias)
        for w, x in zip(guard.weights, features):
            if w != 0.0:
                total = total + w * x
        return total / norm
    values = [guard_value(ops, c, features) for c in guard.children]
    combine = ops.minimum if isinstance(guard, And) else ops.maximum
    result = values[0]
    for v in values[1:]:
        result = combine(result, v)
    return result


@dataclass(frozen=True)
class Tables:
    """A :class:`StateMachine` indexed by integers for the verifier's inner loops."""

    machine: StateMachine
    num_modes: int
    #: per mode: constant action (the bias) and optional affine weights (A × F)
    bias: tuple[tuple[float, ...], ...]
    weights: tuple[tuple[tuple[float, ...], ...] | None, ...]
    #: per source 0..K (K = start): ((target index, guard), ...) in tie order; target K = end
    outgoing: tuple[tuple[tuple[int, Guard], ...], ...]

    @classmethod
    def from_machine(cls, machine: StateMachine) -> "Tables":
        k = machine.num_modes
        outgoing = []
        for source in machine.mode_names + (START,):
            edges = []
            for t in machine.outgoing(source):
                target = k if t.target == END else machine.mode_index(t.target)
                edges.append((target, t.guard))
            outgoing.append(tuple(edges))
        return cls(machine, k, tuple(m.bias for m in machine.modes),
                   tuple(m.weights for m in machine.modes), tuple(outgoing))

    @property
    def start(self) -> int:
        return self.num_modes

    @property
    def end(self) -> int:
        return self.num_modes

    def mode_name(self, index: int, as_target: bool = True) -> str:
        if index == self.num_modes:
            return END if as_target else START
        return self.machine.mode_names[index]

    def action(self, ops, mode: int, features: list[Number]) -> list[Number]:
        """Mode ``mode``'s action (thesis §3.1.1: constant or affine in the features)."""
        bias = self.bias[mode]
        rows = self.weights[mode]
        if rows is None:
            return [ops.const(b) for b in bias]
        out = []
        for b, row in zip(bias, rows):
            total: Number = ops.const(b)
            for w, x in zip(row, features):
                if w != 0.0:
                    total = total + w * x
            out.append(total)
        return out

    def reads_features_in_actions(self) -> bool:
        return any(w is not None for w in self.weights)


def possible_outcomes(values: list[Number], at_start: bool, forced: str) -> list[int]:
    """Outcomes some point of the enclosures ``values`` could take (``STAY`` or an edge index).

    ``values`` are enclosures of the outgoing guard values in tie order; ``forced`` is
    ``"no"``, ``"maybe"`` or ``"yes"``: whether the per-mode step cap forces a switch to the
    arg-max (reference §2.8 step 1). Edge ``j`` can be the arg-max unless some earlier edge
    is certainly ≥ it or some later edge certainly > it (ties go to the earlier edge).
    """
    n = len(values)
    if n == 0:
        return [] if at_start else [STAY]

    def can_be_argmax(j: int) -> bool:
        vj = values[j]
        for i in range(n):
            if i < j and bool(vj <= values[i]):
                return False
            if i > j and bool(vj < values[i]):
                return False
        return True

    argmax = [j for j in range(n) if can_be_argmax(j)]
    if at_start or forced == "yes":
        return argmax
    unforced = [j for j in argmax if not bool(values[j] < 0)]
    if all(not bool(v >= 0) for v in values):
        unforced = [STAY] + unforced
    if forced == "maybe":
        return sorted(set(unforced) | set(argmax))
    return unforced


def decide(values: list[float], at_start: bool, forced: bool) -> int:
    """The exact switching decision on floats (the executor's rule): ``STAY`` or an edge index."""
    if not values:
        return STAY
    best = 0
    for j in range(1, len(values)):
        if values[j] > values[best]:
            best = j
    if at_start or forced or values[best] >= 0.0:
        return best
    return STAY
