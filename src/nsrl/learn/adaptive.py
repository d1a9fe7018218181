"""Adaptive teaching: the teacher–student loop of thesis eqs. 5.9–5.10 (§5.4–5.5).

Each iteration:

1. sample reference traces from the probabilistic student for every teacher's initial state
   (§5.5.2; none in the first iteration, which is plain trajectory optimization);
2. optimize all teachers at once by gradient on −λ·L(τ) + log p(τ | π) (eq. 5.9);
3. replay the teachers at the base step and cut them into segments;
4. fit the student by EM and greedy guard synthesis (eq. 5.10 via eqs. 5.11–5.15, Alg. 1);
5. evaluate the deterministic student on a fixed validation set of training episodes.

Stopping and restarts follow the authors' code (reference §2.5): stop when the validation
cost (mean summed safety + final goal error) is below 0.01; after two iterations without
improvement stop if the best cost is below 0.1 *and* the best student solves every
validation episode (the authors stop on the cost alone; we found runs that stopped with a
student failing 14% of training episodes), otherwise restart from scratch; also restart if
the best cost is above 1 (``restart_cost``; off for the swimmer) three iterations after the
last restart. Where ``learn_params`` set a goal no student reaches (the swimmer learns
toward 20 units; its training split asks for 8), ``solved_patience`` stops the loop once the
best student solves the training split itself and that many iterations have not beaten it.
After each iteration half the teachers (``worst_teachers``) move to the worst validation episodes and the others
get fresh training states; each fitted student loses every transition whose removal does not
raise its validation cost (``prune_edges``).

If the loop ends with no student that solves every validation episode and
``fallback_guard_atoms`` is set, the whole loop runs again with guards of that many atoms
(smaller guards first). The kept student's guard shapes may then be rewritten where that
lowers its closed-loop task loss (``refine.guard_search_rounds``,
:mod:`nsrl.learn.guard_search`), its parameters are refined on the same loss (``refine``,
:mod:`nsrl.learn.refine`), its two-mode loop may be unrolled once and split in two by a
feature read where the first pass ends (``refine.loop_split_rounds``,
:mod:`nsrl.learn.loop_split`), and guards on obstacle clearances are moved to the
closest approach the validation episodes show to be safe plus a margin
(``clearance_margin``, :mod:`nsrl.learn.clearance`), a stroke that ends on the gap behind it
first rewritten to end on the gap ahead (``clearance_rewrite``), and one that ends on the
agent's own position or heading rewritten to end on the gap it approaches
(``stroke_end_rewrite``); before those, where
``single_start`` is on, the start keeps only its edge to the most common first mode
(:mod:`nsrl.learn.start_mode`), and where ``center_guards`` is on each threshold moves to the
middle of the range that keeps the validation success (:mod:`nsrl.learn.centering`). With ``best_of`` above 1 this whole
pipeline runs that many times with different seeds, and the machine with the lowest
refinement loss on fresh training episodes is kept. A checkpoint is written after every
iteration (one file per attempt and run); :meth:`AdaptiveTeaching.fit` with ``resume=True``
continues from it and ends with the same policy as an uninterrupted run.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs.base import Env, EvalCaps
from nsrl.errors import UserInputError
from nsrl.evaluation import sample_episodes, success_rate
from nsrl.learn.clearance import (RewrittenGuard, TightenedGuard, rewrite_receding_guards, rewrite_stroke_ends,
                                  tighten_clearance_guards)
from nsrl.learn.em import ModeGaussians
from nsrl.learn.guard_search import GuardSearchResult, search_and_accept
from nsrl.learn.loop_split import LoopSplitResult, split_and_tune
from nsrl.learn.loopfree import Plan, plan_actions, plan_from_segments, replay_plan
from nsrl.learn.references import sample_references
from nsrl.learn.centering import CenteredAtom, center_guards
from nsrl.learn.refine import RefineConfig, RefineResult, mean_refinement_loss, refine_machine
from nsrl.learn.segments import SegmentData, collect_segments
from nsrl.learn.start_mode import StartChoice, keep_majority_start
from nsrl.learn.student import Student, StudentConfig, candidate_inits, fit_student, prune_unreachable
from nsrl.learn.teacher import TeacherConfig, empty_references, optimize_teachers, random_plans
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import END, START, StateMachine
from nsrl.rollout import evaluate_batch

CHECKPOINT_VERSION = 1
#: CEM generations of the student refinement in ``nsrl train``. 40 rather than 15: on the
#: acrobot (seeds 1, 2) and mountain car (seeds 1, 3) the validation loss was as low or lower
#: with 40, and with 15 acrobot seed 1's refinement did not pass validation (BENCHMARKS.md,
#: issue 4, session 12).
DEFAULT_REFINE_GENERATIONS = 40
MIN_MODE_STEPS = 3.0  #: mean control steps per mode entry below which a student chatters
#: run ``r`` of :attr:`AdaptiveConfig.best_of` learns with seed ``seed + RUN_SEED_STRIDE · r``
RUN_SEED_STRIDE = 1_000_000


@dataclass(frozen=True)
class AdaptiveConfig:
    """Settings of a run; ``None`` fields take the environment's defaults (reference §3.9)."""

    num_teachers: int = 10
    num_modes: int | None = None
    segments: int | None = None
    steps_per_segment: int | None = None
    guard_atoms: int | None = None
    #: if the run ends without a student that solves every validation episode, learning
    #: starts over with guards of this many atoms (``None``: no second attempt). Smaller
    #: guards first (Occam's razor): the mountain car tries the reference's depth-1 guards,
    #: and falls back to depth 2 on the seeds where depth 1 cannot fit its training episodes
    #: (``nsrl.envs.mountain_car``). Earlier attempts are recorded in :attr:`FitResult.attempts`.
    fallback_guard_atoms: int | None = None
    time_weight: float | None = None
    #: weight of the environment's per-step shaping objective (``Env.objective``) in the task
    #: loss of the teachers, the reference traces and the refinement (``None``: the
    #: benchmark's ``LearnDefaults.objective_weight``)
    objective_weight: float | None = None
    max_iterations: int = 20
    reference_samples: int = 100
    rho: int = 10  #: ρ of §5.5.2
    validation_rollouts: int = 100
    adapt: bool = True  #: False: plain imitation of independently optimized teachers (§5.3)
    stop_cost: float = 0.01
    #: restart from scratch when the best validation cost is still above this three
    #: iterations after the last restart (reference §2.5: 1); ``None``: restart only when the
    #: cost has not improved for two iterations. The swimmer's cost is the distance short of its
    #: goal (8 units), and a run still closing in (5.5, 2.7, 1.8) was restarted by it.
    restart_cost: float | None = 1.0
    #: with ``learn_params`` that set a goal no student reaches (the swimmer learns toward
    #: 20 units, its training split asks for 8): stop once the best student solves every
    #: validation episode of the training split itself and the best validation cost has not
    #: improved for this many iterations (``None``: only the rules of reference §2.5)
    solved_patience: int | None = None
    #: EM restarts per iteration (see :func:`nsrl.learn.student.candidate_inits`); the student
    #: with the lowest validation cost is kept. 1 = EM from the previous student's modes only.
    #: On the car, 5 rescued one seed and broke two others (students that chatter between
    #: a forward and a reverse mode every step validate well on training gaps), so it is off.
    student_candidates: int = 1
    #: teachers placed on the student's worst validation episodes after the first iteration;
    #: the others get fresh training draws each iteration (``None``: all on the worst). With
    #: all of them on the failures the student, fitted to those alone, forgot the rest.
    worst_teachers: int | None = 5
    #: after fitting, drop each mode-to-mode transition whose removal does not raise the
    #: validation cost (Occam's razor on the guards: an edge fitted to one stray teacher
    #: segment can make the whole machine cycle)
    prune_edges: bool = True
    #: names of the features switching conditions may read (``None``: all of the
    #: environment's). The cartpole's guards read the pole only (``nsrl.envs.cartpole``).
    guard_features: tuple[str, ...] | None = None
    #: most mode switches a validation episode (and a refinement episode) may take (``None``:
    #: the test caps'). A student that switches far more often than its teachers blends its
    #: modes by chattering, and at the test's longer horizon runs out of the test's switch
    #: cap; with this budget it fails validation instead, and learning goes on.
    validation_switches: int | None = None
    #: episode parameters fixed while learning (teachers, validation, pruning, refinement) in
    #: place of the training split's, e.g. ``(("angle_limit", 0.13),)``: the cartpole learns
    #: with a 0.08 rad margin to its 0.21 rad limit. The reported training success uses the
    #: training split itself.
    learn_params: tuple[tuple[str, float | tuple[float, float]], ...] = ()
    #: after the loop, each guard ``f ≤ c`` on one of the environment's clearance features
    #: (``Env.clearance_features``) becomes ``closest safe c + margin`` (raised only where that
    #: keeps the validation success), the closest safe value read from the validation
    #: episodes (:mod:`nsrl.learn.clearance`); ``None``:
    #: keep EM's thresholds. A post-processing step, so a checkpoint resumes under any value.
    clearance_margin: float | None = 0.1
    #: before tightening (and only with a margin), each guard ``f ≥ c`` on a clearance, a
    #: stroke that ends on the room it has gained behind it, becomes ``g ≤ c'`` on another
    #: clearance at the closest safe approach plus the margin, where that keeps the validation
    #: success (:func:`nsrl.learn.clearance.rewrite_receding_guards`). Post-processing too.
    clearance_rewrite: bool = True
    #: after that rewrite, each guard on a feature that is not a clearance (the car's position
    #: or heading) becomes ``g ≤ c'`` on the clearance its mode approaches, found the same way,
    #: where validation strokes end on it and the learned stroke came at least as close
    #: (:func:`nsrl.learn.clearance.rewrite_stroke_ends`). Post-processing too.
    stroke_end_rewrite: bool = True
    #: after refinement, before the clearance steps: where the start has edges to more than
    #: one mode, keep only the edge to the mode most validation episodes begin in, if that
    #: keeps their success (:mod:`nsrl.learn.start_mode`). Off here; the car's budget turns it
    #: on. A post-processing step, so a checkpoint resumes under any value.
    single_start: bool = False
    #: after the start step, before the clearance steps: each threshold atom of a
    #: mode-to-mode guard moves to the middle of the interval of thresholds that keeps the
    #: validation success (:mod:`nsrl.learn.centering`). Off on every benchmark (on the
    #: swimmer it mended two seeds and broke three, session 29). A
    #: post-processing step, so a checkpoint resumes under any value.
    center_guards: bool = False
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    student: StudentConfig = field(default_factory=StudentConfig)
    #: after the loop (before clearance tightening), the kept student's mode actions and
    #: thresholds are searched on its own closed-loop task loss (:mod:`nsrl.learn.refine`).
    #: Off here (``generations=0``); :meth:`for_env`, the configuration of ``nsrl train``,
    #: turns it on. A post-processing step, so a checkpoint resumes under any value.
    refine: RefineConfig = field(default_factory=RefineConfig)
    #: independent learning runs, each the whole pipeline above with its own seed
    #: (:data:`RUN_SEED_STRIDE`); the run whose machine has the lowest refinement loss (task
    #: loss with the time weight, plus the failure cost) on fresh training episodes is kept.
    #: Random restarts, for classes whose outcome depends on the seed: the acrobot keeps the
    #: best of four (``nsrl.envs.acrobot``). The training loss is only a partial guide to
    #: which machine generalizes: there, the kept machine still fell to 0.857 at test on one
    #: of ten held-out seeds (BENCHMARKS.md, issue 4, session 18).
    best_of: int = 1

    @classmethod
    def for_env(cls, env: Env) -> "AdaptiveConfig":
        """The default configuration of ``nsrl train`` for ``env``: the library's defaults,
        student refinement on (:data:`DEFAULT_REFINE_GENERATIONS`), and the benchmark's own
        budget settings (``LearnDefaults.budget``) in place."""
        groups: dict[str, dict[str, Any]] = {"": {}, "teacher": {}, "refine": {}}
        kinds = {"": cls, "teacher": TeacherConfig, "refine": RefineConfig}
        for name, value in env.learn_defaults.budget:
            group, _, field_name = name.rpartition(".")
            if group not in groups or field_name not in {f.name for f in fields(kinds[group])}:
                raise ValueError(f"{env.name}: unknown budget setting {name!r}")
            groups[group][field_name] = value
        base = replace(cls(**groups[""]), refine=RefineConfig(generations=DEFAULT_REFINE_GENERATIONS))
        return replace(base, teacher=replace(base.teacher, **groups["teacher"]),
                       refine=replace(base.refine, **groups["refine"]))

    def resolved(self, env: Env) -> "AdaptiveConfig":
        d = env.learn_defaults
        cfg = replace(
            self,
            num_modes=self.num_modes or d.num_modes,
            segments=self.segments or d.num_segments,
            steps_per_segment=self.steps_per_segment or d.steps_per_segment,
            guard_atoms=self.guard_atoms or d.guard_depth,
            time_weight=d.time_weight if self.time_weight is None else self.time_weight,
            objective_weight=d.objective_weight if self.objective_weight is None else self.objective_weight,
        )
        student = replace(cfg.student, num_modes=cfg.num_modes, guard_atoms=cfg.guard_atoms,
                          guard_features=_feature_indices(env, cfg.guard_features))
        env.resolve_split("train", dict(cfg.learn_params))  # unknown parameters fail here,
        env.resolve_split("train", cfg.post_processing_params())  # and bad ranges in either layer
        _feature_indices(env, cfg.refine.guard_search_features)  # and unknown features here
        _feature_indices(env, cfg.refine.loop_split_features)
        if cfg.validation_switches is not None and cfg.validation_switches < 1:
            raise UserInputError(f"validation switches must be positive, got {cfg.validation_switches}")
        if cfg.num_teachers < 1 or cfg.segments < 1 or cfg.steps_per_segment < 1 or cfg.max_iterations < 1:
            raise UserInputError("teachers, segments, steps per segment and iterations must be positive")
        if not (math.isfinite(cfg.objective_weight) and cfg.objective_weight >= 0):
            raise UserInputError(f"the objective weight must be a non-negative number, got {cfg.objective_weight}")
        if cfg.restart_cost is not None and not cfg.restart_cost >= 0:
            raise UserInputError(f"the restart cost must be non-negative, got {cfg.restart_cost}")
        if cfg.solved_patience is not None and cfg.solved_patience < 1:
            raise UserInputError(f"the patience must be a positive number of iterations, got {cfg.solved_patience}")
        if cfg.best_of < 1:
            raise UserInputError(f"the number of learning runs must be positive, got {cfg.best_of}")
        if cfg.clearance_margin is not None and not cfg.clearance_margin >= 0:
            raise UserInputError(f"the clearance margin must be non-negative, got {cfg.clearance_margin}")
        fallback = cfg.fallback_guard_atoms
        if fallback is not None and fallback < 1:
            raise UserInputError(f"the fallback guard depth must be positive, got {fallback}")
        if fallback is not None and fallback <= cfg.guard_atoms:
            fallback = None  # not a larger class: nothing to fall back to
        return replace(cfg, student=student, fallback_guard_atoms=fallback)

    def post_processing_params(self) -> dict[str, float | tuple[float, float]]:
        """Episode parameters of the guard search, refinement and best-of selection:
        :attr:`learn_params`, overridden by ``refine.learn_params``."""
        return {**dict(self.learn_params), **dict(self.refine.learn_params)}

    def attempts(self) -> list["AdaptiveConfig"]:
        """The resolved configurations tried in turn: this one, then, if set, the same with
        :attr:`fallback_guard_atoms` (call on a :meth:`resolved` configuration)."""
        if self.fallback_guard_atoms is None:
            return [self]
        deeper = self.fallback_guard_atoms
        return [self, replace(self, guard_atoms=deeper, fallback_guard_atoms=None,
                              student=replace(self.student, guard_atoms=deeper))]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _feature_indices(env: Env, names: tuple[str, ...] | None) -> tuple[int, ...] | None:
    """Indices of the guard features ``names`` in ``env.feature_names`` (``None``: all)."""
    if names is None:
        return None
    if not names:
        raise UserInputError("guards must be allowed at least one feature")
    unknown = [n for n in names if n not in env.feature_names]
    if unknown:
        raise UserInputError(f"unknown guard feature {unknown[0]!r} for {env.name} "
                             f"(features: {', '.join(env.feature_names)})")
    return tuple(sorted({env.feature_names.index(n) for n in names}))


@dataclass
class IterationRecord:
    iteration: int
    teacher_loss: float  # mean task loss L of the teachers at the base step
    teacher_success: float  # fraction of teachers whose plan succeeds at the base step
    student_cost: float  # summed guard-fitting cost
    validation_cost: float
    validation_success: float
    restarted: bool
    seconds_teacher: float
    seconds_student: float
    seconds_validation: float
    #: success of the best student so far on the validation episodes of the training split
    #: itself (``None`` unless ``solved_patience`` is set)
    training_split_success: float | None = None

    @property
    def seconds(self) -> float:
        """The iteration's wall time: teacher, student and validation run one after another."""
        return self.seconds_teacher + self.seconds_student + self.seconds_validation


@dataclass(frozen=True)
class AttemptRecord:
    """A learning attempt whose students did not fit the training episodes, given up for a
    larger guard class (:attr:`AdaptiveConfig.fallback_guard_atoms`)."""

    guard_atoms: int
    best_validation_cost: float
    best_validation_success: float
    history: tuple[IterationRecord, ...]

    def summary(self) -> dict[str, Any]:
        return {"guard_atoms": self.guard_atoms, "iterations": len(self.history),
                "best_validation_cost": self.best_validation_cost,
                "best_validation_success": self.best_validation_success,
                "seconds": sum(r.seconds for r in self.history)}


@dataclass(frozen=True)
class RunRecord:
    """One of the independent learning runs of :attr:`AdaptiveConfig.best_of`, scored on the
    selection episodes."""

    run: int
    seed: int
    selection_loss: float  #: mean refinement loss on the selection episodes
    selection_success: float
    iterations: int
    seconds: dict[str, float]
    kept: bool

    def summary(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class FitResult:
    machine: StateMachine  # the best deterministic student, unreachable modes pruned, refined, clearances tightened
    history: list[IterationRecord]
    best_iteration: int
    # What the student saw in its last iteration, for plots like thesis Figure 5-4.
    last_segments: SegmentData | None = None
    last_responsibilities: np.ndarray | None = None
    #: wall time of the iterations an earlier, interrupted process ran (0 unless resumed)
    seconds_before_resume: float = 0.0
    #: the guards that clearance tightening moved, with EM's thresholds
    tightened: tuple[TightenedGuard, ...] = ()
    #: the guards (``f ≥ c`` on a clearance, or on the agent's own state) rewritten to
    #: ``g ≤ c'`` on a clearance before tightening
    rewritten: tuple[RewrittenGuard, ...] = ()
    #: the start edges dropped by ``single_start`` (``None``: none dropped, or off)
    start_choice: StartChoice | None = None
    #: the threshold atoms that ``center_guards`` moved
    centered: tuple[CenteredAtom, ...] = ()
    seconds_centering: float = 0.0
    seconds_tightening: float = 0.0
    #: what student refinement did (``None``: it was off)
    refinement: RefineResult | None = None
    #: what the guard-shape search before refinement did (``None``: it was off); its time
    #: counts in ``seconds_refinement``
    guard_search: GuardSearchResult | None = None
    #: what loop splitting after refinement did (``None``: it was off); its time counts in
    #: ``seconds_refinement``
    loop_split: LoopSplitResult | None = None
    seconds_refinement: float = 0.0
    #: guard atoms of the returned machine's class, and the attempts given up before it
    guard_atoms: int | None = None
    attempts: tuple[AttemptRecord, ...] = ()
    #: every learning run of :attr:`AdaptiveConfig.best_of` (empty for a single run); this
    #: result is the kept one's, its ``seconds`` include the others'
    runs: tuple[RunRecord, ...] = ()
    seconds_selection: float = 0.0

    def summary(self) -> dict[str, Any]:
        """JSON-ready facts of the run for reports and provenance: iterations, the best one,
        and what refinement and clearance tightening did (``refinement`` is ``None`` when off)."""
        refinement = None if self.refinement is None else {
            f.name: getattr(self.refinement, f.name) for f in fields(self.refinement) if f.name != "machine"}
        return {"iterations": len(self.history), "best_iteration": self.best_iteration,
                "guard_atoms": self.guard_atoms, "earlier_attempts": [a.summary() for a in self.attempts],
                "single_start": None if self.start_choice is None else asdict(self.start_choice),
                "centered_guards": [g.to_dict() for g in self.centered],
                "rewritten_guards": [asdict(g) for g in self.rewritten],
                "tightened_guards": [asdict(g) for g in self.tightened], "refinement": refinement,
                "guard_search": None if self.guard_search is None else self.guard_search.to_dict(),
                "loop_split": None if self.loop_split is None else self.loop_split.to_dict(),
                "runs": [r.summary() for r in self.runs]}

    @property
    def iterations(self) -> int:
        """Iterations of this run, those of the attempts given up before it included."""
        return len(self.history) + sum(len(a.history) for a in self.attempts)

    @property
    def own_seconds(self) -> dict[str, float]:
        """Wall time by stage of this run alone; the iterations of earlier attempts count too."""
        records = [r for a in self.attempts for r in a.history] + list(self.history)
        return {
            "teacher": sum(r.seconds_teacher for r in records),
            "student": sum(r.seconds_student for r in records),
            "validation": sum(r.seconds_validation for r in records),
            "refinement": self.seconds_refinement,
            "centering": self.seconds_centering,
            "tightening": self.seconds_tightening,
        }

    @property
    def seconds(self) -> dict[str, float]:
        """Wall time by stage, over every learning run (:attr:`runs`) and their selection."""
        if not self.runs:
            return self.own_seconds
        total = {stage: sum(r.seconds[stage] for r in self.runs) for stage in self.own_seconds}
        return {**total, "selection": self.seconds_selection}


ProgressCallback = Callable[[IterationRecord], None]


class AdaptiveTeaching:
    """Learner of state-machine policies by adaptive teaching.

    >>> learner = AdaptiveTeaching(AdaptiveConfig(max_iterations=5))
    >>> result = learner.fit(make("car"), seed=0)          # doctest: +SKIP
    >>> print(to_text(result.machine))                      # doctest: +SKIP
    """

    def __init__(self, config: AdaptiveConfig | None = None) -> None:
        self.config = config or AdaptiveConfig()

    # ------------------------------------------------------------------------------ run
    def fit(self, env: Env, seed: int = 0, checkpoint_dir: str | Path | None = None, resume: bool = False,
            callback: ProgressCallback | None = None) -> FitResult:
        """Learn a state machine for ``env``; returns the best student found (of the best
        run, when :attr:`AdaptiveConfig.best_of` > 1)."""
        cfg = self.config.resolved(env)
        if resume and (checkpoint_dir is None or not (Path(checkpoint_dir) / "checkpoint.json").exists()):
            raise UserInputError(f"--resume: no checkpoint in {checkpoint_dir}")
        if checkpoint_dir is not None and not resume:
            # fallback attempts and further runs of an earlier run in the same directory
            for pattern in ("checkpoint_guard*", "checkpoint_run*"):
                for stale in Path(checkpoint_dir).glob(pattern):
                    stale.unlink()
        results = []
        for run_index in range(cfg.best_of):
            prefix = "checkpoint" if run_index == 0 else f"checkpoint_run{run_index}"
            results.append(self._fit_run(env, cfg, seed + RUN_SEED_STRIDE * run_index, checkpoint_dir, prefix,
                                         resume, callback))
        if len(results) == 1:
            return results[0][0]
        t0 = time.perf_counter()
        # The selection episodes: fresh draws of the learning split, the same for every run.
        run = results[0][1]
        params, inits = sample_episodes(env, jax.random.fold_in(jax.random.PRNGKey(seed), 30_000_000),
                                        run.refine_split, cfg.refine.accept_episodes)
        scores = [mean_refinement_loss(env, result.machine, params, inits, run.refinement_caps(), cfg.time_weight,
                                       cfg.objective_weight, cfg.refine.failure_cost) for result, _ in results]
        kept = min(range(len(results)), key=lambda i: (scores[i][0], i))
        records = tuple(RunRecord(i, seed + RUN_SEED_STRIDE * i, scores[i][0], scores[i][1], result.iterations,
                                  result.own_seconds, i == kept) for i, (result, _) in enumerate(results))
        return replace(results[kept][0], runs=records, seconds_selection=time.perf_counter() - t0,
                       seconds_before_resume=sum(result.seconds_before_resume for result, _ in results))

    @staticmethod
    def _fit_run(env: Env, cfg: AdaptiveConfig, seed: int, checkpoint_dir: str | Path | None, prefix: str,
                 resume: bool, callback: ProgressCallback | None) -> tuple[FitResult, "_Run"]:
        """One learning run: the loop (and its fallback attempt), refinement, tightening."""
        stages = cfg.attempts()
        attempts: list[AttemptRecord] = []
        before = 0.0
        for index, stage in enumerate(stages):
            run = _Run(env, stage, seed)
            # The first attempt's checkpoint keeps its name; a fallback attempt has its own.
            name = f"{prefix}.json" if index == 0 else f"{prefix}_guard{stage.guard_atoms}.json"
            ckpt = Path(checkpoint_dir) / name if checkpoint_dir is not None else None
            if resume and ckpt is not None and ckpt.exists():
                run.load(ckpt)
                before += sum(r.seconds for r in run.history)
            while not run.finished:
                record = run.iterate()
                if ckpt is not None:
                    run.save(ckpt)
                if callback is not None:
                    callback(record)
            if index + 1 < len(stages) and run.best_success < 1.0:
                attempts.append(AttemptRecord(stage.guard_atoms, float(run.best_cost), float(run.best_success),
                                              tuple(run.history)))
                continue
            break
        cfg = stage
        result = replace(run.result(), seconds_before_resume=before, guard_atoms=stage.guard_atoms,
                         attempts=tuple(attempts))
        if cfg.refine.generations > 0 or cfg.refine.guard_search_rounds > 0 or cfg.refine.loop_split_rounds > 0:
            t0 = time.perf_counter()
            shaped, refined, split = run.refine(result.machine)
            machine = next(r.machine for r in (split, refined, shaped, result) if r is not None)
            result = replace(result, machine=machine, refinement=refined, guard_search=shaped, loop_split=split,
                             seconds_refinement=time.perf_counter() - t0)
        if cfg.single_start:
            machine, choice = keep_majority_start(run.env, result.machine, run.val_params, run.val_inits,
                                                  run.trial_caps())
            result = replace(result, machine=machine, start_choice=choice)
        if cfg.center_guards:
            t0 = time.perf_counter()
            machine, centered = center_guards(run.env, result.machine, run.val_params, run.val_inits,
                                              run.validation_caps())
            result = replace(result, machine=machine, centered=tuple(centered),
                             seconds_centering=time.perf_counter() - t0)
        if cfg.clearance_margin is None:
            return result, run
        t0 = time.perf_counter()
        machine, rewritten, tightened = run.tighten(result.machine, cfg.clearance_margin)
        return replace(result, machine=machine, rewritten=tuple(rewritten), tightened=tuple(tightened),
                       seconds_tightening=time.perf_counter() - t0), run


def tighten_clearances(env: Env, machine: StateMachine, seed: int, margin: float,
                       config: AdaptiveConfig | None = None
                       ) -> tuple[StateMachine, list[RewrittenGuard], list[TightenedGuard]]:
    """Clearance tightening, with the rewrites before it where ``config`` has
    ``clearance_rewrite`` or ``stroke_end_rewrite``, exactly as :meth:`AdaptiveTeaching.fit`
    applies it after a run with ``seed`` and ``config`` (the same validation episodes and
    caps), with ``margin``; for studying the margin on a learned machine without learning it
    again."""
    cfg = (config or AdaptiveConfig.for_env(env)).resolved(env)
    return _Run(env, cfg, seed).tighten(machine, margin)


def center_learned_guards(env: Env, machine: StateMachine, seed: int, config: AdaptiveConfig | None = None,
                          features: tuple[str, ...] | None = None) -> tuple[StateMachine, list[CenteredAtom]]:
    """Guard centering exactly as :meth:`AdaptiveTeaching.fit` applies it after a run with
    ``seed`` and ``config`` (the same validation episodes and caps), for studying it on a
    learned machine without learning it again; ``features`` limits it to the atoms on those
    features (``None``: all, as the learner does)."""
    cfg = (config or AdaptiveConfig.for_env(env)).resolved(env)
    run = _Run(env, cfg, seed)
    return center_guards(env, machine, run.val_params, run.val_inits, run.validation_caps(),
                         _feature_indices(env, features))


class _Run:
    """Mutable state of one learning run; everything needed to resume lives in its fields."""

    def __init__(self, env: Env, cfg: AdaptiveConfig, seed: int) -> None:
        self.env, self.cfg, self.seed = env, cfg, seed
        self.key = jax.random.PRNGKey(seed)
        self.max_segment_steps = int(round(cfg.steps_per_segment * env.max_dt / env.dt))
        self.ref_steps_per_mode = min(env.caps.steps_per_mode, self.max_segment_steps)
        self.horizon = cfg.segments * self.max_segment_steps
        #: the episodes learning draws from: the training split with ``learn_params`` in place
        self.learn_split = env.resolve_split("train", dict(cfg.learn_params))
        #: the episodes of the post-processing steps: ``refine.learn_params`` in place as well
        self.refine_split = env.resolve_split("train", cfg.post_processing_params())
        self.val_params, self.val_inits = sample_episodes(
            env, jax.random.fold_in(self.key, 10_000_000), self.learn_split, cfg.validation_rollouts)
        # Resumable state.
        self.iteration = 0
        self.since_restart = 0
        self.finished = False
        self.student: Student | None = None
        self.teacher_plans: Plan | None = None
        self.worst: np.ndarray | None = None  # validation episodes the teachers move to
        self.best_machine: StateMachine | None = None
        self.best_cost = np.inf
        self.best_success = 0.0  # validation success of the best student
        #: its success on the training split itself; scored only under ``solved_patience``
        self.best_split_success: float | None = None
        self._split_episodes: tuple[dict, jax.Array] | None = None
        self.best_iteration = -1
        self.history: list[IterationRecord] = []
        self.last_data: SegmentData | None = None

    # ------------------------------------------------------------------- one iteration
    def iterate(self) -> IterationRecord:
        env, cfg = self.env, self.cfg
        key = jax.random.fold_in(self.key, self.iteration)
        k_states, k_refs, k_teacher = jax.random.split(key, 3)
        rng = np.random.default_rng([self.seed, self.iteration])
        t0 = time.perf_counter()

        # Teachers' initial states: fresh training draws, or the worst validation episodes.
        if self.worst is None:
            params, inits = sample_episodes(env, k_states, self.learn_split, cfg.num_teachers)
        else:
            n_worst = cfg.num_teachers if cfg.worst_teachers is None else min(cfg.worst_teachers, cfg.num_teachers)
            params = jax.tree_util.tree_map(lambda a: a[self.worst[:n_worst]], self.val_params)
            inits = self.val_inits[self.worst[:n_worst]]
            if n_worst < cfg.num_teachers:
                fresh_params, fresh_inits = sample_episodes(env, k_states, self.learn_split,
                                                            cfg.num_teachers - n_worst)
                params = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), params, fresh_params)
                inits = jnp.concatenate([inits, fresh_inits])

        n_act, s = env.action_dim, cfg.segments
        if self.student is not None and cfg.adapt:
            arrays = compile_machine(self.student.machine)
            refs, _ = sample_references(
                env, arrays, jnp.asarray(self.student.action_std, arrays.mode_bias.dtype),
                jnp.asarray(self.student.guard_std, arrays.mode_bias.dtype), params, inits, k_refs,
                s, self.ref_steps_per_mode, cfg.reference_samples, cfg.rho, cfg.teacher.lam, cfg.time_weight,
                cfg.objective_weight)
            warm = plan_from_segments(refs.actions, refs.durations, cfg.steps_per_segment, env.max_dt)
            warm_valid = jnp.isfinite(refs.log_weight)
        else:
            refs = empty_references(cfg.num_teachers, cfg.rho, s, n_act)
            warm = random_plans(k_refs, (cfg.num_teachers, cfg.rho), s, n_act)
            warm_valid = jnp.zeros((cfg.num_teachers, cfg.rho), bool)
        # The previous teachers are one more warm start each (the teacher adapts, it does not restart).
        if self.teacher_plans is not None:
            prev = jax.tree_util.tree_map(lambda a: a[:, None], self.teacher_plans)
            prev_valid = jnp.ones((cfg.num_teachers, 1), bool)
        else:
            prev = random_plans(k_teacher, (cfg.num_teachers, 1), s, n_act)
            prev_valid = jnp.zeros((cfg.num_teachers, 1), bool)
        warm = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b], axis=1), warm, prev)
        warm_valid = jnp.concatenate([warm_valid, prev_valid], axis=1)

        result = optimize_teachers(env, params, inits, warm, warm_valid, refs, k_teacher, cfg.teacher,
                                   cfg.steps_per_segment, cfg.time_weight, cfg.objective_weight)
        self.teacher_plans = result.plans
        replays, ext = jax.vmap(lambda pl, p, x: replay_plan(
            env, pl, p, x, cfg.steps_per_segment, self.horizon, cfg.student.extension))(result.plans, params, inits)
        jax.block_until_ready(replays)
        t1 = time.perf_counter()

        cost = np.asarray(replays.safety + replays.goal, dtype=np.float64)
        data = collect_segments(
            np.asarray(plan_actions(result.plans), np.float64), np.asarray(replays.seg_steps),
            np.asarray(replays.seg_start), np.asarray(replays.features, np.float64),
            np.asarray(ext, np.float64), cost)
        previous = self.student.modes if self.student is not None else None
        students = [fit_student(env, data, cfg.student, rng, init)
                    for init in candidate_inits(data, cfg.num_modes, rng, previous, cfg.student_candidates)]
        self.last_data = data
        t2 = time.perf_counter()

        if cfg.prune_edges:
            students = [self._pruned(candidate) for candidate in students]

        # Validate every candidate student; keep the best (ties: the earlier candidate). A
        # student whose modes last under MIN_MODE_STEPS steps on average "chatters": it blends
        # modes by switching every step, which no teacher did; it is chosen only if all do.
        best_key: tuple[bool, float] = (True, np.inf)
        for candidate in students:
            outcome = evaluate_batch(env, compile_machine(candidate.machine), self.val_params, self.val_inits,
                                     self.validation_caps())
            costs = np.asarray(outcome.safety + outcome.goal, dtype=np.float64)
            costs = np.where(np.isfinite(costs), costs, 1e6)
            steps_per_mode = float(np.asarray(outcome.steps).sum() / max(np.asarray(outcome.switches).sum(), 1))
            key = (len(students) > 1 and steps_per_mode < MIN_MODE_STEPS, float(costs.mean()))
            if key < best_key:
                best_key, val_costs = key, costs
                val_success = float(np.asarray(outcome.success).mean())
                self.student = candidate
        val_cost = best_key[1]

        improved = val_cost < self.best_cost - 1e-9
        if improved:
            self.best_cost, self.best_machine, self.best_iteration = val_cost, self.student.machine, self.iteration
            self.best_success = val_success
            self.best_split_success = self._score_on_training_split() if cfg.solved_patience is not None else None
        self.worst = np.argsort(-val_costs, kind="stable")[:cfg.num_teachers]
        record = IterationRecord(
            iteration=self.iteration,
            teacher_loss=float(cost.mean()),
            teacher_success=float(((np.asarray(replays.safety) <= 0.05) & (np.asarray(replays.goal) < 0.1)).mean()),
            student_cost=self.student.cost, validation_cost=val_cost, validation_success=val_success,
            restarted=False, seconds_teacher=t1 - t0, seconds_student=t2 - t1,
            seconds_validation=time.perf_counter() - t2,
            training_split_success=self.best_split_success)
        self.iteration += 1
        self.since_restart += 1
        self._stopping_rules(record)
        self.history.append(record)
        return record

    def _validation_cost(self, machine: StateMachine, caps: EvalCaps | None = None) -> float:
        outcome = evaluate_batch(self.env, compile_machine(machine), self.val_params, self.val_inits,
                                 caps or self.validation_caps())
        costs = np.asarray(outcome.safety + outcome.goal, dtype=np.float64)
        return float(np.where(np.isfinite(costs), costs, 1e6).mean())

    def _pruned(self, student: Student) -> Student:
        """Remove mode-to-mode transitions while some removal keeps the validation cost.

        Best first: each round tries every single removal and applies the cheapest one, so a
        stray edge goes before edges whose removal merely cannot make a broken machine worse.
        """
        machine, caps = student.machine, self.trial_caps()
        best = self._validation_cost(machine, caps)
        while True:
            trials = []
            for t in machine.transitions:
                if t.source == START or t.target == END:
                    continue
                candidate = replace(machine, transitions=tuple(u for u in machine.transitions if u is not t))
                trials.append((self._validation_cost(candidate, caps), len(trials), candidate))
            if not trials:
                break
            cost, _, candidate = min(trials, key=lambda c: c[:2])
            if cost > best + 1e-9:
                break
            machine, best = candidate, cost
        return replace(student, machine=machine)

    def refine(self, machine: StateMachine) -> tuple[GuardSearchResult | None, RefineResult | None,
                                                     LoopSplitResult | None]:
        """The guard-shape search (:mod:`nsrl.learn.guard_search`), student refinement
        (:mod:`nsrl.learn.refine`) of its machine, then loop splitting
        (:mod:`nsrl.learn.loop_split`) of the result, each on fresh draws of training episodes
        (with ``refine.learn_params`` in place), one to search on and one to accept on;
        ``None`` for a step that is off."""
        key = jax.random.fold_in(self.key, 20_000_000)
        cfg = self.cfg.refine
        accept = sample_episodes(self.env, jax.random.fold_in(key, 2), self.refine_split, cfg.accept_episodes)
        shaped = refined = split = None
        if cfg.guard_search_rounds > 0:
            shapes = sample_episodes(self.env, jax.random.fold_in(key, 3), self.refine_split, cfg.guard_search_episodes)
            shaped = search_and_accept(self.env, machine, cfg.guard_search_rounds, shapes, accept,
                                       self.refinement_caps(), self.cfg.time_weight, self.cfg.objective_weight,
                                       cfg.failure_cost, self.cfg.guard_atoms, self.guard_search_features())
            machine = shaped.machine
        search = sample_episodes(self.env, jax.random.fold_in(key, 0), self.refine_split, cfg.episodes)
        if cfg.generations > 0:
            refined = refine_machine(self.env, machine, cfg, jax.random.fold_in(key, 1), self.cfg.time_weight,
                                     search, accept, caps=self.refinement_caps(),
                                     objective_weight=self.cfg.objective_weight)
            machine = refined.machine
        if cfg.loop_split_rounds > 0:
            features = _feature_indices(self.env, cfg.loop_split_features)
            split = split_and_tune(self.env, machine, cfg, jax.random.fold_in(key, 4), self.cfg.time_weight,
                                   self.cfg.objective_weight, search, accept, self.refinement_caps(), features)
        return shaped, refined, split

    def tighten(self, machine: StateMachine, margin: float
                ) -> tuple[StateMachine, list[RewrittenGuard], list[TightenedGuard]]:
        """Clearance tightening on this run's validation episodes (the learning split), after
        the rewrite of receding guards where ``clearance_rewrite`` is on and of guards on the
        agent's own state where ``stroke_end_rewrite`` is on."""
        episodes = (self.val_params, self.val_inits, self.trial_caps())
        rewritten: list[RewrittenGuard] = []
        if self.cfg.clearance_rewrite:
            machine, rewritten = rewrite_receding_guards(self.env, machine, *episodes, margin)
        if self.cfg.stroke_end_rewrite:
            machine, stroke_ends = rewrite_stroke_ends(self.env, machine, *episodes, margin)
            rewritten += stroke_ends
        machine, tightened = tighten_clearance_guards(self.env, machine, *episodes, margin,
                                                      skip={(g.source, g.target) for g in rewritten})
        return machine, rewritten, tightened

    def validation_caps(self) -> EvalCaps:
        """Caps of every validation episode: the test caps, with at most
        ``validation_switches`` switches where that is set."""
        caps = self.env.caps
        if self.cfg.validation_switches is None:
            return caps
        return replace(caps, max_switches=min(caps.max_switches, self.cfg.validation_switches))

    def guard_search_features(self) -> tuple[int, ...] | None:
        """Indices of the features new atoms of the guard search may read (``None``: all)."""
        names = self.cfg.refine.guard_search_features
        return self.cfg.student.guard_features if names is None else _feature_indices(self.env, names)

    def refinement_caps(self) -> EvalCaps:
        """Caps of the guard search's, refinement's and run selection's episodes: the
        validation caps, with at most ``refine.max_switches`` switches where that is set."""
        caps = self.validation_caps()
        if self.cfg.refine.max_switches is None:
            return caps
        return replace(caps, max_switches=min(caps.max_switches, self.cfg.refine.max_switches))

    def trial_caps(self) -> EvalCaps:
        """Caps for pruning trials: a training episode of a finite system needs at most a few
        times the teachers' segments and horizon; a cycling machine is cut off there instead of
        running to the test caps (500 switches on the car). Infinite systems keep their horizon."""
        caps = self.validation_caps()
        if self.env.infinite:
            return caps
        return EvalCaps(max_switches=min(caps.max_switches, 3 * self.cfg.segments),
                        steps_per_mode=caps.steps_per_mode, max_steps=min(caps.max_steps, 3 * self.horizon))

    def _score_on_training_split(self) -> float:
        """Success of the best student on the validation episodes drawn from the training split
        itself (not ``learn_params``), for ``solved_patience``; the same seed as the validation
        episodes, drawn on first use."""
        if self._split_episodes is None:
            self._split_episodes = sample_episodes(
                self.env, jax.random.fold_in(self.key, 10_000_000), "train", self.cfg.validation_rollouts)
        params, inits = self._split_episodes
        return success_rate(self.env, self.best_machine, params, inits, self.validation_caps())

    def _stopping_rules(self, record: IterationRecord) -> None:
        cfg = self.cfg
        stale = self.iteration - 1 - self.best_iteration >= 2
        if self.best_cost < cfg.stop_cost or self.iteration >= cfg.max_iterations:
            self.finished = True
        elif stale and self.best_cost < 0.1 and self.best_success >= 1.0:
            self.finished = True
        elif (cfg.solved_patience is not None and (self.best_split_success or 0.0) >= 1.0
              and self.iteration - 1 - self.best_iteration >= cfg.solved_patience):
            self.finished = True
        elif (stale and self.since_restart >= 2) or (
                cfg.restart_cost is not None and self.best_cost > cfg.restart_cost and self.since_restart >= 3):
            # Restart from scratch: new teachers, no student (reference §2.5).
            self.student, self.teacher_plans, self.worst = None, None, None
            self.since_restart = 0
            record.restarted = True

    def result(self) -> FitResult:
        machine = self.best_machine if self.best_machine is not None else self.student.machine
        machine = prune_unreachable(machine)
        return FitResult(machine, self.history, self.best_iteration, self.last_data,
                         None if self.student is None else self.student.responsibilities)

    # ------------------------------------------------------------------ checkpointing
    def save(self, path: Path) -> None:
        arrays: dict[str, np.ndarray] = {}
        state: dict[str, Any] = {
            "version": CHECKPOINT_VERSION, "env": self.env.name, "seed": self.seed,
            "config": self.cfg.to_dict(), "iteration": self.iteration, "since_restart": self.since_restart,
            "finished": self.finished, "best_cost": self.best_cost, "best_success": self.best_success,
            "best_split_success": self.best_split_success,
            "best_iteration": self.best_iteration,
            "best_machine": None if self.best_machine is None else self.best_machine.to_dict(),
            "history": [asdict(r) for r in self.history],
            "student": None,
        }
        if self.student is not None:
            state["student"] = {"machine": self.student.machine.to_dict(), "cost": self.student.cost}
            arrays.update(mode_mean=self.student.modes.mean, mode_var=self.student.modes.var,
                          mode_prior=self.student.modes.prior, guard_std=self.student.guard_std,
                          responsibilities=self.student.responsibilities)
        if self.teacher_plans is not None:
            arrays.update(plan_u=np.asarray(self.teacher_plans.u), plan_z=np.asarray(self.teacher_plans.z))
        if self.worst is not None:
            arrays["worst"] = self.worst
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp_npz = path.with_suffix(".tmp.npz")
        np.savez(tmp_npz, **arrays)
        os.replace(tmp_npz, path.with_suffix(".npz"))
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(state, indent=1))
        os.replace(tmp, path)

    def load(self, path: Path) -> None:
        try:
            state = json.loads(path.read_text())
            arrays = dict(np.load(path.with_suffix(".npz")))
        except (OSError, ValueError) as exc:
            raise UserInputError(f"cannot read checkpoint {path}: {exc}") from None
        if state.get("version") != CHECKPOINT_VERSION or state.get("env") != self.env.name:
            raise UserInputError(f"checkpoint {path} is for another run (env {state.get('env')!r})")
        # A resumed run may raise the iteration limit; every other setting must match.
        # Refinement and clearance tightening run after the loop, so they may change too.
        # So may the number of learning runs: each run has its own checkpoint.
        # The stopping patience may change as well: like the limit, it only decides when to stop.
        after_loop = {"max_iterations": None, "solved_patience": None, "clearance_margin": None, "clearance_rewrite": None,
                      "stroke_end_rewrite": None, "single_start": None, "center_guards": None, "refine": None,
                      "best_of": None}
        saved = dict(state.get("config") or {}, **after_loop)
        saved.setdefault("fallback_guard_atoms", None)  # written before fallbacks existed
        saved.setdefault("objective_weight", 1.0)  # written before the weight existed: the full objective
        saved.setdefault("guard_features", None)  # written before guards could be restricted
        saved.setdefault("validation_switches", None)  # written before the validation switch budget
        saved.setdefault("learn_params", [])  # written before learning could change the training split
        saved.setdefault("restart_cost", 1.0)  # written before the restart threshold was a setting
        if isinstance(saved.get("student"), dict):
            saved["student"].setdefault("guard_features", None)
        wanted = dict(json.loads(json.dumps(self.cfg.to_dict())), **after_loop)
        teacher = saved.get("teacher")
        if isinstance(teacher, dict) and "method" not in teacher:
            # written before the teacher had a method: a gradient run, the CEM settings unused
            saved["teacher"] = {**{k: v for k, v in wanted.get("teacher", {}).items() if k.startswith("cem_")},
                                **teacher, "method": "adam"}
        if state.get("seed") != self.seed or saved != wanted:
            differ = [f"seed (checkpoint {state.get('seed')}, now {self.seed})"] if state.get("seed") != self.seed else []
            differ += [f"{k} (checkpoint {saved.get(k)!r}, now {wanted.get(k)!r})"
                       for k in sorted(set(saved) | set(wanted)) if saved.get(k) != wanted.get(k)]
            raise UserInputError(f"checkpoint {path} was written with another seed or configuration: "
                                 + "; ".join(differ))
        self.iteration, self.since_restart = state["iteration"], state["since_restart"]
        self.best_cost, self.best_iteration = state["best_cost"], state["best_iteration"]
        self.best_success = state.get("best_success", 0.0)
        self.best_split_success = state.get("best_split_success")
        stopped_by_limit = state["finished"] and state["iteration"] >= state["config"]["max_iterations"]
        self.finished = state["finished"] and not (stopped_by_limit and self.iteration < self.cfg.max_iterations)
        self.best_machine = None if state["best_machine"] is None else StateMachine.from_dict(state["best_machine"])
        self.history = [IterationRecord(**r) for r in state["history"]]
        if self.best_split_success is None and self.cfg.solved_patience is not None and self.best_machine is not None:
            # written before the patience rule, or with it off: score the best student now
            self.best_split_success = self._score_on_training_split()
        if state["student"] is not None:
            modes = ModeGaussians(arrays["mode_mean"], arrays["mode_var"], arrays["mode_prior"])
            self.student = Student(StateMachine.from_dict(state["student"]["machine"]), modes,
                                   arrays["guard_std"], arrays["responsibilities"], state["student"]["cost"])
        if "plan_u" in arrays:
            self.teacher_plans = Plan(jnp.asarray(arrays["plan_u"]), jnp.asarray(arrays["plan_z"]))
        self.worst = arrays.get("worst")
