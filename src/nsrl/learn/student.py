"""The student: a probabilistic state machine fitted to the teacher's segments (thesis §5.5.3).

Modes come from EM over the segments' actions (:mod:`nsrl.learn.em`), switching conditions
from Algorithm 1 on each transition separately (:mod:`nsrl.learn.guards`). The student keeps
Gaussian spreads for mode actions and guard values so the teacher can sample it
(:mod:`nsrl.learn.references`); its means form the deterministic state machine that is the
final output.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nsrl.envs.base import Env
from itertools import combinations

from nsrl.learn.em import ModeGaussians, fit_modes, init_modes, sign_patterns
from nsrl.learn.guards import EdgeFit, fit_start_transition, fit_transition
from nsrl.learn.segments import SegmentData
from nsrl.programs.statemachine import END, START, Mode, StateMachine, Transition


@dataclass(frozen=True)
class StudentConfig:
    """Settings of the student's imitation step."""

    num_modes: int = 3
    guard_atoms: int = 1  #: atoms per guard (the benchmarks' "Boolean tree depth")
    em_iterations: int = 3
    min_edge_mass: float = 0.25  #: positive evidence needed to create a transition
    #: fit mode → end guards (finite systems only). Off by default: the executor already stops
    #: at the goal, and a learned end guard only adds a way to stop early that the training
    #: data cannot rule out (on the car, ``m2 → end if 5θ ≤ 8.11`` fired at the start of
    #: tight test spots, where the first forward move is too short to turn the car).
    end_edges: bool = False
    extension: int = 100  #: steps a segment is extended to price guards that fire late
    late_cost: float = 1.0  #: price of a step by which a guard fires after the teacher's switch
    #: indices of the features guards may read (``None``: all)
    guard_features: tuple[int, ...] | None = None


@dataclass
class Student:
    machine: StateMachine  # deterministic: the means
    modes: ModeGaussians
    guard_std: np.ndarray  # (M+1, M+1) noise on guard values [source, target]
    responsibilities: np.ndarray  # (N, M) p(μ = m) of each segment
    cost: float  # summed guard-fitting cost

    @property
    def action_std(self) -> np.ndarray:
        return np.sqrt(np.maximum(self.modes.var, 1e-4))


def candidate_inits(data: SegmentData, num_modes: int, rng: np.random.Generator,
                    previous: ModeGaussians | None, limit: int) -> list[ModeGaussians | None]:
    """EM starting points to try: the previous student's modes, the ``num_modes`` most frequent
    action sign patterns, then other choices of ``num_modes`` among the ``num_modes + 1`` most
    frequent patterns. EM is local; when teachers mix more behaviours than there are modes,
    which ones become modes decides whether the student works (``None`` = the default start).
    """
    limit = max(limit, 1)
    inits: list[ModeGaussians | None] = [previous] if previous is not None else []
    inits.append(None)
    patterns = sign_patterns(data.actions, data.segment_weight)[:num_modes + 1]
    if len(patterns) > num_modes:
        for subset in combinations(patterns, num_modes):
            if len(inits) >= limit:
                break
            if list(subset) != patterns[:num_modes]:
                inits.append(init_modes(data.actions, data.segment_weight, num_modes, rng, list(subset)))
    return inits[:limit]


def fit_student(env: Env, data: SegmentData, config: StudentConfig, rng: np.random.Generator,
                init: ModeGaussians | None = None) -> Student:
    """EM for the modes (eqs. 5.11–5.15), then each transition by Algorithm 1 (eq. 5.13)."""
    weights = data.segment_weight
    modes, resp = fit_modes(data.actions, weights, config.num_modes, config.em_iterations, rng, init)
    m = config.num_modes
    finite = not env.infinite and config.end_edges
    # Label distribution of the segment that follows each segment; "end" when the trace ends.
    has_next = data.next_index >= 0
    next_resp = np.where(has_next[:, None], resp[np.maximum(data.next_index, 0)], 0.0)
    next_end = (~has_next).astype(float)

    fits: dict[tuple[int, int], EdgeFit] = {}
    for i in range(m):
        for j in list(range(m)) + [m]:
            if j == i or (j == m and not finite):
                continue
            p_next = next_end if j == m else next_resp[:, j]
            pos = weights * resp[:, i] * p_next
            neg = weights * resp[:, i] * (1.0 - p_next)
            if pos.sum() < config.min_edge_mass:
                continue
            fits[(i, j)] = fit_transition(data.window, data.window_valid, data.steps, pos, neg,
                                          config.guard_atoms, config.extension, config.late_cost,
                                          config.guard_features)

    # Start edges, from each teacher's first segment (the start pseudo-mode takes the argmax).
    firsts = data.first_index >= 0
    first_resp = resp[data.first_index[firsts]]
    tw = data.teacher_weight[firsts]
    start_mass = (tw[:, None] * first_resp).sum(axis=0)
    for j in range(m):
        if start_mass[j] >= config.min_edge_mass or j == int(np.argmax(start_mass)):
            pos = tw * first_resp[:, j]
            fits[(m, j)] = fit_start_transition(data.first_features[firsts], pos, tw * (1 - first_resp[:, j]),
                                                config.guard_features)

    machine = _to_machine(env, modes, fits, m)
    guard_std = np.full((m + 1, m + 1), 0.02)
    for (i, j), fit in fits.items():
        guard_std[i, j] = fit.noise_std
    return Student(machine, modes, guard_std, resp, float(sum(f.cost for f in fits.values())))


def _to_machine(env: Env, modes: ModeGaussians, fits: dict[tuple[int, int], EdgeFit], m: int) -> StateMachine:
    names = [f"m{i}" for i in range(m)]
    transitions = []
    for (i, j), fit in sorted(fits.items(), key=lambda kv: (kv[0][0] != m, kv[0])):
        source = START if i == m else names[i]
        target = END if j == m else names[j]
        transitions.append(Transition(source, target, fit.guard.to_guard()))
    return StateMachine(
        modes=tuple(Mode(names[i], tuple(float(v) for v in modes.mean[i])) for i in range(m)),
        transitions=tuple(transitions),
        feature_names=tuple(env.feature_names),
        action_names=tuple(env.action_names),
        env=env.name,
    )


def prune_unreachable(machine: StateMachine) -> StateMachine:
    """Drop modes no path from start reaches (and their transitions), renaming m0, m1, … in order."""
    reachable, frontier = set(), [START]
    while frontier:
        src = frontier.pop()
        for t in machine.outgoing(src):
            if t.target != END and t.target not in reachable:
                reachable.add(t.target)
                frontier.append(t.target)
    kept = [mo for mo in machine.modes if mo.name in reachable]
    rename = {mo.name: f"m{i}" for i, mo in enumerate(kept)}
    rename[START], rename[END] = START, END
    transitions = tuple(
        Transition(rename[t.source], rename[t.target], t.guard)
        for t in machine.transitions
        if (t.source == START or t.source in reachable) and (t.target == END or t.target in reachable)
    )
    return StateMachine(tuple(Mode(rename[mo.name], mo.bias, mo.weights) for mo in kept), transitions,
                        machine.feature_names, machine.action_names, machine.env, dict(machine.provenance))
