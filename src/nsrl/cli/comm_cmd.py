"""``nsrl train-comm TASK --out DIR`` and ``nsrl eval-comm DIR``: communication transformers.

``train-comm`` trains the transformer teacher (``tf-full``) or a baseline trained from
scratch (``dist``, ``no-comm``) on a chapter-7 task by backpropagation through the
simulator, with checkpoints in ``DIR`` and ``--resume``; ``--baseline rl-comm`` trains the
RL baseline of thesis §7.7.1 instead (a communication policy trained by policy gradient
alongside the transformer, :mod:`nsrl.learn.comm_rl`). ``eval-comm`` reports the loss and
the communication degrees over the task's test settings; ``--baseline hard-attn``
evaluates a tf-full teacher with top-d0 hard attention.
"""

from __future__ import annotations

import argparse
import json
from collections import deque

from tqdm import tqdm

from nsrl.envs.multiagent import make, names
from nsrl.errors import UserInputError
from nsrl.learn.comm_baselines import BASELINES, POLICY_BASELINES, TEST_TIME_VARIANTS
from nsrl.learn.comm_checkpoint import load_model, read_state
from nsrl.learn.comm_eval import evaluate_comm
from nsrl.learn.comm_rl import CommRLConfig, CommRLTrainer, load_rl
from nsrl.learn.comm_teacher import CommTeacher, CommTeacherConfig, Progress

#: episodes over which the progress bar averages the loss
RUNNING_WINDOW = 50


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-comm", help="train a communication transformer on a multi-agent task")
    p.add_argument("task", help=f"multi-agent task: {', '.join(names())}")
    p.add_argument("--out", required=True, help="output directory (checkpoints, model, state.json)")
    p.add_argument("--episodes", type=int, help="training episodes (default: the task's, 10000)")
    p.add_argument("--baseline", default="tf-full", choices=BASELINES + POLICY_BASELINES,
                   help="tf-full (the teacher), dist (k-nearest-neighbour mask), no-comm, rl-comm "
                        "(communication chosen by a policy trained with policy gradient); hard-attn "
                        "is tf-full evaluated with top-d0 attention (default: %(default)s)")
    p.add_argument("--batch", type=int, default=CommTeacherConfig.batch_size,
                   help="episodes simulated in parallel per update (default: %(default)s)")
    p.add_argument("--checkpoint-every", type=int, default=CommTeacherConfig.checkpoint_every,
                   help="episodes between checkpoints (default: %(default)s)")
    p.add_argument("--degree-bound", type=int, help="d0 for dist (default: the task's)")
    p.add_argument("--padded", action="store_true",
                   help="simulate every episode in the task's full agent slots (vmap over the batch) "
                        "instead of with its real agents only; slower, for comparison")
    p.add_argument("--threads", type=int,
                   help="episode gradients computed at once per update (default: the usable CPU cores; "
                        "the trained model does not depend on it)")
    rl = p.add_argument_group("rl-comm only")
    rl.add_argument("--samples", type=int, help="episodes per task configuration, for the leave-one-out "
                                                "baseline; --batch must be a multiple (default: 2)")
    rl.add_argument("--comm-cost", type=float, help="weight of the selection's max in- plus out-degree "
                                                   "in the policy's per-step cost (default: 0)")
    rl.add_argument("--policy-lr", type=float, help="Adam learning rate of the policy (default: 1e-3)")
    rl.add_argument("--init-from", help="a tf-full train-comm directory whose transformer starts the run")
    p.add_argument("--resume", action="store_true", help="continue the checkpoint in --out")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_train)

    e = sub.add_parser("eval-comm", help="evaluate a trained communication transformer")
    e.add_argument("model_dir", help="a train-comm output directory")
    e.add_argument("--baseline", choices=BASELINES + POLICY_BASELINES,
                   help="test-time attention (default: the one it was trained with)")
    e.add_argument("--degree-bound", type=int, help="d0 for hard-attn and dist (default: the task's)")
    e.add_argument("--episodes", type=int, help="episodes per test setting (default: the task's)")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--greedy", action="store_true",
                   help="rl-comm: take each slot's most likely sender instead of sampling")
    e.add_argument("--json", action="store_true", help="print the result as JSON")
    e.set_defaults(func=run_eval)


def _rl_trainer(args: argparse.Namespace) -> CommRLTrainer:
    """The trainer of ``--baseline rl-comm`` (``--batch`` episodes = configurations × ``--samples``)."""
    for flag, given in (("--padded", args.padded), ("--threads", args.threads is not None)):
        if given:
            raise UserInputError(f"{flag} is not available for rl-comm")
    samples = CommRLConfig.samples if args.samples is None else args.samples
    if samples < 1 or args.batch < 1 or args.batch % samples:
        raise UserInputError(f"--batch ({args.batch}) must be a positive multiple of --samples ({samples})")
    optional = {"comm_cost": args.comm_cost, "policy_learning_rate": args.policy_lr, "init_from": args.init_from}
    return CommRLTrainer(CommRLConfig(episodes=args.episodes, configs=args.batch // samples, samples=samples,
                                      checkpoint_every=args.checkpoint_every, degree_bound=args.degree_bound,
                                      **{k: v for k, v in optional.items() if v is not None}))


def run_train(args: argparse.Namespace) -> int:
    env = make(args.task)
    teacher: CommTeacher | CommRLTrainer
    if args.baseline in POLICY_BASELINES:
        teacher = _rl_trainer(args)
    else:
        given = [f"--{n.replace('_', '-')}" for n in ("samples", "comm_cost", "policy_lr", "init_from")
                 if getattr(args, n) is not None]
        if given:
            raise UserInputError(f"{', '.join(given)}: only for --baseline rl-comm")
        teacher = CommTeacher(CommTeacherConfig(
            baseline=args.baseline, episodes=args.episodes, batch_size=args.batch,
            checkpoint_every=args.checkpoint_every, degree_bound=args.degree_bound,
            compact_agents=not args.padded, parallel_episodes=args.threads))
    config = teacher.config
    total = teacher.total_episodes(env)
    teacher.check_checkpoint_dir(args.out, args.resume)
    done_before = int(read_state(args.out)["episodes_done"]) if args.resume else 0
    recent: deque[float] = deque(maxlen=max(1, RUNNING_WINDOW // config.batch_size))
    bar = tqdm(total=total, initial=min(done_before, total), unit="ep", disable=args.quiet,
               desc=f"{args.task} {args.baseline}")
    # (episodes done, seconds) at the first and the latest update; the reported rate leaves
    # out the first update, which includes compilation
    timing: dict[str, tuple[int, float]] = {}

    def progress(p: Progress) -> None:
        recent.append(p.loss_per_step)
        bar.update(config.batch_size)
        bar.set_postfix(loss=f"{sum(recent) / len(recent):.2f}")
        timing.setdefault("first", (p.episodes_done, p.elapsed_seconds))
        timing["last"] = (p.episodes_done, p.elapsed_seconds)

    try:
        teacher.fit(env, seed=args.seed, checkpoint_dir=args.out, resume=args.resume, callback=progress)
    finally:
        bar.close()
    if not recent:
        print(f"{args.out} already holds {total} trained episodes")
        return 0
    (first_done, first_time), (last_done, last_time) = timing["first"], timing["last"]
    rate = (f", {(last_done - first_done) / (last_time - first_time):.2f} episodes/s after the first update"
            if last_done > first_done else "")
    print(f"trained {args.task} {args.baseline}: {total} episodes (batch {config.batch_size}), "
          f"running loss per step {sum(recent) / len(recent):.3f}{rate}; saved in {args.out}")
    return 0


def run_eval(args: argparse.Namespace) -> int:
    model, state = load_model(args.model_dir)
    env = make(state["task"])
    trained = state["baseline"]
    mask_fn = None
    if trained in POLICY_BASELINES:
        model, policy, state = load_rl(args.model_dir)
        mask_fn = policy.with_greedy(args.greedy)
    elif args.greedy:
        raise UserInputError("--greedy is only for rl-comm models")
    baseline = args.baseline or trained
    allowed = TEST_TIME_VARIANTS.get(trained, (trained,))
    if baseline not in allowed:
        raise UserInputError(f"a model trained as {trained!r} can be evaluated as "
                             f"{', '.join(allowed)}, not {baseline!r}")
    degree_bound = args.degree_bound if args.degree_bound is not None else state.get("degree_bound")
    result = evaluate_comm(env, model, baseline, degree_bound, args.episodes, args.seed, mask_fn=mask_fn)
    print(json.dumps(result.to_dict(), indent=2) if args.json else result.to_text())
    return 0
