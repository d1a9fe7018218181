"""The teacher: loop-free policies optimized by gradient through the simulator (thesis §5.5.2).

For every sampled training initial state x_k the teacher solves eq. 5.9,

    τ_k = argmax_τ  −λ·L(τ) + log p(τ | π, x_k),

with ``log p`` approximated as in §5.5.2 by a mixture around ρ reference traces sampled
from the probabilistic student (:mod:`nsrl.learn.references`):

    p(τ | π, x) ≈ Σ_ℓ p^ℓ·exp(−d(τ, τ^ℓ)) / Σ_ℓ p^ℓ,

where d is an L2 distance between loop-free policy parameters. All teachers and all their
restarts are optimized at once (``vmap``) with Adam; each restart starts from the best of
several random plans by exact cost (screening, reference §2.9), from the student's
reference traces, or from the previous iteration's teacher.

Each state's plan is then chosen among its optimized restarts by the same objective with
L measured at the base step, the step the student will run at (a plan that is safe at its
own coarse steps can collide at the base step, reference §2.9), each restart also tried
with its "wiggles" removed: segments of a few base steps that alternate direction in place.
No switching condition can reproduce a wiggle, and students fitted to wiggling teachers
chatter; a wiggle left in a plan costs a small penalty in the selection.

``TeacherConfig.method = "cem"`` replaces the gradient steps by a derivative-free
cross-entropy search over the same plan parameters and objective (each restart's Gaussian
is refitted to its best samples). It is for simulators whose gradient is too slow to
compile or run, such as the MuJoCo swimmer; everything else (screening, warm starts, the
selection) is the same.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from nsrl.envs.base import Env, Params
from nsrl.errors import UserInputError
from nsrl.learn.loopfree import Plan, base_step_cost, plan_actions, plan_cost, plan_step_sizes, segment_steps


TEACHER_METHODS = ("adam", "cem")


@dataclass(frozen=True)
class TeacherConfig:
    """Settings of the teacher's trace optimization."""

    restarts: int = 24  #: optimized plans per initial state (warm starts included)
    screen: int = 16  #: random plans screened per random restart
    iterations: int = 120  #: Adam steps
    learning_rate: float = 0.1
    lam: float = 100.0  #: λ of thesis eq. 5.4/5.9 (§6.3 uses 100)
    #: pick each state's plan among its optimized restarts by the objective with L measured
    #: at the base step (what the student will execute) rather than at the plan's own steps;
    #: finite systems only (see :func:`optimize_teachers`)
    select_at_base_step: bool = True
    #: with ``select_at_base_step``: segments shorter than this many base steps are "wiggles"
    #: no guard can reproduce; each restart is also tried with them removed, and each wiggle
    #: left in a plan costs ``wiggle_cost`` (in units of L) in the selection
    min_segment_steps: int = 5
    wiggle_cost: float = 0.01
    #: "adam": gradient steps through the simulator; "cem": derivative-free cross-entropy
    #: search (``iterations`` generations of ``cem_population`` samples per restart)
    method: str = "adam"
    cem_population: int = 8
    cem_elites: int = 3
    cem_sigma: float = 1.0  #: initial standard deviation of the raw actions and step logits

    def __post_init__(self) -> None:
        if self.method not in TEACHER_METHODS:
            raise UserInputError(f"unknown teacher method {self.method!r}; known: {', '.join(TEACHER_METHODS)}")
        if self.method == "cem" and not 1 <= self.cem_elites <= self.cem_population:
            raise UserInputError(f"CEM needs 1 ≤ elites ≤ population, got {self.cem_elites} of {self.cem_population}")


class References(NamedTuple):
    """ρ reference traces per teacher from the probabilistic student (thesis §5.5.2)."""

    actions: jax.Array  # (K, ρ, S, A)
    durations: jax.Array  # (K, ρ, S) seconds
    log_weight: jax.Array  # (K, ρ) log p^ℓ normalised over ℓ; -inf for unused slots

    @property
    def count(self) -> int:
        return self.actions.shape[1]


def empty_references(k: int, rho: int, segments: int, actions: int) -> References:
    """References for the first iteration, where there is no student yet (weight 0)."""
    return References(jnp.zeros((k, rho, segments, actions)), jnp.zeros((k, rho, segments)),
                      jnp.full((k, rho), -jnp.inf))


def trace_distance(actions: jax.Array, durations: jax.Array, ref_actions: jax.Array,
                   ref_durations: jax.Array, max_segment_time: float) -> jax.Array:
    """d(τ, τ^ℓ): L2 distance of actions per action parameter plus of normalised durations."""
    n_params = actions.size
    da = jnp.sqrt(jnp.sum((actions - ref_actions) ** 2) + 1e-12) / n_params
    dt = jnp.sqrt(jnp.sum(((durations - ref_durations) / max_segment_time) ** 2) + 1e-12)
    return da + dt


def log_student_likelihood(actions: jax.Array, durations: jax.Array, refs_actions: jax.Array,
                           refs_durations: jax.Array, refs_log_weight: jax.Array,
                           max_segment_time: float) -> jax.Array:
    """log of the §5.5.2 mixture approximation of p(τ | π, x); 0 when there are no references."""
    d = jax.vmap(trace_distance, in_axes=(None, None, 0, 0, None))(
        actions, durations, refs_actions, refs_durations, max_segment_time)
    has_refs = jnp.any(jnp.isfinite(refs_log_weight))
    mixture = jax.nn.logsumexp(jnp.where(jnp.isfinite(refs_log_weight), refs_log_weight - d, -jnp.inf))
    return jnp.where(has_refs, mixture, 0.0)


class TeacherResult(NamedTuple):
    plans: Plan  # (K, ...) best plan per initial state
    objective: jax.Array  # (K,) λ·L − log p of the chosen plan
    task_loss: jax.Array  # (K,) L at the teacher's own step sizes


def _objective(env: Env, plan: Plan, params: Params, init: jax.Array, refs: References,
               steps_per_segment: int, time_weight: float, objective_weight: float,
               lam: float) -> tuple[jax.Array, jax.Array]:
    """Thesis eq. 5.9 for one teacher (to minimise): λ·L(τ) − log p(τ | π, x); also returns L."""
    cost = plan_cost(env, plan, params, init, steps_per_segment)
    loss = cost.task_loss(time_weight, objective_weight)
    max_seg = steps_per_segment * env.max_dt
    durations = steps_per_segment * plan_step_sizes(plan, env.max_dt)
    logp = log_student_likelihood(plan_actions(plan), durations, refs.actions, refs.durations,
                                  refs.log_weight, max_seg)
    return lam * loss - logp, loss


def random_plans(key: jax.Array, shape: tuple[int, ...], segments: int, actions: int) -> Plan:
    """Random loop-free policies: actions spread over [−5, 5], step sizes around Δ_max/2."""
    ku, kz = jax.random.split(key)
    return Plan(1.5 * jax.random.normal(ku, shape + (segments, actions)),
                jax.random.normal(kz, shape + (segments,)))


@partial(jax.jit, static_argnames=("env", "config", "steps_per_segment", "time_weight", "objective_weight"))
def optimize_teachers(env: Env, params: Params, inits: jax.Array, warm: Plan, warm_valid: jax.Array,
                      refs: References, key: jax.Array, config: TeacherConfig, steps_per_segment: int,
                      time_weight: float, objective_weight: float = 1.0) -> TeacherResult:
    """Solve eq. 5.9 for K initial states at once.

    ``warm`` holds W candidate starting plans per state (student references, the previous
    teacher), used where ``warm_valid``; the other ``restarts − W`` starts are screened
    random plans. ``objective_weight`` scales the environment's per-step objective in L.
    """
    k = inits.shape[0]
    segments, n_actions = warm.u.shape[-2], warm.u.shape[-1]
    n_warm = warm.u.shape[1]
    n_random = config.restarts - n_warm
    cost_fn = partial(_objective, env, steps_per_segment=steps_per_segment,
                      time_weight=time_weight, objective_weight=objective_weight, lam=config.lam)

    # Screening: the best of `screen` random plans per random restart, by exact objective.
    key_screen, key_fill = jax.random.split(key)
    candidates = random_plans(key_screen, (k, n_random, config.screen), segments, n_actions)

    def screen_one(plans_s, p, x, r):
        objs = jax.vmap(lambda pl: cost_fn(pl, p, x, r)[0])(plans_s)
        best = jnp.argmin(jnp.where(jnp.isfinite(objs), objs, jnp.inf))
        return jax.tree_util.tree_map(lambda a: a[best], plans_s)

    screened = jax.vmap(  # over K
        lambda plans_k, p, x, r: jax.vmap(lambda ps: screen_one(ps, p, x, r))(plans_k)
    )(candidates, params, inits, refs)
    fill = random_plans(key_fill, (k, n_warm), segments, n_actions)
    warm = jax.tree_util.tree_map(
        lambda w, f: jnp.where(warm_valid.reshape(warm_valid.shape + (1,) * (w.ndim - 2)), w, f), warm, fill)
    starts = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b], axis=1), warm, screened)

    optimize_one = (_cem_search(cost_fn, config, inits.dtype) if config.method == "cem"
                    else _gradient_search(cost_fn, config, inits.dtype))
    # fold_in leaves the screening and fill draws (and so the gradient path) unchanged
    search_keys = jax.random.split(jax.random.fold_in(key, 7), k * config.restarts).reshape(
        k, config.restarts, -1)
    plans, objs = jax.vmap(  # over K
        lambda starts_k, p, x, r, keys_k: jax.vmap(lambda s, kk: optimize_one(s, p, x, r, kk))(starts_k, keys_k)
    )(starts, params, inits, refs, search_keys)
    # Infinite systems (cartpole, swimmer) keep the choice at the plans' own steps: on cartpole
    # the base-step choice left every teacher failing (train success 0.22 instead of 1.00).
    if config.select_at_base_step and not env.infinite:
        horizon = int(round(segments * steps_per_segment * env.max_dt / env.dt))

        def base_objective(plan, p, x, r):
            loss = base_step_cost(env, plan, p, x, steps_per_segment, horizon).task_loss(
                time_weight, objective_weight)
            logp = log_student_likelihood(
                plan_actions(plan), steps_per_segment * plan_step_sizes(plan, env.max_dt), r.actions,
                r.durations, r.log_weight, steps_per_segment * env.max_dt)
            return config.lam * loss - logp

        def wiggles(plan):
            steps = segment_steps(plan, env, steps_per_segment)
            return (steps > 0) & (steps < config.min_segment_steps)

        def without_wiggles(plan):
            return Plan(plan.u, jnp.where(wiggles(plan), -30.0, plan.z))

        def selection_objective(plan, p, x, r):
            return base_objective(plan, p, x, r) + config.lam * config.wiggle_cost * jnp.sum(wiggles(plan))

        cleaned = jax.vmap(jax.vmap(without_wiggles))(plans)
        plans = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b], axis=1), plans, cleaned)
        base_objs = jax.vmap(lambda pl_k, p, x, r: jax.vmap(lambda pl: selection_objective(pl, p, x, r))(pl_k))(
            plans, params, inits, refs)
        objs = jnp.where(jnp.isfinite(base_objs), base_objs, jnp.inf)
    best = jnp.argmin(objs, axis=1)
    chosen = jax.tree_util.tree_map(lambda a: a[jnp.arange(k), best], plans)
    _, losses = jax.vmap(cost_fn)(chosen, params, inits, refs)
    return TeacherResult(chosen, objs[jnp.arange(k), best], losses)


def _gradient_search(cost_fn, config: TeacherConfig, dtype):
    """``optimize_one(plan0, params, init, refs, key) → (plan, objective)``: Adam on eq. 5.9,
    keeping the best iterate."""
    optimizer = optax.adam(config.learning_rate)
    grad_fn = jax.value_and_grad(cost_fn, has_aux=True)

    def optimize_one(plan0, p, x, r, key):
        del key  # deterministic

        def body(carry, _):
            plan, state, best_plan, best_obj = carry
            (obj, _), g = grad_fn(plan, p, x, r)
            g = jax.tree_util.tree_map(lambda a: jnp.where(jnp.isfinite(a), a, 0.0), g)
            improved = jnp.isfinite(obj) & (obj < best_obj)
            best_plan = jax.tree_util.tree_map(lambda b, c: jnp.where(improved, c, b), best_plan, plan)
            best_obj = jnp.where(improved, obj, best_obj)
            updates, state = optimizer.update(g, state, plan)
            return (optax.apply_updates(plan, updates), state, best_plan, best_obj), None

        carry0 = (plan0, optimizer.init(plan0), plan0, jnp.asarray(jnp.inf, dtype))
        (plan, _, best_plan, best_obj), _ = jax.lax.scan(body, carry0, None, length=config.iterations)
        (final_obj, _), _ = grad_fn(plan, p, x, r)
        better = jnp.isfinite(final_obj) & (final_obj < best_obj)
        chosen = jax.tree_util.tree_map(lambda b, c: jnp.where(better, c, b), best_plan, plan)
        return chosen, jnp.where(better, final_obj, best_obj)

    return optimize_one


def _cem_search(cost_fn, config: TeacherConfig, dtype):
    """``optimize_one(plan0, params, init, refs, key) → (plan, objective)``: the cross-entropy
    method on eq. 5.9 (forward rollouts only). A diagonal Gaussian starts at the plan with
    standard deviation ``cem_sigma``; each generation samples ``cem_population`` plans (the
    mean among them) and refits mean and deviation to the ``cem_elites`` best. The best plan
    seen is returned."""
    pop, elites = config.cem_population, config.cem_elites

    def optimize_one(plan0, p, x, r, key0):
        objective = jax.vmap(lambda pl: cost_fn(pl, p, x, r)[0])

        def body(carry, key):
            mean, std, best_plan, best_obj = carry
            ku, kz = jax.random.split(key)
            noise = Plan(jax.random.normal(ku, (pop,) + mean.u.shape, mean.u.dtype),
                         jax.random.normal(kz, (pop,) + mean.z.shape, mean.z.dtype))
            samples = jax.tree_util.tree_map(lambda m, s, n: m + s * n.at[0].set(0.0), mean, std, noise)
            objs = objective(samples)
            objs = jnp.where(jnp.isfinite(objs), objs, jnp.inf)
            order = jnp.argsort(objs)
            top = jax.tree_util.tree_map(lambda a: a[order[:elites]], samples)
            improved = objs[order[0]] < best_obj
            best_plan = jax.tree_util.tree_map(lambda b, a: jnp.where(improved, a[order[0]], b), best_plan, samples)
            best_obj = jnp.where(improved, objs[order[0]], best_obj)
            mean = jax.tree_util.tree_map(lambda a: jnp.mean(a, axis=0), top)
            std = jax.tree_util.tree_map(lambda a, s: jnp.maximum(jnp.std(a, axis=0), 0.05 * s), top, std)
            return (mean, std, best_plan, best_obj), None

        std0 = jax.tree_util.tree_map(lambda a: jnp.full_like(a, config.cem_sigma), plan0)
        carry0 = (plan0, std0, plan0, jnp.asarray(jnp.inf, dtype))
        (_, _, best_plan, best_obj), _ = jax.lax.scan(body, carry0, jax.random.split(key0, config.iterations))
        return best_plan, best_obj

    return optimize_one
