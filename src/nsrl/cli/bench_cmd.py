"""``nsrl bench control``: learn and evaluate the control benchmarks, write a results table."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from nsrl.cli import CLIError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmark tables (learn, evaluate, tabulate, plot)")
    which = p.add_subparsers(dest="suite", required=True, parser_class=type(p))
    c = which.add_parser("control", help="the control benchmarks of thesis chapter 6")
    c.add_argument("--envs", nargs="+", default=None, metavar="ENV",
                   help="benchmarks, space- or comma-separated (default: all eight)")
    c.add_argument("--seeds", nargs="+", default=["0"], metavar="SEED", help="seeds (default: 0)")
    c.add_argument("--methods", nargs="+", default=["adaptive"], metavar="METHOD",
                   help="learning methods from the method registry (default: adaptive)")
    c.add_argument("--episodes", type=int, default=1000, help="rollouts per split (default: %(default)s)")
    c.add_argument("--budget", default="default",
                   help="learning budget: one spec for every method (default, or smoke: tiny, for tests) or "
                        "space-separated METHOD:SPEC entries, e.g. 'ppo:timesteps=60000,configs=1,seeds=1 "
                        "direct-opt:time_cap_s=90 adaptive:cached' (cached: tabulate the finished run already "
                        "in OUT, learn nothing)")
    c.add_argument("--out", required=True, help="output directory (run dirs, results.md, results.json)")
    c.add_argument("--no-plots", action="store_true")
    c.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from nsrl.bench.control import BENCHMARKS, parse_list, run_control

    envs = parse_list(args.envs) or list(BENCHMARKS)
    try:
        seeds = [int(s) for s in parse_list(args.seeds)]
    except ValueError:
        raise CLIError(f"--seeds: expected integers, got {' '.join(args.seeds)!r}") from None
    if not seeds:
        raise CLIError("--seeds: no seed given")
    methods = parse_list(args.methods)
    command = "nsrl " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["bench"] else ""
    out = Path(args.out)
    run_control(envs, seeds, methods, out, episodes=args.episodes, budget=args.budget,
                plots=not args.no_plots, command=command)
    print(f"wrote {out / 'results.md'} and {out / 'results.json'}")
    return 0
