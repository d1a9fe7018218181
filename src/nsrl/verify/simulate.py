"""Perturbed closed-loop simulation on floats: batched NumPy runs and pure-Python replays.

Both follow the executor order of reference §2.8 (:mod:`nsrl.rollout`): read the current
state's features (plus the observation noise ``e_t``), maybe switch once, stop on entering
``end`` or on exceeding ``max_switches`` mode entries, otherwise apply the new mode's action
for one step (plus the disturbance ``w_t``), check safety on the new state, and end the
rollout once the goal error is below 0.01.

* :func:`run_batch` runs many adversaries at once with the NumPy back-end; it is what the
  falsifier searches with.
* :func:`run_python` runs one trajectory with Python floats, the model's float back-end
  and the unmodified reference :class:`~nsrl.programs.interpreter.Interpreter` fed the noisy
  features — the pure-Python replay of a counterexample.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from nsrl.envs.base import GOAL_REACHED_TOL, SUCCESS_GOAL_MAX
from nsrl.programs.interpreter import Interpreter
from nsrl.programs.statemachine import END, START
from nsrl.verify.config import Bounds
from nsrl.verify.guards import Tables, guard_value
from nsrl.verify.models.base import VerificationModel
from nsrl.verify.numbers import FLOAT, NUMPY

# Why a rollout stopped.
RUNNING, GOAL, END_MODE, NO_START, SWITCH_BOUND, STEP_BOUND, NONFINITE = range(7)
STOP_NAMES = ("running", "goal", "end", "no-start", "switch-bound", "step-bound", "non-finite")
# Kind of violation.
NONE, SAFETY, SHORT_OF_GOAL = 0, 1, 2
VIOLATION_NAMES = ("none", "safety", "stopped-short-of-goal")


@dataclass
class BatchPlan:
    """``N`` adversaries: at each step run ``i`` picks option ``r`` with probability ``prob[i, r]``
    and reads noise ``noise[i, r, source mode]`` / adds disturbance ``disturbance[i, r, source mode]``.

    The source mode is the mode at the start of the step (``K`` = start), whose guards the
    noise acts on. One option per run gives a *fixed per-mode offset* adversary; two options
    mixed at random give switch times anywhere inside the window the noise allows.
    """

    noise: np.ndarray  # (N, R, K+1, F)
    disturbance: np.ndarray  # (N, R, K+1, n)
    prob: np.ndarray  # (N, R), rows sum to 1

    @property
    def size(self) -> int:
        return self.noise.shape[0]


@dataclass
class BatchResult:
    """Per-run outcome of :func:`run_batch` (arrays of length N)."""

    violation: np.ndarray  # NONE / SAFETY / SHORT_OF_GOAL
    violation_step: np.ndarray  # step index of the first violation (-1: none)
    worst_margin: np.ndarray  # max over acted steps of the worst safety margin
    goal_excess: np.ndarray  # goal error − 0.1 where the machine stopped short (else -inf)
    stop: np.ndarray  # stop reason
    steps: np.ndarray
    switches: np.ndarray
    final_state: np.ndarray  # (N, n)
    options: np.ndarray = field(repr=False)  # (T, N) option index used at each step
    modes_before: np.ndarray = field(repr=False)  # (T, N) source mode at each step

    def score(self, check_goal: bool) -> np.ndarray:
        """How badly each run violated (> 0 for a safety violation; ≥ 0 short of the goal)."""
        if check_goal:
            return np.maximum(self.worst_margin, self.goal_excess)
        return self.worst_margin


def _stack(values: Sequence) -> np.ndarray:
    return np.stack([np.asarray(v, dtype=float) for v in values], axis=-1)


def run_batch(model: VerificationModel, tables: Tables, states: np.ndarray, params: dict[str, np.ndarray],
              plan: BatchPlan, bounds: Bounds, check_goal: bool = True,
              rng: np.random.Generator | None = None, stop_on_violation: bool = True) -> BatchResult:
    """Simulate ``N`` perturbed rollouts in lock-step (float64 NumPy).

    With ``stop_on_violation`` a run ends at its first violation (``worst_margin`` is then
    the penetration at that step), which is all the falsifier needs.
    """
    rng = rng or np.random.default_rng(0)
    n_runs = states.shape[0]
    k = tables.num_modes
    rows = np.arange(n_runs)
    state = np.array(states, dtype=float)
    mode = np.full(n_runs, k, dtype=np.int64)  # start pseudo-mode
    steps_in_mode = np.zeros(n_runs, dtype=np.int64)
    switches = np.zeros(n_runs, dtype=np.int64)
    steps = np.zeros(n_runs, dtype=np.int64)
    done = np.zeros(n_runs, dtype=bool)
    stop = np.full(n_runs, RUNNING, dtype=np.int64)
    violation = np.zeros(n_runs, dtype=np.int64)
    violation_step = np.full(n_runs, -1, dtype=np.int64)
    worst = np.full(n_runs, -np.inf)
    goal_excess = np.full(n_runs, -np.inf)
    cum_prob = np.cumsum(plan.prob, axis=1)
    n_options = plan.prob.shape[1]
    bias = np.array(tables.bias, dtype=float)  # (K, A)
    weights = np.zeros((k,) + (bias.shape[1], model.feature_dim))
    for m, w in enumerate(tables.weights):
        if w is not None:
            weights[m] = np.asarray(w)
    affine = tables.reads_features_in_actions()
    option_log: list[np.ndarray] = []
    mode_log: list[np.ndarray] = []

    features = _stack(model.features(NUMPY, list(state.T), params))  # (N, F)
    for t in range(bounds.max_steps):
        if done.all():
            break
        if n_options == 1:
            option = np.zeros(n_runs, dtype=np.int64)
        else:
            option = (rng.random(n_runs)[:, None] > cum_prob[:, :-1]).sum(axis=1)
        source = mode.copy()
        option_log.append(option.astype(np.int8))
        mode_log.append(source.astype(np.int16))
        observed = features + plan.noise[rows, option, source]
        # Guard values of every source's edges; each run reads its current source's row.
        values = np.full((n_runs, k + 1), -np.inf)
        obs_cols = list(observed.T)
        for src in range(k + 1):
            here = source == src
            if not here.any():
                continue
            for target, guard in tables.outgoing[src]:
                v = np.broadcast_to(np.asarray(guard_value(NUMPY, guard, obs_cols), dtype=float), (n_runs,))
                values[here, target] = v[here]
        # Tie order: modes by index, end last — exactly the column order of `values`.
        target = np.argmax(values, axis=1)
        best = values[rows, target]
        at_start = mode == k
        forced = ~at_start & (steps_in_mode >= bounds.steps_per_mode)
        has_edge = best > -np.inf
        switch = ~done & has_edge & (at_start | forced | (best >= 0.0))
        new_mode = np.where(switch, target, mode)
        new_switches = switches + switch
        entered_end = switch & (target == k)
        over = ~done & (new_switches > bounds.max_switches)
        no_start = ~done & at_start & ~has_edge
        stopping = ~done & (entered_end | over | no_start)
        stop = np.where(stopping & entered_end, END_MODE, stop)
        stop = np.where(stopping & ~entered_end & no_start, NO_START, stop)
        stop = np.where(stopping & ~entered_end & ~no_start & over, SWITCH_BOUND, stop)
        if check_goal:
            short = stopping & (entered_end | no_start)
            if short.any():
                goal = np.asarray(model.goal_error(NUMPY, list(state.T), params), dtype=float)
                goal = np.broadcast_to(goal, (n_runs,))
                excess = goal - SUCCESS_GOAL_MAX
                fail = short & (excess >= 0.0)
                goal_excess = np.where(short, excess, goal_excess)
                first = fail & (violation == NONE)
                violation = np.where(first, SHORT_OF_GOAL, violation)
                violation_step = np.where(first, t, violation_step)
        mode = np.where(done, mode, new_mode)
        switches = np.where(done, switches, new_switches)
        steps_in_mode = np.where(done, steps_in_mode, np.where(switch, 1, steps_in_mode + 1))
        done = done | stopping
        acting = ~done
        if not acting.any():
            break
        act_mode = np.clip(mode, 0, k - 1)
        action = bias[act_mode]
        if affine:
            action = action + np.einsum("naf,nf->na", weights[act_mode], observed)
        nxt = _stack(model.step(NUMPY, list(state.T), list(action.T), params, bounds.dt))
        nxt = nxt + plan.disturbance[rows, option, source]
        state = np.where(acting[:, None], nxt, state)
        next_features, margins = model.observe(NUMPY, list(state.T), params)
        features = _stack(next_features)
        if margins:
            margin = margins[0]
            for m in margins[1:]:
                margin = np.maximum(margin, m)
            margin = np.broadcast_to(np.asarray(margin, dtype=float), (n_runs,))
            worst = np.where(acting, np.maximum(worst, margin), worst)
            hit = acting & (margin > 0.0) & (violation == NONE)
            violation = np.where(hit, SAFETY, violation)
            violation_step = np.where(hit, t, violation_step)
        steps = steps + acting
        goal = np.broadcast_to(np.asarray(model.goal_error(NUMPY, list(state.T), params), dtype=float), (n_runs,))
        reached = acting & (goal < GOAL_REACHED_TOL)
        broken = acting & ~np.all(np.isfinite(state), axis=1)
        out_of_steps = acting & (steps >= bounds.max_steps)
        stop = np.where(reached, GOAL, np.where(broken, NONFINITE, np.where(out_of_steps, STEP_BOUND, stop)))
        done = done | reached | broken | out_of_steps
        if stop_on_violation:
            done = done | (violation != NONE)
    stop = np.where(~done, STEP_BOUND, stop)
    empty = np.zeros((0, n_runs))
    return BatchResult(
        violation=violation, violation_step=violation_step, worst_margin=worst, goal_excess=goal_excess,
        stop=stop, steps=steps, switches=switches, final_state=state,
        options=np.stack(option_log) if option_log else empty.astype(np.int8),
        modes_before=np.stack(mode_log) if mode_log else empty.astype(np.int16),
    )


@dataclass
class PythonTrace:
    """One pure-Python rollout: states (T+1, n), modes acted (T), stop reason, violation."""

    states: list[list[float]]
    modes: list[int]
    actions: list[list[float]]
    stop: int
    violation: int
    violation_step: int
    worst_margin: float
    safety_error: float
    final_goal_error: float
    switches: int


def run_python(model: VerificationModel, tables: Tables, state0: Sequence[float], params: dict[str, float],
               noise: Sequence[Sequence[float]], disturbance: Sequence[Sequence[float]] | None,
               bounds: Bounds, check_goal: bool = True,
               adversary: Callable[[int, int], tuple[Sequence[float], Sequence[float] | None]] | None = None,
               ) -> PythonTrace:
    """Replay one perturbed rollout with Python floats and the reference interpreter.

    ``noise[t]`` is added to the features read at step ``t`` and ``disturbance[t]`` (if
    given) to the state after step ``t``; steps beyond the given sequences are unperturbed.
    Alternatively ``adversary(t, source_mode)`` returns step ``t``'s noise and disturbance
    from the mode in force at the start of the step (``K`` = start), e.g. a fixed adversary.
    """
    machine = tables.machine
    policy = Interpreter(machine, steps_per_mode=bounds.steps_per_mode, max_switches=bounds.max_switches)
    index = {name: i for i, name in enumerate(machine.mode_names)}
    state = [float(v) for v in state0]
    states = [list(state)]
    modes: list[int] = []
    actions: list[list[float]] = []
    stop, violation, violation_step = STEP_BOUND, NONE, -1
    worst = -float("inf")
    total_safety = 0.0
    zero_f = [0.0] * model.feature_dim
    for t in range(bounds.max_steps):
        features = model.features(FLOAT, state, params)
        w: Sequence[float] | None = None
        if adversary is not None:
            e, w = adversary(t, tables.num_modes if policy.mode == START else index[policy.mode])
        else:
            e = noise[t] if t < len(noise) else zero_f
            if disturbance is not None and t < len(disturbance):
                w = disturbance[t]
        action = policy.act([f + de for f, de in zip(features, e)])
        if action is None:
            if policy.mode == END:
                stop = END_MODE
            elif policy.max_switches is not None and policy.switches > policy.max_switches:
                stop = SWITCH_BOUND
            else:
                stop = NO_START
            if check_goal and stop in (END_MODE, NO_START):
                if model.goal_error(FLOAT, state, params) >= SUCCESS_GOAL_MAX and violation == NONE:
                    violation, violation_step = SHORT_OF_GOAL, t
            break
        state = model.step(FLOAT, state, action, params, bounds.dt)
        if w is not None:
            state = [s + dw for s, dw in zip(state, w)]
        states.append(list(state))
        modes.append(index[policy.mode])
        actions.append([float(a) for a in action])
        margin = model.worst_margin(FLOAT, state, params)
        if margin is not None:
            worst = max(worst, margin)
            total_safety += model.safety_error(FLOAT, state, params)
            if margin > 0.0 and violation == NONE:
                violation, violation_step = SAFETY, t
        if model.goal_error(FLOAT, state, params) < GOAL_REACHED_TOL:
            stop = GOAL
            break
        if not all(v == v and abs(v) != float("inf") for v in state):
            stop = NONFINITE
            break
    return PythonTrace(states, modes, actions, stop, violation, violation_step, worst, total_safety,
                       float(model.goal_error(FLOAT, state, params)), policy.switches)
