"""``nsrl bench comm-study``: the generalization and noisy-communication studies and attention maps.

Registered under ``nsrl bench`` by :mod:`nsrl.cli.bench_cmd`; the work is done by
:func:`nsrl.bench.comm_studies.run_studies`.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

from nsrl.cli import CLIError


def add_parser(which: argparse._SubParsersAction) -> None:
    """Add the ``comm-study`` suite to the sub-parsers of ``nsrl bench``."""
    from nsrl.bench.comm_studies import DEFAULT_ATTENTION_STEP, DEFAULT_GROUP_SIZES, DEFAULT_LINK_FAILURES, STUDIES

    s = which.add_parser("comm-study", help="generalization to other group sizes, noisy communication and "
                                            "attention maps (thesis §7.7) of models trained by `bench comm`")
    s.add_argument("--out", required=True, help="the output directory of `nsrl bench comm` (models are read "
                                                "from OUT/TASK/models; results go to OUT/TASK/studies)")
    s.add_argument("--task", default="random-grid", help="multi-agent task (default: %(default)s; the "
                                                         "generalization study needs random-grid)")
    s.add_argument("--methods", nargs="+", default=None, metavar="METHOD",
                   help="methods from the communication-method registry (default: tf-full, hard-attn, dist, "
                        "no-comm; a program method synthesises its program unless `bench comm` already did "
                        "with the same settings)")
    s.add_argument("--studies", nargs="+", default=None, metavar="STUDY",
                   help=f"which studies: {', '.join(STUDIES)} (default: all)")
    s.add_argument("--episodes", nargs="+", default=[], metavar="SPEC",
                   help="training budgets of the models to load, as for `bench comm` (N, TASK=N, TASK/METHOD=N)")
    s.add_argument("--synth", nargs="+", default=[], metavar="KEY=VALUE",
                   help="synthesis budget of the program methods, as for `bench comm` (the table's, so that its "
                        "programs are found)")
    s.add_argument("--agents", nargs="+", default=None, metavar="N",
                   help="agents per group: N, or A,B,C for the left, middle and right groups (default: "
                        f"{' '.join(map(str, DEFAULT_GROUP_SIZES))})")
    s.add_argument("--link-failure", nargs="+", default=None, metavar="P",
                   help="probabilities that a link fails at a step, in [0, 1] (default: "
                        f"{' '.join(f'{p:g}' for p in DEFAULT_LINK_FAILURES)})")
    s.add_argument("--eval-episodes", type=int, help="test episodes per setting (default: the task's, 20)")
    s.add_argument("--eval-seed", type=int, default=0, help="seed of the test episodes (default: %(default)s)")
    s.add_argument("--table-eval-episodes", type=int,
                   help="test episodes per setting of the `bench comm` table, so that its saved evaluations "
                        "are found (default: the task's)")
    s.add_argument("--train-seed", type=int, help="training seed of the models (default: the original's)")
    s.add_argument("--receiver", type=int, default=0, help="agent slot whose attention is drawn (default: 0)")
    s.add_argument("--step", type=int, default=DEFAULT_ATTENTION_STEP,
                   help="step of the plotted test episode for the attention maps (default: %(default)s)")
    s.add_argument("--no-plots", action="store_true", help="write only the JSON and Markdown of the studies")
    s.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from nsrl.bench.comm import BudgetSpec
    from nsrl.bench.comm_methods import ProgramBudget
    from nsrl.bench.comm_studies import (
        DEFAULT_GROUP_SIZES,
        DEFAULT_LINK_FAILURES,
        DEFAULT_METHODS,
        STUDIES,
        run_studies,
    )
    from nsrl.bench.control import parse_list

    methods = parse_list(args.methods) or list(DEFAULT_METHODS)
    studies = parse_list(args.studies) or list(STUDIES)
    agents = args.agents or [str(n) for n in DEFAULT_GROUP_SIZES]  # A,B,C entries keep their commas
    try:
        failures = ([float(p) for p in parse_list(args.link_failure)] if args.link_failure
                    else list(DEFAULT_LINK_FAILURES))
    except ValueError:
        raise CLIError(f"--link-failure: expected numbers, got {' '.join(args.link_failure)!r}") from None
    command = "nsrl " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["bench"] else ""
    written = run_studies(args.task, methods, Path(args.out), studies, BudgetSpec(args.episodes), agents,
                          failures, eval_episodes=args.eval_episodes, eval_seed=args.eval_seed,
                          train_seed=args.train_seed, table_eval_episodes=args.table_eval_episodes,
                          receiver=args.receiver, attention_step=args.step, plots=not args.no_plots,
                          command=command, programs=ProgramBudget.parse(args.synth))
    for paths in written.values():
        print("wrote " + ", ".join(str(p) for p in paths))
    return 0
