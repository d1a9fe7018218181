"""Box-splitting bounded verification with falsification, in parallel (thesis §6.4.3).

:func:`verify` decides, for every initial state of a box, whether the perturbed closed loop
is safe within the bounds, by repeatedly processing boxes of a work queue (largest first):

1. **falsify** — simulate a few points of the box against the adversaries that broke the
   machine elsewhere (:mod:`nsrl.verify.falsify`);
2. if a point was broken, **refute** the whole box by a must-analysis under the fixed
   adversary that broke it (:mod:`nsrl.verify.reach`); otherwise **prove** it by a
   may-analysis under all admissible perturbations;
3. if neither succeeds, **split** the box in two — along the dimension whose lower half
   gets furthest in a trial propagation (``split="trial"``) or along the relatively widest
   one (``split="widest"``) — until ``max_depth``; what is left when the depth or the time
   limit is reached is *undecided*.

Boxes are independent, so they are spread over a process pool (``jobs``); every result is
a verdict for a box, so the volume fractions proven / refuted / undecided are exact sums.
Every reported counterexample has been replayed in the JAX simulator and in the pure-Python
interpreter (:mod:`nsrl.verify.replay`).
"""

from __future__ import annotations

import heapq
import itertools
import math
import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nsrl.envs.base import Env
from nsrl.programs.statemachine import StateMachine
from nsrl.verify.config import Bounds, Perturbation, VerifyInputError
from nsrl.verify.affine import AffinePropagator
from nsrl.verify.falsify import Candidate, Falsifier, sample_points
from nsrl.verify.guards import Tables
from nsrl.verify.models import model_for
from nsrl.verify.models.base import VerificationModel
from nsrl.verify.numbers import FLOAT, Box
from nsrl.verify.reach import FAILED, PROVED, REFUTED, Limits, Propagator, Strategy, init_box_dims
from nsrl.verify.replay import Counterexample, check_counterexample
from nsrl.verify.report import SAFE, SAFE_TO_BOUND, UNKNOWN, UNSAFE, BoxVerdict, VerificationReport
from nsrl.verify.simulate import VIOLATION_NAMES


@dataclass(frozen=True)
class VerifyConfig:
    """Settings of one verification run; every field has a default (``None``: the env's caps)."""

    perturbation: Perturbation = field(default_factory=Perturbation)
    #: bound on mode entries, counting the first (the executor's ``max_switches``)
    max_switches: int | None = None
    #: bound on control steps
    max_steps: int | None = None
    #: the executor's per-mode cap (forced switch), reference §2.8
    steps_per_mode: int | None = None
    check_goal: bool = True
    #: wall-clock budget of the whole run, seconds
    time_limit: float = 600.0
    jobs: int = 1
    max_depth: int = 30
    split: str = "trial"
    #: enclosure of the proofs: "box" (intervals) or "affine" (zonotopes, :mod:`nsrl.verify.affine`)
    enclosure: str = "box"
    #: falsification effort: random points per box, mixed adversaries per point, fixed
    #: adversaries tried per box, and the wider search over the whole initial box
    box_points: int = 4
    box_mixed: int = 2
    box_strategies: int = 6
    root_points: int = 40
    root_mixed: int = 4
    root_strategy_limit: int = 256
    max_counterexamples: int = 5
    seed: int = 0
    limits: Limits = field(default_factory=Limits)

    def __post_init__(self) -> None:
        if not (isinstance(self.time_limit, (int, float)) and math.isfinite(self.time_limit) and self.time_limit > 0):
            raise VerifyInputError(f"time limit must be a positive number of seconds, got {self.time_limit!r}")
        if not isinstance(self.jobs, int) or self.jobs < 1:
            raise VerifyInputError(f"jobs must be a positive integer, got {self.jobs!r}")
        if self.split not in ("trial", "widest"):
            raise VerifyInputError(f"split must be 'trial' or 'widest', got {self.split!r}")
        if self.enclosure not in ("box", "affine"):
            raise VerifyInputError(f"enclosure must be 'box' or 'affine', got {self.enclosure!r}")
        if not isinstance(self.max_depth, int) or self.max_depth < 0:
            raise VerifyInputError(f"max_depth must be a non-negative integer, got {self.max_depth!r}")


# ------------------------------------------------------------------------------ inputs
def check_machine(env: Env, machine: StateMachine) -> None:
    """Raise :class:`VerifyInputError` if ``machine`` cannot run in ``env``."""
    if machine.env is not None and machine.env != env.name:
        raise VerifyInputError(f"the policy is for env {machine.env!r}, not {env.name!r}")
    if len(machine.feature_names) != env.feature_dim:
        raise VerifyInputError(f"the policy reads {len(machine.feature_names)} features but env {env.name!r} "
                               f"has {env.feature_dim}")
    if len(machine.action_names) != env.action_dim:
        raise VerifyInputError(f"the policy outputs {len(machine.action_names)} actions but env {env.name!r} "
                               f"takes {env.action_dim}")


def default_box(env: Env, model: VerificationModel, split: Any = "test") -> Box:
    """The split's parameter ranges × the initial-state noise ranges of ``env.init``."""
    ranges = dict(env.resolve_split(split))
    ranges.update(model.init_ranges())
    return Box.from_ranges({name: ranges[name] for name in init_box_dims(model)})


def check_box(box: Box, model: VerificationModel) -> None:
    expected = init_box_dims(model)
    if tuple(box.names) != expected:
        raise VerifyInputError(f"the initial box must have dimensions {', '.join(expected)}; got {', '.join(box.names)}")
    for name, lo, hi in zip(box.names, box.low, box.high):
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise VerifyInputError(f"initial box: {name} range must be finite, got [{lo}, {hi}]")
        if lo > hi:
            raise VerifyInputError(f"initial box is empty: {name} ∈ [{lo}, {hi}]")


# ------------------------------------------------------------------------------ the work
@dataclass
class _Job:
    box: Box
    depth: int
    hints: tuple[Strategy, ...] = ()
    known: str | None = None  # PROVED/REFUTED result of a trial on exactly this box
    known_complete: bool = False


@dataclass
class _JobResult:
    box: Box
    depth: int
    verdict: str  # SAFE / SAFE_TO_BOUND / UNSAFE / UNKNOWN / "split"
    children: list[_Job] = field(default_factory=list)
    candidate: Candidate | None = None
    reason: str = ""
    strategy: Strategy | None = None  # the fixed adversary that refuted the box
    propagations: int = 0
    falsify_s: float = 0.0
    reach_s: float = 0.0
    cpu_s: float = 0.0


class _Worker:
    """Everything one process needs to process boxes (built once per process)."""

    def __init__(self, machine_data: dict, env_name: str, config: VerifyConfig, root: Box,
                 strategies: list[Strategy]) -> None:
        self.model = model_for(env_name)
        self.tables = Tables.from_machine(StateMachine.from_dict(machine_data))
        self.config = config
        self.root = root
        self.bounds = _bounds(config, env_name)
        propagator = AffinePropagator if config.enclosure == "affine" else Propagator
        self.propagator = propagator(self.model, self.tables, config.perturbation, self.bounds,
                                     config.check_goal, config.limits)
        self.falsifier = Falsifier(self.model, self.tables, config.perturbation, self.bounds, root.names,
                                   config.check_goal, seed=config.seed + 1)
        self.strategies = strategies

    def _falsify(self, box: Box, hints: tuple[Strategy, ...]) -> list[Candidate]:
        strategies = list(dict.fromkeys(hints + tuple(self.strategies)))
        points = sample_points(np.array(box.low), np.array(box.high), self.config.box_points,
                               self.falsifier.rng, corners=False)
        return self.falsifier.search(points, strategies, mixed=self.config.box_mixed)[0]

    def run(self, job: _Job, deadline: float) -> _JobResult:
        """Process one box and account the CPU time it took."""
        cpu = time.process_time()
        result = self.process(job, deadline)
        result.cpu_s = time.process_time() - cpu
        return result

    def process(self, job: _Job, deadline: float) -> _JobResult:
        box, cfg = job.box, self.config
        result = _JobResult(box, job.depth, UNKNOWN)
        if job.known == PROVED:
            result.verdict = SAFE if job.known_complete else SAFE_TO_BOUND
            return result
        if job.known == REFUTED and job.hints:
            result.verdict, result.reason = UNSAFE, "every initial state violates under a fixed adversary"
            result.strategy = job.hints[0]
            return result
        start = time.perf_counter()
        try:
            if job.hints:
                # The parent was broken by these adversaries: they usually break this half too.
                outcome = self._refute(job, list(job.hints), deadline, result)
                if outcome is not None:
                    return outcome
            t_falsify = time.perf_counter()
            candidates = self._falsify(box, job.hints)
            result.falsify_s += time.perf_counter() - t_falsify
            if candidates:
                result.candidate = candidates[0]
                strategies = [c.strategy for c in candidates if c.strategy is not None]
                outcome = self._refute(job, strategies or list(self.strategies[:1]), deadline, result)
                if outcome is not None:
                    return outcome
                # The adversaries broke inner points only: split the relatively widest side.
                result.reason = "a counterexample was found inside the box but at no corner"
                if job.depth >= cfg.max_depth or time.time() > deadline:
                    return result
                relative = [w / r if r > 0 else 0.0 for w, r in zip(box.widths, self.root.widths)]
                low, high = box.split(int(np.argmax(relative)))
                hints = tuple(dict.fromkeys(strategies))[:3]
                result.verdict = "split"
                result.children = [_Job(low, job.depth + 1, hints), _Job(high, job.depth + 1, hints)]
                return result
            r = self.propagator.run(box, None, deadline)
            result.propagations += 1
            if r.status == PROVED:
                result.verdict = SAFE if r.complete else SAFE_TO_BOUND
                return result
            result.reason = r.reason
            if job.depth >= cfg.max_depth or time.time() > deadline:
                return result
            result.verdict, result.children = "split", self._split(job, None, (), deadline, result)
            return result
        finally:
            result.reach_s = time.perf_counter() - start - result.falsify_s

    def _refute(self, job: _Job, strategies: list[Strategy], deadline: float,
                result: _JobResult) -> _JobResult | None:
        """Try to refute the whole box under fixed adversaries, else split it; ``None`` if
        no adversary breaks any corner of the box.

        The must-analysis only pays off when the fixed adversary breaks the whole box, so it
        is tried only if it breaks every corner and the centre; otherwise the box is split
        along the dimension across whose opposite faces the adversary's effect (the worst
        penetration) differs most.
        """
        box = job.box
        strategies = list(dict.fromkeys(strategies))[:3]
        corners = np.array(box.corners() + [box.center], dtype=float)
        best: tuple[float, Strategy, np.ndarray] | None = None
        for strategy in strategies:
            t_falsify = time.perf_counter()
            run = self.falsifier.run_strategy(corners, strategy)
            result.falsify_s += time.perf_counter() - t_falsify
            broken = run.violation != 0
            if not broken.any():
                continue
            score = float(broken.mean())
            if best is None or score > best[0]:
                best = (score, strategy, run.score(self.config.check_goal))
            if bool(broken.all()):
                # One must-analysis per box: the first adversary that breaks every corner.
                r = self.propagator.run(box, strategy, deadline)
                result.propagations += 1
                if r.status == REFUTED:
                    result.verdict = UNSAFE
                    result.reason = "every initial state violates under a fixed adversary"
                    result.strategy = strategy
                    return result
                break
        if best is None:
            return None
        result.reason = "a fixed adversary breaks part of the box"
        if job.depth >= self.config.max_depth or time.time() > deadline:
            return result
        _, strategy, scores = best
        axis = self._phase_axis(box, corners[:-1], scores[:-1])
        low, high = box.split(axis)
        hints = (strategy,) + tuple(s for s in strategies if s != strategy)
        result.verdict = "split"
        result.children = [_Job(low, job.depth + 1, hints), _Job(high, job.depth + 1, hints)]
        return result

    def _phase_axis(self, box: Box, corners: np.ndarray, scores: np.ndarray) -> int:
        """The dimension across whose opposite faces the adversary's effect differs most."""
        relative = [w / r if r > 0 else 0.0 for w, r in zip(box.widths, self.root.widths)]
        scores = np.where(np.isfinite(scores), scores, -1.0)
        best_axis, best_key = 0, (-1.0, -1.0)
        index = {tuple(c): j for j, c in enumerate(corners.tolist())}
        for i, w in enumerate(box.widths):
            if w <= 0:
                continue
            diffs = []
            for j, c in enumerate(corners.tolist()):
                if c[i] == box.low[i]:
                    partner = index.get(tuple(c[:i] + [box.high[i]] + c[i + 1:]))
                    if partner is not None:
                        diffs.append(abs(float(scores[j]) - float(scores[partner])))
            key = (float(np.mean(diffs)) if diffs else 0.0, relative[i])
            if key > best_key:
                best_axis, best_key = i, key
        return best_axis

    def _split(self, job: _Job, strategy: Strategy | None, hints: tuple[Strategy, ...], deadline: float,
               result: _JobResult) -> list[_Job]:
        box, root = job.box, self.root
        relative = [w / r if r > 0 else 0.0 for w, r in zip(box.widths, root.widths)]
        axes = [i for i, w in enumerate(relative) if w > 0]
        if not axes:
            axes = [int(np.argmax(box.widths))]
        best_axis = max(axes, key=lambda i: relative[i])
        known: tuple[str | None, bool] = (None, False)
        if self.config.split == "trial" and len(axes) > 1:
            best_score = -1.0
            for i in sorted(axes, key=lambda i: -relative[i]):
                half = box.split(i)[0]
                r = self.propagator.run(half, strategy, deadline)
                result.propagations += 1
                score = math.inf if r.status in (PROVED, REFUTED) else float(r.step)
                if score > best_score:
                    best_score, best_axis = score, i
                    known = (r.status if r.status != FAILED else None, r.complete)
                if score == math.inf:
                    break
        low, high = box.split(best_axis)
        return [_Job(low, job.depth + 1, hints, known[0], known[1]), _Job(high, job.depth + 1, hints)]


_WORKER: _Worker | None = None


def _init_worker(payload: tuple) -> None:
    global _WORKER
    _WORKER = _Worker(*payload)


def _run_job(job: _Job, deadline: float) -> _JobResult:
    assert _WORKER is not None
    return _WORKER.run(job, deadline)


def _bounds(config: VerifyConfig, env_name: str) -> Bounds:
    from nsrl.envs import make

    env = make(env_name)
    caps = env.caps
    return Bounds(
        max_switches=config.max_switches if config.max_switches is not None else caps.max_switches,
        max_steps=config.max_steps if config.max_steps is not None else caps.max_steps,
        steps_per_mode=config.steps_per_mode if config.steps_per_mode is not None else caps.steps_per_mode,
        dt=float(env.dt),
    )


# ------------------------------------------------------------------------------ driver
def verify(machine: StateMachine, env: Env, split: Any = "test", init_box: Box | None = None,
           config: VerifyConfig | None = None, policy_name: str = "policy",
           progress: Callable[[dict[str, float]], None] | None = None) -> VerificationReport:
    """Bounded safety verification of ``machine`` in ``env`` under a δ-perturbation.

    ``init_box`` defaults to the split's parameter ranges × the initial-state noise ranges.
    Returns a :class:`~nsrl.verify.report.VerificationReport`; raises
    :class:`~nsrl.verify.config.VerifyInputError` on bad input.
    """
    config = config or VerifyConfig()
    started = time.time()
    deadline = started + config.time_limit
    check_machine(env, machine)
    model = model_for(env.name)
    if tuple(model.param_names) != tuple(env.param_names):
        raise VerifyInputError(f"verification model of {env.name!r} has parameters {model.param_names}, "
                               f"the env {env.param_names}")
    root = init_box if init_box is not None else default_box(env, model, split)
    check_box(root, model)
    bounds = _bounds(config, env.name)
    tables = Tables.from_machine(machine)
    if config.enclosure == "affine" and tables.reads_features_in_actions():
        raise VerifyInputError("the affine enclosure needs constant mode actions; this policy has affine ones "
                               "(use the box enclosure)")

    # 1. A wider falsification over the whole box ranks the adversaries.
    t0 = time.perf_counter()
    falsifier = Falsifier(model, tables, config.perturbation, bounds, root.names, config.check_goal, config.seed)
    all_strategies = falsifier.fixed_strategies(limit=config.root_strategy_limit)
    points = sample_points(np.array(root.low), np.array(root.high), config.root_points, falsifier.rng)
    root_candidates, hits = falsifier.search(points, all_strategies, mixed=config.root_mixed)
    ranked = [all_strategies[i] for i in np.argsort(-hits, kind="stable") if hits[i] > 0]
    box_strategies = list(dict.fromkeys(ranked[: config.box_strategies] + all_strategies[:2]))
    falsify_root_s = time.perf_counter() - t0

    # 2. The box-splitting loop.
    t1 = time.perf_counter()
    payload = (machine.to_dict(), env.name, config, root, box_strategies)
    verdicts: list[BoxVerdict] = []
    best_per_point: dict[tuple, Candidate] = {}
    for cand in root_candidates:  # best first: keep each point's worst violation
        best_per_point.setdefault((cand.point, cand.kind), cand)
    candidates: list[Candidate] = list(best_per_point.values())[:50]
    counter = itertools.count()
    queue: list[tuple[float, int, _Job]] = []

    def push(job: _Job) -> None:
        heapq.heappush(queue, (-job.box.volume(root), next(counter), job))

    push(_Job(root, 0))
    stats = {"boxes_processed": 0, "propagations": 0, "max_depth": 0, "jobs": config.jobs,
             "falsify_s": 0.0, "reach_s": 0.0, "cpu_s": 0.0}
    decided = {"proven": 0.0, "refuted": 0.0}

    def absorb(res: _JobResult) -> None:
        stats["boxes_processed"] += 1
        stats["propagations"] += res.propagations
        stats["max_depth"] = max(stats["max_depth"], res.depth)
        stats["falsify_s"] += res.falsify_s
        stats["reach_s"] += res.reach_s
        stats["cpu_s"] += res.cpu_s
        if res.candidate is not None and len(candidates) < 400:
            candidates.append(res.candidate)
        if res.verdict == "split":
            for child in res.children:
                push(child)
            return
        verdicts.append(BoxVerdict(res.box, res.verdict, res.depth, res.reason,
                                   res.strategy.to_json() if res.strategy is not None else None))
        vol = res.box.volume(root)
        if res.verdict in (SAFE, SAFE_TO_BOUND):
            decided["proven"] += vol
        elif res.verdict == UNSAFE:
            decided["refuted"] += vol
        if progress is not None:
            progress({"proven": decided["proven"], "refuted": decided["refuted"], "elapsed": time.time() - started,
                      "boxes": stats["boxes_processed"]})

    # Leave time for replaying counterexamples at the end.
    loop_deadline = deadline - min(10.0, 0.1 * config.time_limit)
    if config.jobs == 1:
        worker = _Worker(*payload)
        while queue and time.time() < loop_deadline:
            absorb(worker.run(heapq.heappop(queue)[2], loop_deadline))
    else:
        context = multiprocessing.get_context("spawn")
        pool = ProcessPoolExecutor(max_workers=config.jobs, mp_context=context, initializer=_init_worker,
                                   initargs=(payload,))
        running: dict[Future, _Job] = {}
        try:
            while (queue or running) and time.time() < loop_deadline:
                while queue and len(running) < 2 * config.jobs:
                    job = heapq.heappop(queue)[2]
                    running[pool.submit(_run_job, job, loop_deadline)] = job
                done, _ = wait(list(running), timeout=max(0.0, loop_deadline - time.time()),
                               return_when=FIRST_COMPLETED)
                for fut in done:
                    running.pop(fut)
                    absorb(fut.result())
        finally:
            for job in running.values():
                push(job)
            pool.shutdown(wait=True, cancel_futures=True)
    for _, _, job in queue:
        verdicts.append(BoxVerdict(job.box, UNKNOWN, job.depth, "not processed within the time limit"))
    reach_wall = time.perf_counter() - t1

    # 3. Replay counterexamples (best first, one per kind before repeats).
    t2 = time.perf_counter()
    cexes = _replayed_counterexamples(env, model, tables, candidates, config, bounds, root)
    replay_s = time.perf_counter() - t2

    stats["boxes_final"] = len(verdicts)
    stats["candidates"] = len(candidates)
    stats["fixed_adversaries"] = len(all_strategies)
    timings = {"total": time.time() - started, "falsify_root": falsify_root_s, "boxes": reach_wall,
               "replay": replay_s}
    settings = {
        "perturbation": config.perturbation.to_dict(),
        "bounds": bounds.to_dict(),
        "check_goal": config.check_goal,
        "time_limit": config.time_limit,
        "jobs": config.jobs,
        "split": config.split,
        "enclosure": config.enclosure,
        "max_depth": config.max_depth,
        "seed": config.seed,
        "profile_dims": list(model.param_names),
        "machine": machine.to_dict(),
    }
    return VerificationReport(env.name, policy_name, root, settings, verdicts, cexes, timings, stats)


def _replayed_counterexamples(env: Env, model: VerificationModel, tables: Tables, candidates: list[Candidate],
                              config: VerifyConfig, bounds: Bounds, root: Box) -> list[Counterexample]:
    found: list[Counterexample] = []
    if config.max_counterexamples <= 0:
        return found
    unique: dict[tuple, Candidate] = {}
    for c in candidates:
        unique.setdefault((c.point, c.kind), c)
    ordered = sorted(unique.values(), key=lambda c: -c.score)
    kinds_seen: set[int] = set()
    first = [c for c in ordered if not (c.kind in kinds_seen or kinds_seen.add(c.kind))]
    ordered = first + [c for c in ordered if c not in first]
    tried = 0
    for cand in ordered:
        if len(found) >= config.max_counterexamples or tried >= 4 * config.max_counterexamples:
            break
        tried += 1
        cex = candidate_to_counterexample(model, cand, root, env.name)
        if not cex.admissible(config.perturbation, bounds.dt):
            continue
        check_counterexample(env, model, tables, cex, bounds, config.check_goal)
        if cex.replays:
            cex.amount = cex.replay["python"].amount
            found.append(cex)
    return found


def candidate_to_counterexample(model: VerificationModel, cand: Candidate, root: Box, env_name: str) -> Counterexample:
    """The concrete initial state and perturbation sequence of a falsifier run."""
    point = dict(zip(root.names, cand.point))
    params = {name: point[name] for name in model.param_names}
    init = {name: point[name] for name in model.init_names}
    state0 = [float(v) for v in model.initial_state(FLOAT, init, params)]
    disturbance = cand.disturbance.tolist() if np.any(cand.disturbance) else None
    strategy = cand.strategy.to_json() if cand.strategy is not None else None
    return Counterexample(env_name, point, params, state0, cand.noise.tolist(), disturbance,
                          VIOLATION_NAMES[cand.kind], cand.step, cand.score, strategy)


__all__ = ["VerifyConfig", "verify", "default_box", "check_machine", "candidate_to_counterexample"]
