"""``nsrl synth-comm TEACHER_DIR --out DIR``: a neurosymbolic transformer from a teacher.

Synthesises an attention program from a ``train-comm`` tf-full teacher by MCMC (thesis
§5.2), prints it, evaluates the teacher with it (``prog``), retrains the transformer with
the program in place (``prog-retrained``) and evaluates again. ``--method det-prog`` keeps
only deterministic rules, ``--method dt`` fits the decision-tree baseline instead;
``--cross-validate`` chooses λ̃ and K over a grid (§7.6).
"""

from __future__ import annotations

import argparse

from nsrl.errors import UserInputError
from nsrl.learn.attention_pipeline import METHODS, run_pipeline
from nsrl.learn.attention_retrain import RETRAIN_EPISODES
from nsrl.learn.attention_synth import LAMBDA_GRID, RULES_GRID, SynthConfig


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x]
    except ValueError:
        raise UserInputError(f"expected comma-separated numbers, got {text!r}") from None


def _ints(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x]
    except ValueError:
        raise UserInputError(f"expected comma-separated integers, got {text!r}") from None


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("synth-comm", help="synthesise an attention program from a teacher, retrain, evaluate")
    p.add_argument("teacher_dir", help="a train-comm tf-full output directory")
    p.add_argument("--out", required=True, help="output directory (program.json, program.txt, retrained/, eval.json)")
    p.add_argument("--method", default="prog", choices=METHODS,
                   help="prog (random and argmax rules), det-prog (argmax rules only), dt (decision tree) "
                        "(default: %(default)s)")
    d = SynthConfig()
    p.add_argument("--steps", type=int, default=d.steps, help="MCMC proposals in all (default: %(default)s)")
    p.add_argument("--rollouts", type=int, default=d.rollouts, help="teacher rollouts in the dataset (default: %(default)s)")
    p.add_argument("--states-per-rollout", type=int, default=d.states_per_rollout,
                   help="evenly spaced steps kept per rollout (default: %(default)s)")
    p.add_argument("--lam", type=float, help="λ̃, the weight of the degree term (default: 0.5; unlabeled goals 0.7)")
    p.add_argument("--rules", type=int, help="K rules per round (default: the task's degree bound d0)")
    p.add_argument("--features", default=d.features, choices=("polar", "quadratic"),
                   help="feature map φ of thesis §7.6 (default: %(default)s)")
    p.add_argument("--restarts", type=int, default=d.restarts, help="parallel MCMC chains (default: %(default)s)")
    p.add_argument("--retrain-episodes", type=int, default=RETRAIN_EPISODES,
                   help="episodes of retraining with the program in place, 0 for none (default: %(default)s)")
    p.add_argument("--eval-episodes", type=int, help="test episodes per setting (default: the task's)")
    p.add_argument("--cross-validate", action="store_true", help="choose λ̃ and K by validation loss (§7.6)")
    p.add_argument("--lams", default=",".join(map(str, LAMBDA_GRID)), help="λ̃ grid (default: %(default)s)")
    p.add_argument("--rules-grid", default=",".join(map(str, RULES_GRID)), help="K grid (default: %(default)s)")
    p.add_argument("--program", help="use this program.json instead of synthesising one (then retrain, evaluate)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    config = SynthConfig(steps=args.steps, rollouts=args.rollouts, states_per_rollout=args.states_per_rollout,
                         lam=args.lam, rules=args.rules, features=args.features, restarts=args.restarts)
    if args.eval_episodes is not None and args.eval_episodes < 1:
        raise UserInputError(f"--eval-episodes must be at least 1, got {args.eval_episodes}")
    result = run_pipeline(args.teacher_dir, args.out, args.method, config, args.retrain_episodes,
                          args.eval_episodes, args.seed, args.cross_validate, _floats(args.lams),
                          _ints(args.rules_grid), progress=not args.quiet,
                          program_path=args.program)
    summary = ", ".join(f"{e.baseline} loss {e.summary['loss'].mean:.3f} (in {e.summary['max_in_degree'].mean:.2f}, "
                        f"out {e.summary['max_out_degree'].mean:.2f})" for e in result.evaluations)
    print(f"{result.method}: {summary}; results in {args.out}")
    return 0
