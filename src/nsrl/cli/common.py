"""Argument helpers shared by the sub-commands."""

from __future__ import annotations

import argparse
import math
from typing import Any

from nsrl.envs import Env, make
from nsrl.errors import UserInputError
from nsrl.programs.statemachine import StateMachine


def parse_param(text: str, flag: str = "--param") -> tuple[str, float | tuple[float, float]]:
    """``name=value`` or ``name=low:high`` → ``(name, value or (low, high))``; errors name
    ``flag``, the option the text came from."""
    if "=" not in text:
        raise UserInputError(f"{flag} {text!r}: expected NAME=VALUE or NAME=LOW:HIGH")
    name, _, value = text.partition("=")
    try:
        if ":" in value:
            low, high = (float(v) for v in value.split(":", 1))
            if not (math.isfinite(low) and math.isfinite(high)) or low > high:
                raise UserInputError(f"{flag} {text!r}: impossible range")
            return name.strip(), (low, high)
        number = float(value)
    except UserInputError:  # a ValueError too, but already the right message
        raise
    except ValueError:
        raise UserInputError(f"{flag} {text!r}: {value!r} is not a number") from None
    if not math.isfinite(number):
        raise UserInputError(f"{flag} {text!r}: value must be finite")
    return name.strip(), number


def split_from_args(split: str, params: list[str] | None, env: Env | None = None) -> Any:
    """The split name, or the ranges given by ``--param`` overrides.

    With ``env``, the overrides replace just the parameters they name in ``split``'s ranges;
    without it, they override the training ranges.
    """
    if not params:
        return split
    ranges: dict[str, Any] = {}
    for p in params:
        name, value = parse_param(p)
        ranges[name] = value
    return env.resolve_split(split, ranges) if env is not None else ranges


def load_policy(path: str) -> StateMachine:
    return StateMachine.load(path)


def env_for(name: str | None, machine: StateMachine | None = None) -> Env:
    """The environment named on the command line, else the one the policy names."""
    chosen = name or (machine.env if machine is not None else None)
    if chosen is None:
        raise UserInputError("no environment: pass --env NAME (the policy names none)")
    return make(chosen)


def add_env_args(parser: argparse.ArgumentParser, split_default: str = "test") -> None:
    parser.add_argument("--env", help="environment name (default: the one the policy names)")
    parser.add_argument("--split", default=split_default, help="train, test (default: %(default)s)")
    parser.add_argument("--param", action="append", metavar="NAME=VALUE|NAME=LOW:HIGH",
                        help="fix or re-range an episode parameter (repeatable); the others keep their --split range")
