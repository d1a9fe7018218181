"""``nsrl train ENV``: learn a state machine by adaptive teaching, evaluate it, plot it."""

from __future__ import annotations

import argparse
import datetime
import json
import math
import platform
import shlex
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path

import jax

from nsrl import __version__
from nsrl.cli.common import parse_param
from nsrl.envs import Env, make
from nsrl.errors import UserInputError
from nsrl.evaluation import evaluate
from nsrl.learn.adaptive import AdaptiveConfig, AdaptiveTeaching, FitResult, IterationRecord
from nsrl.learn.teacher import TEACHER_METHODS
from nsrl.programs.statemachine import StateMachine, to_text

# Settings whose rollouts are plotted after training (the car's follow thesis Figure 1-1).
PLOT_SETTINGS: dict[str, list[dict[str, float]]] = {
    "car": [{"d": 13.0}, {"d": 12.0}, {"d": 11.2}],
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="learn a state-machine policy by adaptive teaching")
    p.add_argument("env", help="environment name, e.g. car")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="output directory (policy.json, eval.json, plots, checkpoint)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    policy = p.add_argument_group("policy class and teacher plans (default: the benchmark's, reference §3.9; "
                                  "policy.json's provenance records the values used)")
    policy.add_argument("--modes", type=int, default=None, metavar="K", help="number of modes")
    policy.add_argument("--guard-depth", type=int, default=None, metavar="D",
                        help="atoms per switching condition (the Boolean tree depth)")
    policy.add_argument("--fallback-guard-depth", type=_depth_or_off, default=None, metavar="D",
                        help="if no student solves every validation episode, learn again with guards "
                             "of depth D ('off': no second attempt; default: the benchmark's, 2 for "
                             "the mountain car, off elsewhere)")
    policy.add_argument("--guard-features", type=_names_or_all, default=None, metavar="NAMES",
                        help="comma-separated features the switching conditions may read ('all': every "
                             "feature; default: the benchmark's, the pole's 10theta,5omega for the "
                             "cartpole, the joint velocities theta1_dot,theta2_dot for the acrobot, the "
                             "four sensors without the position for the quad, all elsewhere)")
    policy.add_argument("--segments", type=int, default=None, metavar="N", help="segments per teacher plan")
    policy.add_argument("--steps-per-segment", type=int, default=None, metavar="N",
                        help="control steps per plan segment at the longest step")
    policy.add_argument("--time-weight", type=float, default=None, metavar="W",
                        help="weight of the episode time in the teacher's objective (thesis eq. 5.9)")
    policy.add_argument("--objective-weight", type=float, default=None, metavar="W",
                        help="weight of the benchmark's per-step shaping objective in the task loss "
                             "(default: the benchmark's, 0 for the swimmer, 1 elsewhere)")
    p.add_argument("--max-iterations", type=int, default=None, help="teacher–student iterations (default 20)")
    p.add_argument("--restart-cost", type=_margin, default=None, metavar="C",
                   help="restart from scratch when the best validation cost is still above C three "
                        "iterations after the last restart ('off': only after two iterations without "
                        "improvement; default: the benchmark's, off for the swimmer, 1 elsewhere)")
    p.add_argument("--solved-patience", type=_depth_or_off, default=None, metavar="N",
                   help="stop once the best student solves the training split's validation episodes and "
                        "N iterations have not improved its validation cost (for --learn-param goals no "
                        "student reaches; default: the benchmark's, 1 for the swimmer, off elsewhere)")
    p.add_argument("--teachers", type=int, default=None, help="training initial states per iteration (default 10)")
    p.add_argument("--teacher-restarts", type=int, default=None,
                   help="optimized plans per teacher, warm starts included (default 24; must exceed rho + 1)")
    p.add_argument("--teacher-steps", type=int, default=None,
                   help="Adam steps (CEM: generations) per teacher optimization (default 120)")
    p.add_argument("--teacher-method", choices=TEACHER_METHODS, default=None,
                   help="adam: gradient through the simulator; cem: derivative-free "
                        "(default: the benchmark's, cem for the swimmer)")
    p.add_argument("--reference-samples", type=int, default=None,
                   help="student rollouts sampled per teacher for its references (default 100)")
    p.add_argument("--rho", type=int, default=None, help="reference traces kept per teacher (default 10)")
    p.add_argument("--validation-rollouts", type=int, default=None,
                   help="training episodes the student is validated on each iteration (default 100)")
    p.add_argument("--validation-switches", type=_depth_or_off, default=None, metavar="N",
                   help="most mode switches a validation episode may take; a student that needs more "
                        "chatters ('off': the test caps'; default: the benchmark's, 166 for the cartpole, "
                        "off elsewhere)")
    p.add_argument("--learn-param", action="append", metavar="NAME=VALUE|NAME=LOW:HIGH",
                   help="fix or re-range an episode parameter while learning (teachers, validation, "
                        "refinement; repeatable); the reported training success keeps the training split "
                        "(default: the benchmark's, angle_limit=0.13 for the cartpole, distance=20 for the "
                        "swimmer, none elsewhere; "
                        "'none' drops the benchmark's)")
    p.add_argument("--refine-param", action="append", metavar="NAME=VALUE|NAME=LOW:HIGH",
                   help="fix or re-range an episode parameter for the guard search's, refinement's and "
                        "best-of selection's episodes only, over --learn-param (repeatable; default: the "
                        "benchmark's, infinite=1 and segments=30:40 for the quad, clearance=0.75 for the "
                        "quad_po, angle_limit=0.08 for the cartpole, none elsewhere; 'none' drops the "
                        "benchmark's)")
    p.add_argument("--no-adapt", action="store_true",
                   help="ablation: the teacher is not pulled toward the student (plain imitation, thesis §5.3)")
    p.add_argument("--clearance-margin", type=_margin, default=None, metavar="M",
                   help="after learning, guards on obstacle clearances (the car's d1, d2) move to the closest "
                        "approach training shows safe plus M (default 0.1); 'off' keeps EM's thresholds")
    p.add_argument("--single-start", choices=("on", "off"), default=None,
                   help="after learning, keep only the start edge to the mode most training episodes begin "
                        "in, where that keeps the training success (default: the benchmark's, on for the car, "
                        "off elsewhere)")
    p.add_argument("--center-guards", choices=("on", "off"), default=None,
                   help="after learning, move each threshold of the mode-to-mode guards to the middle of the "
                        "range of thresholds that keeps the training success (default off: on the swimmer it mended "
                        "seeds 10 and 12 and broke seeds 0, 15 and 18, docs/benchmarks/swimmer.md)")
    p.add_argument("--no-clearance-rewrite", action="store_true",
                   help="keep guards that end a stroke on the gap behind it (the car's d1 ≥ c while reversing); "
                        "by default each becomes a guard on the gap ahead (d2 ≤ c') at the closest approach "
                        "training shows safe plus the margin, where that keeps the training success")
    p.add_argument("--no-stroke-end-rewrite", action="store_true",
                   help="keep guards that end a stroke on the agent's own position or heading (the car's y ≤ c); "
                        "by default each becomes a guard on the gap the stroke approaches, found the same way, "
                        "where training strokes end on it and came at least that close")
    p.add_argument("--refine-generations", type=int, default=None, metavar="G",
                   help="after learning, CEM generations that search the student's mode actions and thresholds "
                        "on its own closed-loop task loss over training episodes; kept only if, on 1000 other "
                        "training episodes, it lowers that loss and succeeds as often (default: the benchmark's, "
                        "40; 0 for the car and the swimmer; 0 turns it off)")
    p.add_argument("--guard-search", type=int, default=None, metavar="R",
                   help="before refinement, up to R rounds that each rewrite one guard's atoms (a new atom, "
                        "an And or an Or, an atom dropped) where that lowers the same closed-loop loss; kept only "
                        "if it also does on 1000 other training episodes (default: the benchmark's, 4 for the "
                        "quad, 2 for the mountain car and the cartpole, 0 elsewhere; 0 turns it off)")
    p.add_argument("--loop-split", type=int, default=None, metavar="R",
                   help="after refinement, unroll the machine's two-mode loop once and split it in two by a "
                        "feature where the first pass ends (each feature but the one a single-atom closing guard "
                        "reads), tuned block by block for R rounds; kept only if, on 1000 other training "
                        "episodes, it lowers the loss and succeeds as often (default: the benchmark's, 1 for the "
                        "quad_po, 0 elsewhere; 0 turns it off)")
    p.add_argument("--guard-search-features", type=_names_or_all, default=None, metavar="NAMES",
                   help="comma-separated features the guard search's new atoms may read, or 'all' for those the "
                        "guards may read (default: "
                        "the benchmark's, the quad's four sensors without its position; elsewhere those "
                        "guards may read)")
    p.add_argument("--refine-switches", type=_depth_or_off, default=None, metavar="N",
                   help="most mode switches an episode of the guard search, of refinement and of best-of "
                        "selection may take, the teaching loop unchanged ('off': the validation caps'; default: "
                        "the benchmark's, 24 for the quad, off elsewhere)")
    p.add_argument("--best-of", type=int, default=None, metavar="N",
                   help="independent learning runs (seeds SEED, SEED + 1000000, ...); the machine with the "
                        "lowest refinement loss on 1000 fresh training episodes is kept (default: the "
                        "benchmark's, 4 for the acrobot, 1 elsewhere)")
    p.add_argument("--eval-rollouts", type=int, default=1000, help="rollouts per split in eval.json")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _or_off(convert: Callable[[str], float], noun: str, valid: Callable[[float], bool],
            requirement: str) -> Callable[[str], float | str]:
    """An argparse type for a flag that takes a value or 'off' (returned as the string)."""

    def parse(text: str) -> float | str:
        if text == "off":
            return "off"
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {noun} or 'off', got {text!r}") from None
        if not valid(value):
            raise argparse.ArgumentTypeError(f"must be {requirement}, got {text}")
        return value

    return parse


_margin = _or_off(float, "a number", lambda v: v >= 0, "non-negative")
_depth_or_off = _or_off(int, "a positive integer", lambda v: v >= 1, "positive")


def _episode_params(texts: list[str], flag: str) -> tuple[tuple[str, float | tuple[float, float]], ...]:
    """The parameters of a repeatable ``NAME=VALUE`` flag; ``none`` alone drops the benchmark's."""
    return () if texts == ["none"] else tuple(parse_param(text, flag) for text in texts)


def _names_or_all(text: str) -> tuple[str, ...] | str:
    """An argparse type for ``--guard-features``: comma-separated names, or 'all'."""
    if text == "all":
        return "all"
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated feature names or 'all', got {text!r}")
    return names


def config_from_args(args: argparse.Namespace, env: Env) -> AdaptiveConfig:
    """The benchmark's default configuration (:meth:`AdaptiveConfig.for_env`) with the flags applied."""
    cfg = AdaptiveConfig.for_env(env)
    positive = {"--modes": args.modes, "--guard-depth": args.guard_depth, "--segments": args.segments,
                "--steps-per-segment": args.steps_per_segment, "--reference-samples": args.reference_samples,
                "--rho": args.rho, "--validation-rollouts": args.validation_rollouts,
                "--teacher-restarts": args.teacher_restarts, "--teacher-steps": args.teacher_steps,
                "--best-of": args.best_of}
    for flag, value in positive.items():
        if value is not None and value < 1:
            raise UserInputError(f"{flag} must be positive, got {value}")
    for flag, value in {"--time-weight": args.time_weight, "--objective-weight": args.objective_weight}.items():
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise UserInputError(f"{flag} must be a non-negative number, got {value}")
    cfg = replace(cfg, **{k: v for k, v in {
        "num_modes": args.modes, "guard_atoms": args.guard_depth, "segments": args.segments,
        "steps_per_segment": args.steps_per_segment, "time_weight": args.time_weight,
        "objective_weight": args.objective_weight}.items() if v is not None})
    if args.fallback_guard_depth is not None:
        cfg = replace(cfg, fallback_guard_atoms=None if args.fallback_guard_depth == "off"
                      else args.fallback_guard_depth)
    if args.guard_features is not None:
        cfg = replace(cfg, guard_features=None if args.guard_features == "all" else args.guard_features)
    if args.solved_patience is not None:
        cfg = replace(cfg, solved_patience=None if args.solved_patience == "off" else args.solved_patience)
    if args.validation_switches is not None:
        cfg = replace(cfg, validation_switches=None if args.validation_switches == "off"
                      else args.validation_switches)
    if args.learn_param:
        cfg = replace(cfg, learn_params=_episode_params(args.learn_param, "--learn-param"))
    if args.refine_param:
        cfg = replace(cfg, refine=replace(cfg.refine, learn_params=_episode_params(args.refine_param, "--refine-param")))
    if args.max_iterations is not None:
        cfg = replace(cfg, max_iterations=args.max_iterations)
    if args.best_of is not None:
        cfg = replace(cfg, best_of=args.best_of)
    if args.restart_cost is not None:
        cfg = replace(cfg, restart_cost=None if args.restart_cost == "off" else args.restart_cost)
    if args.teachers is not None:
        cfg = replace(cfg, num_teachers=args.teachers)
    if args.no_adapt:
        cfg = replace(cfg, adapt=False)
    if args.clearance_margin is not None:
        cfg = replace(cfg, clearance_margin=None if args.clearance_margin == "off" else args.clearance_margin)
    if args.no_clearance_rewrite:
        cfg = replace(cfg, clearance_rewrite=False)
    if args.no_stroke_end_rewrite:
        cfg = replace(cfg, stroke_end_rewrite=False)
    if args.single_start is not None:
        cfg = replace(cfg, single_start=args.single_start == "on")
    if args.center_guards is not None:
        cfg = replace(cfg, center_guards=args.center_guards == "on")
    if args.refine_generations is not None:
        if args.refine_generations < 0:
            raise UserInputError(f"--refine-generations must be 0 or more, got {args.refine_generations}")
        cfg = replace(cfg, refine=replace(cfg.refine, generations=args.refine_generations))
    if args.guard_search_features is not None:
        names = None if args.guard_search_features == "all" else args.guard_search_features
        cfg = replace(cfg, refine=replace(cfg.refine, guard_search_features=names))
    if args.refine_switches is not None:
        cfg = replace(cfg, refine=replace(cfg.refine, max_switches=None if args.refine_switches == "off"
                                          else args.refine_switches))
    if args.guard_search is not None:
        if args.guard_search < 0:
            raise UserInputError(f"--guard-search must be 0 or more, got {args.guard_search}")
        cfg = replace(cfg, refine=replace(cfg.refine, guard_search_rounds=args.guard_search))
    if args.loop_split is not None:
        if args.loop_split < 0:
            raise UserInputError(f"--loop-split must be 0 or more, got {args.loop_split}")
        cfg = replace(cfg, refine=replace(cfg.refine, loop_split_rounds=args.loop_split))
    # Budget flags (small values make quick smoke runs).
    sizes = {"reference_samples": args.reference_samples, "rho": args.rho,
             "validation_rollouts": args.validation_rollouts}
    teacher = {"restarts": args.teacher_restarts, "iterations": args.teacher_steps, "method": args.teacher_method}
    cfg = replace(cfg, **{k: v for k, v in sizes.items() if v is not None})
    cfg = replace(cfg, teacher=replace(cfg.teacher, **{k: v for k, v in teacher.items() if v is not None}))
    if cfg.teacher.restarts <= cfg.rho + 1:
        raise UserInputError(f"--teacher-restarts ({cfg.teacher.restarts}) must exceed rho + 1 ({cfg.rho + 1}): "
                             "rho student references and the previous teacher are warm starts among the restarts")
    cfg.resolved(env)  # unknown guard features and impossible values fail here, before any work
    return cfg


def run(args: argparse.Namespace) -> int:
    env = make(args.env)
    if args.eval_rollouts <= 0:
        raise UserInputError(f"--eval-rollouts must be positive, got {args.eval_rollouts}")
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserInputError(f"cannot create output directory {str(out)!r}: {exc.strerror}") from None
    cfg = config_from_args(args, env)
    started = time.perf_counter()
    result = _fit(env, cfg, args, out)
    # A resumed run counts the iterations the interrupted process finished, too.
    process_seconds = time.perf_counter() - started
    learn_seconds = result.seconds_before_resume + process_seconds
    machine = StateMachine(result.machine.modes, result.machine.transitions, result.machine.feature_names,
                           result.machine.action_names, env.name, _provenance(args, cfg, env, result))
    print(to_text(machine))
    machine.save(out / "policy.json")

    report = {"env": env.name, "seed": args.seed, "learn_seconds": learn_seconds,
              "learn_seconds_before_resume": result.seconds_before_resume,
              **result.summary(), "seconds": result.seconds, "history": [asdict(r) for r in result.history]}
    for attempt in result.attempts:
        print(f"guards of depth {attempt.guard_atoms} did not fit: best validation success "
              f"{attempt.best_validation_success:.2f} after {len(attempt.history)} iterations; "
              f"learned again with depth {result.guard_atoms}")
    if result.guard_search is not None:
        g = result.guard_search
        for rewrite in g.rewrites:
            print(f"guard rewrite {rewrite.describe()}")
        print(f"guard search: {len(g.rewrites)} rewrites over {g.candidates_scored} candidates, "
              + (f"{'kept' if g.accepted else 'not kept'}: acceptance-episode loss {g.accept_loss_before:.4f} -> "
                 f"{g.accept_loss_after:.4f}" if g.rewrites else "none lowered the loss"))
    if result.refinement is not None:
        r = result.refinement
        print(f"refinement {'kept' if r.accepted else 'not kept'}: acceptance-episode loss {r.loss_before:.4f} -> "
              f"{r.loss_after:.4f}, success {r.success_before:.3f} -> {r.success_after:.3f}")
    if result.loop_split is not None:
        s = result.loop_split
        if s.feature is None:
            print(f"loop split not tried: {s.reason}")
        else:
            print(f"loop split on {s.feature} at {s.threshold:.4g} {'kept' if s.accepted else 'not kept'}: "
                  f"acceptance-episode loss {s.loss_before:.4f} -> {s.loss_after:.4f}, success "
                  f"{s.success_before:.3f} -> {s.success_after:.3f}")
    if result.start_choice is not None:
        print(f"single start: {result.start_choice.describe()}")
    for atom in result.centered:
        print(f"centered {atom.to_text()}")
    for guard in result.rewritten:
        print(f"clearance rewrite {guard.describe()}")
    for guard in result.tightened:
        print(f"clearance tightened {guard.describe()}")
    for r in result.runs:
        print(f"run {r.run} (seed {r.seed}): selection loss {r.selection_loss:.4f}, success "
              f"{r.selection_success:.3f}, {r.iterations} iterations{' (kept)' if r.kept else ''}")
    t0 = time.perf_counter()
    for split in ("train", "test"):
        summary = evaluate(env, machine, split, args.eval_rollouts, seed=1)
        report[split] = summary.to_dict()
        print(summary.to_text())
    report["eval_seconds"] = time.perf_counter() - t0
    (out / "eval.json").write_text(json.dumps(report, indent=2) + "\n")
    iterations = sum(r.iterations for r in result.runs) if result.runs else result.iterations
    print(f"learned in {learn_seconds:.1f} s over {iterations} iterations "
          f"(teacher {result.seconds['teacher']:.1f} s, student {result.seconds['student']:.1f} s, "
          f"validation {result.seconds['validation']:.1f} s, refinement {result.seconds['refinement']:.1f} s, "
          + (f"centering {result.seconds['centering']:.1f} s, " if result.centered else "")
          + f"tightening {result.seconds['tightening']:.1f} s"
          + (f", selection {result.seconds['selection']:.1f} s over {len(result.runs)} runs" if result.runs else "")
          + (f"; {result.seconds_before_resume:.1f} s of it before the resume" if args.resume else "")
          + f"); wrote {out / 'policy.json'}, {out / 'eval.json'}")
    if not args.no_plots:
        for path in write_plots(env, machine, result, out):
            print(f"wrote {path}")
    return 0


def _fit(env: Env, cfg: AdaptiveConfig, args: argparse.Namespace, out: Path) -> FitResult:
    learner = AdaptiveTeaching(cfg)
    if args.quiet:
        return learner.fit(env, args.seed, checkpoint_dir=out, resume=args.resume)
    from tqdm import tqdm

    bar = tqdm(total=cfg.max_iterations * cfg.best_of, desc=f"train {env.name}", unit="iter", file=sys.stderr)

    def progress(record: IterationRecord) -> None:
        bar.set_postfix(teacher_loss=f"{record.teacher_loss:.3f}", student_cost=f"{record.student_cost:.1f}",
                        val_success=f"{record.validation_success:.2f}")
        bar.update(1)

    try:
        return learner.fit(env, args.seed, checkpoint_dir=out, resume=args.resume, callback=progress)
    finally:
        bar.close()


def _provenance(args: argparse.Namespace, cfg: AdaptiveConfig, env: Env, result: FitResult) -> dict:
    return {
        "produced_by": "nsrl train " + " ".join(shlex.quote(a) for a in sys.argv[2:])
        if sys.argv[1:2] == ["train"] else f"nsrl train {env.name} --seed {args.seed}",
        "nsrl_version": __version__,
        "date": datetime.date.today().isoformat(),
        "machine": f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}",
        "seed": args.seed,
        "config": json.loads(json.dumps(cfg.resolved(env).to_dict())),
        **result.summary(),
    }


def write_plots(env: Env, machine: StateMachine, result: FitResult, out: Path) -> list[Path]:
    """Rollouts at fixed settings (car: d = 13, 12, 11.2) and the Figure 5-4 teaching picture."""
    from nsrl.viz.figures import save_figure
    from nsrl.viz.rollouts import episode_figures
    from nsrl.viz.teaching import plot_teaching

    written = []
    settings = PLOT_SETTINGS.get(env.name) or [{}, {}]
    for i, fixed in enumerate(settings):
        label = "_".join(f"{k}{v:g}" for k, v in fixed.items()) or ("train" if i == 0 else "test")
        scene, actions = episode_figures(env, machine, "test" if i else "train", fixed, jax.random.PRNGKey(i),
                                         env.name)
        written.append(save_figure(scene, out / f"rollout_{label}.png"))
        written.append(save_figure(actions, out / f"actions_{label}.png"))
    if result.last_segments is not None and result.last_responsibilities is not None:
        names = [f"m{i}" for i in range(result.last_responsibilities.shape[1])]
        fig = plot_teaching(result.last_segments, result.last_responsibilities, env.dt, names,
                            title=f"{env.name}: last teachers' segments coloured by EM mode (thesis Fig. 5-4)")
        written.append(save_figure(fig, out / "teaching.png"))
    return written
