"""Closed-loop execution of a state-machine policy in an environment, batched in JAX.

The order of operations within a control step follows the authors' executor (reference
§2.8): the policy reads the *current* state's features and maybe switches (at most once);
entering ``end`` stops the rollout before any action; otherwise the *new* mode's action is
applied for one base step, that step's safety error is added, and the rollout ends when
the goal error falls below 0.01 (goal-reached termination; for "infinite" systems the goal
error is the time still to survive, so this is the end of the required duration). In an
"infinite" episode (``env.is_infinite(params)``) transitions into ``end`` are ignored, as in
the authors' executor.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from nsrl.envs.base import GOAL_REACHED_TOL, SUCCESS_GOAL_MAX, SUCCESS_SAFETY_MAX, Env, EvalCaps, Params
from nsrl.programs.executor import MachineArrays, PolicyCarry, initial_carry, policy_step


class RolloutCarry(NamedTuple):
    state: jax.Array
    policy: PolicyCarry
    safety: jax.Array
    steps: jax.Array
    done: jax.Array


class RolloutOutcome(NamedTuple):
    """Per-rollout results (each field has a leading batch axis when batched)."""

    success: jax.Array
    safety: jax.Array  # summed safety error
    goal: jax.Array  # goal error at the final state
    steps: jax.Array  # control steps taken
    switches: jax.Array  # mode entries, including the first
    finite: jax.Array  # False if the simulator produced NaN/inf
    final_state: jax.Array


def _without_end_in_infinite(env: Env, machine: MachineArrays, params: Params) -> MachineArrays:
    """Drop the transitions into ``end`` in an "infinite" episode (reference §1)."""
    end = machine.num_modes
    keep = machine.edge_exists[:, end] & ~env.is_infinite(params)
    return machine._replace(edge_exists=machine.edge_exists.at[:, end].set(keep))


def _closed_loop_step(env: Env, machine: MachineArrays, params: Params, caps: EvalCaps,
                      carry: RolloutCarry) -> tuple[RolloutCarry, tuple[jax.Array, jax.Array, jax.Array]]:
    machine = _without_end_in_infinite(env, machine, params)
    features = env.features(carry.state, params)
    policy, action = policy_step(machine, carry.policy, features, caps.steps_per_mode, caps.max_switches)
    # A finished rollout keeps its policy state: in a batch it is stepped until the slowest
    # rollout ends, and its frozen state must not count forced switches or entries into end.
    policy = jax.tree_util.tree_map(lambda new, old: jnp.where(carry.done, old, new), policy, carry.policy)
    acting = ~carry.done & ~policy.stopped
    next_state = env.step(carry.state, action, params)
    state = jnp.where(acting, next_state, carry.state)
    safety = carry.safety + jnp.where(acting, env.safety_error(state, params), 0.0)
    steps = carry.steps + acting.astype(jnp.int32)
    reached = env.goal_error(state, params) < GOAL_REACHED_TOL
    broken = ~jnp.all(jnp.isfinite(state))
    done = carry.done | policy.stopped | (acting & (reached | broken)) | (steps >= caps.max_steps)
    new = RolloutCarry(state, policy, safety, steps, done)
    return new, (state, policy.mode, jnp.where(acting, action, jnp.nan))


def _outcome(env: Env, params: Params, carry: RolloutCarry) -> RolloutOutcome:
    goal = env.goal_error(carry.state, params)
    finite = jnp.all(jnp.isfinite(carry.state)) & jnp.isfinite(carry.safety)
    success = finite & (carry.safety <= SUCCESS_SAFETY_MAX) & (goal < SUCCESS_GOAL_MAX)
    return RolloutOutcome(success, carry.safety, goal, carry.steps, carry.policy.switches, finite, carry.state)


@partial(jax.jit, static_argnames=("env", "caps", "chunk"))
def evaluate_batch(env: Env, machine: MachineArrays, params: Params, init_states: jax.Array,
                   caps: EvalCaps, chunk: int = 200) -> RolloutOutcome:
    """Run one rollout per (params, initial state) pair until every rollout is done.

    Time advances in scanned chunks of ``chunk`` steps inside a while loop that exits as soon
    as all rollouts have ended, so long caps cost nothing unless they are used.
    """
    final, _ = _run_batch(env, machine, params, init_states, caps, chunk, with_objective=False)
    return jax.vmap(lambda p, c: _outcome(env, p, c))(params, final)


@partial(jax.jit, static_argnames=("env", "caps", "chunk"))
def task_losses(env: Env, machine: MachineArrays, params: Params, init_states: jax.Array, caps: EvalCaps,
                time_weight: float | jax.Array, objective_weight: float | jax.Array = 1.0,
                chunk: int = 200) -> tuple[RolloutOutcome, jax.Array]:
    """Outcomes and closed-loop task losses of one rollout per (params, initial state) pair.

    The loss is the teacher's (thesis eq. 5.9, :meth:`nsrl.learn.loopfree.PlanCost.task_loss`)
    measured on the policy's own rollout: summed safety error + final goal error +
    ``time_weight`` · episode time + ``objective_weight`` · the environment's summed per-step
    objective.
    """
    final, objective = _run_batch(env, machine, params, init_states, caps, chunk, with_objective=True)
    outcome = jax.vmap(lambda p, c: _outcome(env, p, c))(params, final)
    loss = outcome.safety + outcome.goal + time_weight * final.steps * env.dt + objective_weight * objective
    return outcome, loss


def _run_batch(env: Env, machine: MachineArrays, params: Params, init_states: jax.Array, caps: EvalCaps,
               chunk: int, with_objective: bool) -> tuple[RolloutCarry, jax.Array]:
    """Step every rollout until all are done; also sum ``env.objective`` over the steps taken."""
    batch = init_states.shape[0]
    policy0 = jax.vmap(lambda _: initial_carry(machine))(jnp.arange(batch))
    carry0 = RolloutCarry(init_states, policy0, jnp.zeros(batch, init_states.dtype),
                          jnp.zeros(batch, jnp.int32), jnp.zeros(batch, bool))

    def step(p: Params, c: RolloutCarry, objective: jax.Array) -> tuple[RolloutCarry, jax.Array]:
        new = _closed_loop_step(env, machine, p, caps, c)[0]
        if with_objective:
            acted = new.steps > c.steps
            objective = objective + jnp.where(acted, env.objective(new.state, p), 0.0)
        return new, objective

    def run_chunk(loop: tuple[RolloutCarry, jax.Array]) -> tuple[RolloutCarry, jax.Array]:
        return jax.lax.scan(lambda c, _: (jax.vmap(step)(params, *c), None), loop, None, length=chunk)[0]

    return jax.lax.while_loop(lambda loop: ~jnp.all(loop[0].done), run_chunk,
                              (carry0, jnp.zeros(batch, init_states.dtype)))


class Trajectory(NamedTuple):
    """A recorded rollout: ``states[0]`` is the initial state; ``length`` valid steps."""

    states: jax.Array  # (T+1, state_dim)
    modes: jax.Array  # (T,) mode active during each step
    actions: jax.Array  # (T, action_dim), NaN after the rollout ended
    length: jax.Array
    outcome: RolloutOutcome


@partial(jax.jit, static_argnames=("env", "caps", "max_steps"))
def record_rollout(env: Env, machine: MachineArrays, params: Params, init_state: jax.Array,
                   caps: EvalCaps, max_steps: int) -> Trajectory:
    """Run one rollout for at most ``max_steps`` steps, recording every state."""
    carry0 = RolloutCarry(init_state, initial_carry(machine), jnp.zeros((), init_state.dtype),
                          jnp.zeros((), jnp.int32), jnp.asarray(False))
    final, (states, modes, actions) = jax.lax.scan(
        lambda c, _: _closed_loop_step(env, machine, params, caps, c), carry0, None, length=max_steps)
    states = jnp.concatenate([init_state[None], states], axis=0)
    return Trajectory(states, modes, actions, final.steps, _outcome(env, params, final))


def verdict(env: Env, trajectory: Trajectory, max_steps: int) -> str:
    """One word or phrase for a recorded rollout: ``success``, ``failure``, or, for a rollout
    that ``max_steps`` cut off before the environment's step cap while still safe (a long
    infinite episode shown in part), ``safe for the N s shown``."""
    out = trajectory.outcome
    if bool(out.success):
        return "success"
    cut = int(trajectory.length) >= max_steps and max_steps < env.caps.max_steps
    if cut and bool(out.finite) and float(out.safety) <= SUCCESS_SAFETY_MAX:
        return f"safe for the {max_steps * env.dt:g} s shown"
    return "failure"
