"""``nsrl bench control`` and ``nsrl bench comm``: learn, evaluate, write results tables and plots."""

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
    c.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="runs learned at once, each in its own process (default: %(default)s; e.g. 2 on a "
                        "2-core machine; each takes up to about 2.3 GB)")
    c.add_argument("--no-plots", action="store_true")
    c.set_defaults(func=run)

    m = which.add_parser("comm", help="the multi-agent communication baselines of thesis Figure 7-2")
    m.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                   help="multi-agent tasks, space- or comma-separated (default: random-cross, random-grid, "
                        "unlabeled-goals)")
    m.add_argument("--methods", nargs="+", default=None, metavar="METHOD",
                   help="methods from the communication-method registry (default: the methods of Figure 7-2: "
                        "tf-full, hard-attn, dist, dt, dt-retrained, det-prog, det-prog-retrained, prog, "
                        "prog-retrained, no-comm)")
    m.add_argument("--episodes", nargs="+", default=[], metavar="SPEC",
                   help="training budgets: N, TASK=N or TASK/METHOD=N, several budgets comma-separated "
                        "(default: the task's, 10000; dist as the original)")
    m.add_argument("--budget", default="default", help="default, or smoke (4 training episodes, 2 test "
                                                       "episodes per setting, a tiny synthesis; for tests)")
    m.add_argument("--synth", nargs="+", default=[], metavar="KEY=VALUE",
                   help="synthesis budget of the program methods, comma-separated KEY=VALUE: steps (MCMC "
                        "proposals, 10000), rollouts (teacher rollouts in the dataset, 300), states (states "
                        "kept per rollout, 10), restarts (chains, 4), retrain (retraining episodes, 1000), "
                        "lam (λ̃, 0.3/0.5/0.7/1.0), rules (K, 2/3/4/5), validation (episodes per "
                        "cross-validation point, 20), seed (0); a grid of several lam or rules values "
                        "(joined by /) is cross-validated, e.g. steps=400,rollouts=60,lam=0.5,rules=5")
    m.add_argument("--eval-episodes", type=int, help="test episodes per setting (default: the task's: 20, "
                                                     "unlabeled goals 100)")
    m.add_argument("--eval-seed", type=int, default=0, help="seed of the test episodes (default: %(default)s)")
    m.add_argument("--train-seed", type=int, help="training seed of every task (default: the original's, "
                                                  "2 / 5 / 2)")
    m.add_argument("--out", required=True, help="output directory (models, results.md, results.json, plots)")
    m.add_argument("--reevaluate", action="store_true", help="evaluate again even where a saved evaluation "
                                                             "of the same model exists")
    m.add_argument("--no-plots", action="store_true")
    m.add_argument("--progress", action="store_true", help="progress bars while training")
    m.set_defaults(func=run_comm_table)

    from nsrl.cli.comm_study_cmd import add_parser as add_comm_study

    add_comm_study(which)  # nsrl bench comm-study (thesis §7.7)


def _command() -> str:
    return "nsrl " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["bench"] else ""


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
    command = _command()
    out = Path(args.out)
    run_control(envs, seeds, methods, out, episodes=args.episodes, budget=args.budget,
                plots=not args.no_plots, command=command, jobs=args.jobs)
    print(f"wrote {out / 'results.md'} and {out / 'results.json'}")
    return 0


def run_comm_table(args: argparse.Namespace) -> int:
    from nsrl.bench.comm import METHODS, BudgetSpec, default_tasks, run_comm
    from nsrl.bench.comm_methods import SMOKE_PROGRAM_BUDGET, ProgramBudget
    from nsrl.bench.control import parse_list

    tasks = parse_list(args.tasks) or default_tasks()
    methods = parse_list(args.methods) or list(METHODS)
    budgets = BudgetSpec(args.episodes, args.budget)  # entries keep their commas (several budgets)
    programs = ProgramBudget.parse(args.synth, SMOKE_PROGRAM_BUDGET if args.budget == "smoke" else None)
    seeds = None if args.train_seed is None else dict.fromkeys(tasks, args.train_seed)
    out = Path(args.out)
    run_comm(tasks, methods, out, budgets, eval_episodes=args.eval_episodes, eval_seed=args.eval_seed,
             train_seeds=seeds, plots=not args.no_plots, progress=args.progress,
             reevaluate=args.reevaluate, command=_command(), programs=programs)
    print(f"wrote {out / 'results.md'} and {out / 'results.json'}")
    return 0
