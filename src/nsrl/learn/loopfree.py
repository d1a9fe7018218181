"""Loop-free policies: the teacher's traces (thesis §5.5.1, Figure 5-2).

A loop-free policy τ = ⟨H, T⟩ is a fixed sequence of ``S`` simple policies (constant raw
actions, the student's mode grammar), each applied for a fixed number ``P`` of integration
steps whose size Δᵢ ≤ Δ_max is a continuous variable, so the duration Tᵢ = P·Δᵢ can be
optimized by gradient. Parameters are unconstrained: action = 5·tanh(u), Δ = Δ_max·σ(z).

Two simulations of a plan exist:

* :func:`plan_cost` runs it with its own step sizes (differentiable, used by the teacher);
  per-step safety is weighted by Δᵢ/Δ_base so its sum approximates the base-step sum;
* :func:`replay_plan` runs it at the environment's base step, with each duration rounded
  to whole base steps — exactly what the student's state machine will execute — and
  records the feature sequence of every segment for guard synthesis (reference §2.9:
  evaluate plans at the step the student runs at).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from nsrl.envs.base import Env, Params

ACTION_LIMIT = 5.0
_EPS = 1e-3


class Plan(NamedTuple):
    """Unconstrained parameters of a batch-free loop-free policy with S segments."""

    u: jax.Array  # (S, A) pre-tanh actions
    z: jax.Array  # (S,) pre-sigmoid step sizes


def plan_actions(plan: Plan) -> jax.Array:
    return ACTION_LIMIT * jnp.tanh(plan.u)


def plan_step_sizes(plan: Plan, max_dt: float) -> jax.Array:
    return max_dt * jax.nn.sigmoid(plan.z)


def plan_from_segments(actions: jax.Array, durations: jax.Array, steps_per_segment: int,
                       max_dt: float) -> Plan:
    """Inverse map: constant actions (S, A) and durations in seconds (S,) → plan parameters."""
    a = jnp.clip(actions / ACTION_LIMIT, -1 + _EPS, 1 - _EPS)
    frac = jnp.clip(durations / (steps_per_segment * max_dt), _EPS, 1 - _EPS)
    return Plan(jnp.arctanh(a), jnp.log(frac) - jnp.log1p(-frac))


class PlanCost(NamedTuple):
    safety: jax.Array
    goal: jax.Array
    time: jax.Array
    objective: jax.Array

    def task_loss(self, time_weight: float, objective_weight: float = 1.0) -> jax.Array:
        """L(τ) of thesis eq. 5.4: safety + goal error (+ the benchmark's time and shaping terms)."""
        return self.safety + self.goal + time_weight * self.time + objective_weight * self.objective


def plan_cost(env: Env, plan: Plan, params: Params, init_state: jax.Array,
              steps_per_segment: int) -> PlanCost:
    """Simulate a plan with its own step sizes; differentiable in ``plan``."""
    actions = plan_actions(plan)
    dts = plan_step_sizes(plan, env.max_dt)
    weight = dts / env.dt

    def segment(carry, inputs):
        action, dt, w = inputs

        def step(c, _):
            state, safety, objective = c
            state = env.step(state, action, params, dt)
            return (state, safety + w * env.safety_error(state, params),
                    objective + w * env.objective(state, params)), None

        return jax.lax.scan(step, carry, None, length=steps_per_segment)[0], None

    zero = jnp.zeros((), init_state.dtype)
    (state, safety, objective), _ = jax.lax.scan(segment, (init_state, zero, zero), (actions, dts, weight))
    time = steps_per_segment * jnp.sum(dts)
    return PlanCost(safety, env.goal_error(state, params), time, objective)


class _BaseRun(NamedTuple):
    final_state: jax.Array
    safety: jax.Array
    objective: jax.Array
    taken: jax.Array  # steps actually taken (the run stops at the goal)
    states: jax.Array  # (H, state_dim) state after each step


def _run_at_base_step(env: Env, plan: Plan, params: Params, init_state: jax.Array, steps_per_segment: int,
                      horizon: int) -> _BaseRun:
    """Execute a plan at the base step with goal-reached termination, as the executor does."""
    bounds = jnp.cumsum(segment_steps(plan, env, steps_per_segment))
    actions = plan_actions(plan)

    def step(carry, t):
        state, safety, objective, done, taken = carry
        seg = jnp.minimum(jnp.searchsorted(bounds, t, side="right"), bounds.shape[0] - 1)
        active = (~done) & (t < bounds[-1])
        state = jnp.where(active, env.step(state, actions[seg], params), state)
        safety = safety + jnp.where(active, env.safety_error(state, params), 0.0)
        objective = objective + jnp.where(active, env.objective(state, params), 0.0)
        taken = taken + active.astype(jnp.int32)
        done = done | (active & (env.goal_error(state, params) < 0.01))
        return (state, safety, objective, done, taken), state

    zero = jnp.zeros((), init_state.dtype)
    carry0 = (init_state, zero, zero, jnp.asarray(False), jnp.asarray(0, jnp.int32))
    (state, safety, objective, _, taken), states = jax.lax.scan(step, carry0, jnp.arange(horizon))
    return _BaseRun(state, safety, objective, taken, states)


def base_step_cost(env: Env, plan: Plan, params: Params, init_state: jax.Array, steps_per_segment: int,
                   horizon: int) -> PlanCost:
    """The plan's cost executed at the base step, as :func:`replay_plan` runs it (no features)."""
    run = _run_at_base_step(env, plan, params, init_state, steps_per_segment, horizon)
    return PlanCost(run.safety, env.goal_error(run.final_state, params), run.taken * env.dt, run.objective)


class Replay(NamedTuple):
    """A plan executed at the base step. ``features[t]`` is read before step t."""

    features: jax.Array  # (H+1, F) features of states s_0 … s_H
    seg_steps: jax.Array  # (S,) base steps per segment (0 = segment dropped)
    seg_start: jax.Array  # (S,) index of each segment's first state
    safety: jax.Array
    goal: jax.Array
    time: jax.Array
    objective: jax.Array
    steps: jax.Array  # total steps actually taken (≤ H; the run stops at the goal)


def segment_steps(plan: Plan, env: Env, steps_per_segment: int, min_steps: int = 2) -> jax.Array:
    """Durations rounded to base steps; segments shorter than ``min_steps`` are dropped."""
    steps = jnp.round(steps_per_segment * plan_step_sizes(plan, env.max_dt) / env.dt).astype(jnp.int32)
    return jnp.where(steps < min_steps, 0, steps)


@partial(jax.jit, static_argnames=("env", "steps_per_segment", "horizon", "extension"))
def replay_plan(env: Env, plan: Plan, params: Params, init_state: jax.Array, steps_per_segment: int,
                horizon: int, extension: int) -> tuple[Replay, jax.Array]:
    """Execute a plan at the base step (goal-reached termination as the executor does).

    Also returns ``ext_features`` (S, extension, F): for every segment, the features seen
    if its action were held for ``extension`` more steps after its end — the data the
    student's guard search uses to price a guard that fires late (reference §2.3).
    """
    seg_steps = segment_steps(plan, env, steps_per_segment)
    bounds = jnp.cumsum(seg_steps)
    seg_start = bounds - seg_steps
    actions = plan_actions(plan)
    run = _run_at_base_step(env, plan, params, init_state, steps_per_segment, horizon)
    state, safety, objective, taken = run.final_state, run.safety, run.objective, run.taken
    states = jnp.concatenate([init_state[None], run.states], axis=0)
    features = jax.vmap(lambda s: env.features(s, params))(states)
    # A run that reaches the goal early truncates the segment it is in and drops the rest.
    seg_end = jnp.minimum(bounds, taken)
    seg_start = jnp.minimum(seg_start, taken)
    seg_steps = seg_end - seg_start

    def extend(seg):
        # Hold the segment's action past its end: prices guards that would fire too late.
        def ext_step(s, _):
            s = env.step(s, actions[seg], params)
            return s, env.features(s, params)

        return jax.lax.scan(ext_step, states[seg_end[seg]], None, length=extension)[1]

    ext_features = jax.vmap(extend)(jnp.arange(seg_steps.shape[0]))

    replay = Replay(features, seg_steps, seg_start, safety, env.goal_error(state, params),
                    taken * env.dt, objective, taken)
    return replay, ext_features
