"""``nsrl eval POLICY``: success fraction and errors over many rollouts."""

from __future__ import annotations

import argparse
import json

from nsrl.cli.common import add_env_args, env_for, load_policy, split_from_args
from nsrl.errors import UserInputError
from nsrl.evaluation import check_compatible, evaluate


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate a state-machine policy on a split")
    p.add_argument("policy", help="policy JSON file")
    add_env_args(p)
    p.add_argument("--rollouts", type=int, default=1000, help="number of rollouts (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the episode draw (default: %(default)s; the eval.json of `nsrl train` "
                        "and `nsrl bench control` use 1)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    machine = load_policy(args.policy)
    env = env_for(args.env, machine)
    check_compatible(env, machine)
    if args.rollouts <= 0:
        raise UserInputError(f"--rollouts must be positive, got {args.rollouts}")
    summary = evaluate(env, machine, split_from_args(args.split, args.param, env), args.rollouts, args.seed)
    print(json.dumps(summary.to_dict(), indent=2) if args.json else summary.to_text())
    return 0
