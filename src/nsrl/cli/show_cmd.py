"""``nsrl show POLICY``: print a policy as text (thesis Fig. 1-3 style) or DOT, or draw it."""

from __future__ import annotations

import argparse

from nsrl.cli.common import load_policy
from nsrl.programs.dot import render_png, to_dot
from nsrl.programs.statemachine import to_text


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("show", help="print a state-machine policy as text or Graphviz DOT, or draw it")
    p.add_argument("policy", help="policy JSON file")
    p.add_argument("--dot", action="store_true", help="print the Graphviz DOT form instead of text")
    p.add_argument("--png", metavar="FILE", help="draw the machine to a PNG file (needs Graphviz 'dot')")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    machine = load_policy(args.policy)
    if args.png:
        print(f"wrote {render_png(machine, args.png)}")
    if args.dot:
        print(to_dot(machine), end="")
    elif not args.png:
        print(to_text(machine))
    return 0
