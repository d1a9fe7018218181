"""Reference interpreter of state-machine policies in pure Python (no JAX, no NumPy).

It defines the policy semantics that the batched JAX executor
(:mod:`nsrl.programs.executor`) must reproduce, and lets a policy run on a robot or in
another program with the standard library alone::

    policy = Interpreter(StateMachine.load("policy.json"))
    policy.reset()
    while (action := policy.act(features)) is not None:
        ...

One call of :meth:`Interpreter.act` is one control step (reference §2.8):

1. if the current mode has run ``steps_per_mode`` steps, force a switch to the target of
   its largest-valued outgoing guard, whatever that value;
2. otherwise evaluate the current mode's outgoing guards on the current features and switch
   to the largest-valued target if its value is ≥ 0 (thesis eq. 3.1; ties go to the
   lower-numbered target, ``end`` last); the start pseudo-mode always switches;
3. at most one switch per step;
4. return the (new) mode's action, or ``None`` when the machine enters ``end`` or would
   exceed ``max_switches`` mode entries.
"""

from __future__ import annotations

from nsrl.programs.statemachine import END, START, StateMachine


class Interpreter:
    """Step-by-step executor of a :class:`StateMachine`."""

    def __init__(self, machine: StateMachine, steps_per_mode: int | None = None,
                 max_switches: int | None = None) -> None:
        self.machine = machine
        self.steps_per_mode = steps_per_mode
        self.max_switches = max_switches
        self._outgoing = {s: machine.outgoing(s) for s in (START,) + machine.mode_names}
        self._modes = {m.name: m for m in machine.modes}
        self.reset()

    def reset(self) -> None:
        """Return to the start pseudo-mode."""
        self.mode = START
        self.steps_in_mode = 0
        self.switches = 0
        self.finished = False

    def _best(self, features: list[float]) -> tuple[str | None, float]:
        best_target, best_value = None, float("-inf")
        for t in self._outgoing[self.mode]:
            value = t.guard.value(features)
            if value > best_value:  # strict: ties keep the earlier (lower-numbered) target
                best_target, best_value = t.target, value
        return best_target, best_value

    def act(self, features: list[float] | tuple[float, ...]) -> list[float] | None:
        """One control step: maybe switch, then return the mode's action (None = stop)."""
        if self.finished:
            return None
        features = [float(f) for f in features]
        target, value = self._best(features)
        forced = (self.mode != START and self.steps_per_mode is not None
                  and self.steps_in_mode >= self.steps_per_mode)
        if target is not None and (self.mode == START or forced or value >= 0.0):
            self.mode, self.steps_in_mode = target, 0
            self.switches += 1
        elif self.mode == START:
            self.finished = True  # no start transition can ever be taken
            return None
        if self.mode == END or (self.max_switches is not None and self.switches > self.max_switches):
            self.finished = True
            return None
        self.steps_in_mode += 1
        return self._modes[self.mode].action(features)
