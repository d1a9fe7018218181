"""Learned programs as plain data: state machines (and, later, attention programs)."""

from nsrl.programs.statemachine import (
    END, FORMAT, START, And, Linear, Mode, Or, PolicyFormatError, StateMachine, Threshold,
    Transition, to_text,
)

__all__ = ["END", "FORMAT", "START", "And", "Linear", "Mode", "Or", "PolicyFormatError",
           "StateMachine", "Threshold", "Transition", "to_text"]
