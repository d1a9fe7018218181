"""``nsrl edit``: change a policy's thresholds or mode actions by name and save the result.

A state machine is meant to be modified by hand (thesis §6.4.2): this command makes the
common edits reproducible and records them in the output's provenance, so an edited policy
never passes for a learned one. Editing the JSON file directly works just as well.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace
from pathlib import Path

from nsrl.cli.common import load_policy
from nsrl.cli.verify_cmd import edit_thresholds
from nsrl.errors import UserInputError
from nsrl.programs.statemachine import StateMachine, to_text


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("edit", help="set guard thresholds or mode actions of a policy and save a copy")
    p.add_argument("policy", help="policy JSON file")
    p.add_argument("--set-threshold", action="append", metavar="FROM:TO=VALUE",
                   help="threshold of the single-atom guard on edge FROM → TO (e.g. m0:m2=0.3; repeatable)")
    p.add_argument("--set-action", action="append", metavar="MODE=A1,A2,...",
                   help="constant action of a mode (e.g. m0=5,5; repeatable)")
    p.add_argument("--out", required=True, help="where to write the edited policy")
    p.set_defaults(func=run)


def set_actions(machine: StateMachine, edits: list[str] | None) -> StateMachine:
    """``machine`` with the constant actions of modes replaced, from ``MODE=A1,A2,...`` texts."""
    for text in edits or []:
        name, sep, values = text.partition("=")
        name = name.strip()
        try:
            action = [float(v) for v in values.split(",")] if sep else []
        except ValueError:
            action = []
        if not action or not all(math.isfinite(a) for a in action):
            raise UserInputError(f"--set-action {text!r}: expected MODE=A1,A2,... with finite numbers")
        if name not in machine.mode_names:
            raise UserInputError(f"--set-action {text!r}: no mode {name!r}; modes: {', '.join(machine.mode_names)}")
        if len(action) != len(machine.action_names):
            raise UserInputError(f"--set-action {text!r}: {len(machine.action_names)} action components "
                                 f"({', '.join(machine.action_names)}) expected, got {len(action)}")
        machine = machine.replace_mode(name, action)
    return machine


def run(args: argparse.Namespace) -> int:
    if not args.set_threshold and not args.set_action:
        raise UserInputError("nothing to edit: give --set-threshold and/or --set-action")
    original = load_policy(args.policy)
    edited = set_actions(edit_thresholds(original, args.set_threshold), args.set_action)
    edits = [f"threshold {e}" for e in args.set_threshold or []] + [f"action {e}" for e in args.set_action or []]
    provenance = dict(original.provenance)
    provenance["edited"] = {"from": str(args.policy), "edits": edits,
                            "command": "nsrl edit " + " ".join(
                                [str(args.policy)] + [f"--set-threshold {e}" for e in args.set_threshold or []]
                                + [f"--set-action {e}" for e in args.set_action or []] + ["--out", str(args.out)])}
    edited = replace(edited, provenance=provenance)
    out = Path(args.out)
    if not out.resolve().parent.is_dir():
        raise UserInputError(f"cannot write {args.out!r}: its directory does not exist")
    edited.save(out)
    print(to_text(edited))
    print(f"wrote {out}")
    return 0
