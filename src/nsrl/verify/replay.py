"""Counterexamples and their replay in the JAX simulator and the pure-Python interpreter.

A :class:`Counterexample` is a concrete initial state plus the per-step observation noise
(and disturbance) sequence that drives the closed loop into a violation. It is accepted only
if it replays to the same kind of violation

* in the **JAX simulator and executor** (``env.step``/``env.features``/``env.safety_error`` with
  :func:`nsrl.programs.executor.policy_step`, float32, the user-facing code path), and
* in the **pure-Python interpreter** (:class:`~nsrl.programs.interpreter.Interpreter` fed the
  noisy features, with the verification model's float64 dynamics).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from nsrl.envs.base import GOAL_REACHED_TOL, SUCCESS_GOAL_MAX, Env
from nsrl.programs.statemachine import StateMachine
from nsrl.verify.config import Bounds, Perturbation
from nsrl.verify.guards import Tables
from nsrl.verify.models.base import VerificationModel
from nsrl.verify.simulate import NONE, SAFETY, SHORT_OF_GOAL, VIOLATION_NAMES, run_python


@dataclass
class ReplayOutcome:
    """What one replay saw."""

    violated: bool
    kind: str  # "safety", "stopped-short-of-goal" or "none"
    step: int  # control step of the first violation (-1: none)
    amount: float  # penetration depth (safety) or goal error − 0.1 (stopped short)
    summed_safety_error: float

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Counterexample:
    """A concrete admissible trajectory that violates the property."""

    env: str
    point: dict[str, float]  # coordinates in the initial box
    params: dict[str, float]
    initial_state: list[float]
    noise: list[list[float]]  # noise on the features read at steps 0..T-1
    disturbance: list[list[float]] | None  # added to the state after steps 0..T-1
    kind: str
    step: int
    amount: float
    strategy: dict[str, Any] | None = None  # the fixed adversary that produced it, if any
    replay: dict[str, ReplayOutcome] = field(default_factory=dict)

    @property
    def replays(self) -> bool:
        """Both replays reproduce a violation of the same kind."""
        return bool(self.replay) and all(r.violated and r.kind == self.kind for r in self.replay.values())

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["replay"] = {k: v.to_dict() for k, v in self.replay.items()}
        out["replays"] = self.replays
        return out

    def admissible(self, perturbation: Perturbation, dt: float, tol: float = 1e-12) -> bool:
        """Every noise and disturbance value lies within the perturbation bound."""
        if any(abs(v) > perturbation.delta + tol for row in self.noise for v in row):
            return False
        if self.disturbance is not None:
            bound = perturbation.step_disturbance(dt)
            if any(abs(v) > bound + tol for row in self.disturbance for v in row):
                return False
        return True


def _kind_name(kind: int) -> str:
    return VIOLATION_NAMES[kind]


def replay_python(model: VerificationModel, tables: Tables, cex: Counterexample, bounds: Bounds,
                  check_goal: bool = True) -> tuple[ReplayOutcome, Any]:
    """Replay with Python floats and the reference interpreter; returns the outcome and the trace."""
    trace = run_python(model, tables, cex.initial_state, cex.params, cex.noise, cex.disturbance,
                       _replay_bounds(bounds, cex), check_goal)
    if trace.violation == SAFETY:
        amount = trace.worst_margin
    elif trace.violation == SHORT_OF_GOAL:
        amount = trace.final_goal_error - SUCCESS_GOAL_MAX
    else:
        amount = trace.worst_margin
    outcome = ReplayOutcome(trace.violation != NONE, _kind_name(trace.violation), trace.violation_step,
                            float(amount), float(trace.safety_error))
    return outcome, trace


def _replay_bounds(bounds: Bounds, cex: Counterexample) -> Bounds:
    # Replay exactly the recorded steps (the violation is at the last one).
    return Bounds(bounds.max_switches, max(1, len(cex.noise)), bounds.steps_per_mode, bounds.dt)


@dataclass
class JaxTrace:
    states: np.ndarray  # (T+1, n)
    modes: np.ndarray  # (T,) mode active during each acted step
    actions: np.ndarray  # (T, A)
    steps: int


def _replay_scan(env: Env, arrays, state0, params, noise, dist, steps_per_mode: int, max_switches: int,
                 dt: float):
    """The perturbed closed loop of :mod:`nsrl.rollout`, scanned over the given noise (jitted)."""
    import jax
    import jax.numpy as jnp

    from nsrl.programs.executor import initial_carry, policy_step

    def body(carry, inputs):
        state, policy, done = carry
        e, w = inputs
        features = env.features(state, params) + e
        policy, action = policy_step(arrays, policy, features, steps_per_mode, max_switches)
        acting = ~done & ~policy.stopped
        nxt = env.step(state, action, params, dt) + w
        new_state = jnp.where(acting, nxt, state)
        safety = jnp.where(acting, env.safety_error(new_state, params), 0.0)
        reached = acting & (env.goal_error(new_state, params) < GOAL_REACHED_TOL)
        stopping = ~done & policy.stopped
        stop_goal = env.goal_error(state, params)
        new_done = done | policy.stopped | reached
        return (new_state, policy, new_done), (new_state, policy.mode, action, safety, acting, stopping, stop_goal)

    return jax.lax.scan(body, (state0, initial_carry(arrays), jnp.asarray(False)), (noise, dist))[1]


_JITTED: dict[str, Any] = {}


def replay_jax(env: Env, machine: StateMachine, cex: Counterexample, bounds: Bounds,
               check_goal: bool = True) -> tuple[ReplayOutcome, JaxTrace]:
    """Replay in the JAX simulator with the JAX executor (float32, as ``nsrl eval`` runs)."""
    import jax
    import jax.numpy as jnp

    from nsrl.programs.executor import compile_machine

    if "scan" not in _JITTED:
        # The caps are traced, not static: one compilation serves every bound.
        _JITTED["scan"] = jax.jit(_replay_scan, static_argnames=("env", "dt"))
    from nsrl.programs.executor import guard_nodes

    needed = max((guard_nodes(t.guard) for t in machine.transitions), default=1)
    arrays = compile_machine(machine, max_nodes=max(4, 1 << (needed - 1).bit_length()))  # few shapes, few compiles
    k = machine.num_modes
    steps = max(1, len(cex.noise))
    padded = max(64, 1 << (steps - 1).bit_length())  # one compilation per power of two
    noise = np.zeros((padded, env.feature_dim), dtype=np.float32)
    if cex.noise:
        noise[:steps] = np.asarray(cex.noise, dtype=np.float32).reshape(steps, env.feature_dim)
    dist = np.zeros((padded, env.state_dim), dtype=np.float32)
    if cex.disturbance:
        dist[: len(cex.disturbance)] = np.asarray(cex.disturbance, dtype=np.float32)
    params = {name: jnp.asarray(value, jnp.float32) for name, value in cex.params.items()}
    state0 = jnp.asarray(cex.initial_state, jnp.float32)
    out = _JITTED["scan"](env, arrays, state0, params, jnp.asarray(noise), jnp.asarray(dist),
                          steps_per_mode=jnp.asarray(bounds.steps_per_mode, jnp.int32),
                          max_switches=jnp.asarray(bounds.max_switches, jnp.int32), dt=bounds.dt)
    states, modes, actions, safety, acting, stopping, stop_goal = (np.asarray(a)[:steps] for a in out)
    safety, stop_goal = safety.astype(float), stop_goal.astype(float)
    kind, step, amount = NONE, -1, 0.0
    hits = np.flatnonzero(acting & (safety > 0))
    stops = np.flatnonzero(stopping)
    short = (check_goal and stops.size > 0 and int(modes[stops[0]]) == k
             and stop_goal[stops[0]] >= SUCCESS_GOAL_MAX)
    if hits.size and (not short or hits[0] < stops[0]):
        kind, step, amount = SAFETY, int(hits[0]), float(safety[hits[0]])
    elif short:
        kind, step, amount = SHORT_OF_GOAL, int(stops[0]), float(stop_goal[stops[0]] - SUCCESS_GOAL_MAX)
    n_acted = int(acting.sum())
    trace = JaxTrace(np.concatenate([np.asarray(state0)[None], states[:n_acted]]), modes[:n_acted].astype(int),
                     actions[:n_acted], n_acted)
    return ReplayOutcome(kind != NONE, _kind_name(kind), step, amount, float(safety.sum())), trace


def check_counterexample(env: Env, model: VerificationModel, tables: Tables, cex: Counterexample,
                         bounds: Bounds, check_goal: bool = True) -> Counterexample:
    """Replay ``cex`` both ways and record the outcomes in ``cex.replay`` (returned for chaining)."""
    cex.replay["python"] = replay_python(model, tables, cex, bounds, check_goal)[0]
    cex.replay["jax"] = replay_jax(env, tables.machine, cex, bounds, check_goal)[0]
    return cex
