"""The teacher's plan selection at the base step (nsrl.learn.teacher, nsrl.learn.loopfree)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs import make
from nsrl.evaluation import sample_episodes
from nsrl.learn.loopfree import base_step_cost, replay_plan, segment_steps
from nsrl.learn.teacher import TeacherConfig, empty_references, optimize_teachers, random_plans

STEPS = 40  # the car's steps per segment


def test_base_step_cost_is_what_replay_executes():
    env = make("car")
    params, inits = sample_episodes(env, jax.random.PRNGKey(0), "train", 3)
    plans = random_plans(jax.random.PRNGKey(1), (3,), 8, env.action_dim)
    horizon = int(round(8 * STEPS * env.max_dt / env.dt))
    for k in range(3):
        plan = jax.tree_util.tree_map(lambda a: a[k], plans)
        p = jax.tree_util.tree_map(lambda a: a[k], params)
        cost = base_step_cost(env, plan, p, inits[k], STEPS, horizon)
        replay, _ = replay_plan(env, plan, p, inits[k], STEPS, horizon, 4)
        np.testing.assert_allclose([cost.safety, cost.goal, cost.time], [replay.safety, replay.goal, replay.time],
                                   rtol=1e-5, atol=1e-6)


def _selection_objective(env, plans, params, inits, config):
    """λ·L at the base step plus the wiggle penalty (no references: log p = 0)."""
    horizon = int(round(8 * STEPS * env.max_dt / env.dt))
    out = []
    for k in range(inits.shape[0]):
        plan = jax.tree_util.tree_map(lambda a: a[k], plans)
        p = jax.tree_util.tree_map(lambda a: a[k], params)
        loss = base_step_cost(env, plan, p, inits[k], STEPS, horizon).task_loss(env.learn_defaults.time_weight)
        steps = np.asarray(segment_steps(plan, env, STEPS))
        wiggles = int(((steps > 0) & (steps < config.min_segment_steps)).sum())
        out.append(config.lam * (float(loss) + config.wiggle_cost * wiggles))
    return np.array(out)


def test_selection_at_base_step_never_picks_a_worse_plan():
    env = make("car")
    k = 2
    params, inits = sample_episodes(env, jax.random.PRNGKey(3), "train", k)
    refs = empty_references(k, 1, 8, env.action_dim)
    warm = random_plans(jax.random.PRNGKey(4), (k, 1), 8, env.action_dim)
    valid = jnp.zeros((k, 1), bool)
    small = dict(restarts=4, screen=2, iterations=15)
    on = TeacherConfig(**small, select_at_base_step=True)
    off = TeacherConfig(**small, select_at_base_step=False)
    key = jax.random.PRNGKey(5)
    tw = env.learn_defaults.time_weight
    chosen_on = optimize_teachers(env, params, inits, warm, valid, refs, key, on, STEPS, tw).plans
    chosen_off = optimize_teachers(env, params, inits, warm, valid, refs, key, off, STEPS, tw).plans
    # The plan chosen at the plans' own steps is one of the candidates of the base-step selection.
    obj_on = _selection_objective(env, chosen_on, params, inits, on)
    obj_off = _selection_objective(env, chosen_off, params, inits, on)
    assert np.all(obj_on <= obj_off + 1e-3 * np.abs(obj_off) + 1e-4)


def _plan_objective(env, plans, params, inits, lam):
    """λ·L at the plans' own steps (no references: log p = 0)."""
    from nsrl.learn.loopfree import plan_cost

    costs = jax.vmap(lambda pl, p, x: plan_cost(env, pl, p, x, 20).task_loss(0.0))(plans, params, inits)
    return lam * np.asarray(costs)


def test_cem_teacher_improves_on_its_start_and_is_deterministic():
    env = make("pendulum")
    k, segments = 2, 6
    params, inits = sample_episodes(env, jax.random.PRNGKey(0), "train", k)
    refs = empty_references(k, 1, segments, env.action_dim)
    warm = random_plans(jax.random.PRNGKey(1), (k, 1), segments, env.action_dim)
    cfg = TeacherConfig(method="cem", restarts=1, iterations=6, cem_population=6, cem_elites=2,
                        select_at_base_step=False)
    key = jax.random.PRNGKey(2)
    first = optimize_teachers(env, params, inits, warm, jnp.ones((k, 1), bool), refs, key, cfg, 20, 0.0)
    again = optimize_teachers(env, params, inits, warm, jnp.ones((k, 1), bool), refs, key, cfg, 20, 0.0)
    np.testing.assert_array_equal(np.asarray(first.plans.u), np.asarray(again.plans.u))
    start = _plan_objective(env, jax.tree_util.tree_map(lambda a: a[:, 0], warm), params, inits, cfg.lam)
    found = _plan_objective(env, first.plans, params, inits, cfg.lam)
    np.testing.assert_allclose(found, np.asarray(first.objective), rtol=1e-5)
    assert np.all(found <= start + 1e-6) and np.any(found < 0.9 * start)


def test_teacher_method_is_checked_and_taken_from_the_benchmark():
    import dataclasses

    import pytest

    from nsrl.errors import UserInputError
    from nsrl.learn.adaptive import AdaptiveConfig

    with pytest.raises(UserInputError, match="unknown teacher method"):
        TeacherConfig(method="newton")
    with pytest.raises(UserInputError, match="elites"):
        TeacherConfig(method="cem", cem_population=2, cem_elites=3)
    swimmer = AdaptiveConfig.for_env(make("swimmer"))
    assert swimmer.num_teachers == 4 and swimmer.teacher.restarts == 6
    assert swimmer.resolved(make("swimmer")).teacher.method == "cem"
    car = AdaptiveConfig.for_env(make("car"))
    assert car == dataclasses.replace(AdaptiveConfig(), single_start=True)  # the car's one start mode
    assert car.resolved(make("car")).teacher.method == "adam"
    with pytest.raises(ValueError, match="unknown budget setting"):
        AdaptiveConfig.for_env(type("Odd", (), {"name": "odd", "learn_defaults": type(
            "D", (), {"budget": (("teacher.speed", 1),)})()})())
