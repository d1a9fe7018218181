"""Student refinement (:mod:`nsrl.learn.refine`): parameter layout, search and acceptance."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsrl.envs import make
from nsrl.evaluation import sample_episodes
from nsrl.learn.adaptive import DEFAULT_REFINE_GENERATIONS, AdaptiveConfig
from nsrl.learn.refine import RefineConfig, parameter_layout, _with_vector, refine_machine, with_parameters
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import (END, START, And, Linear, Mode, Or, StateMachine, Threshold,
                                        Transition)
from nsrl.rollout import evaluate_batch, task_losses


def _mixed_machine() -> StateMachine:
    """Three modes, two actions; guards with ≥, ≤, a linear atom, a 3-ary And and a nested Or."""
    modes = (Mode("a", (1.0, -2.0)), Mode("b", (0.5, 0.0)), Mode("c", (-3.0, 4.0)))
    transitions = (
        Transition(START, "a", Threshold(0, ">=", -1.0)),
        Transition("a", "b", And((Threshold(0, ">=", 0.3), Threshold(1, "<=", 2.0), Linear((1.0, -2.0), 0.5)))),
        Transition("b", "c", Or((Threshold(1, ">=", 1.5), And((Threshold(0, "<=", -0.7), Threshold(1, "<=", 0.2)))))),
        Transition("c", "a", Linear((3.0, 4.0), -1.0)),
        Transition("c", END, Threshold(0, ">=", 9.0)),
    )
    return StateMachine(modes, transitions, ("x", "y"), ("u", "v"))


def test_the_layout_lists_every_action_and_atom_and_round_trips():
    machine = _mixed_machine()
    layout = parameter_layout(machine)
    # 3 modes × 2 actions, then the atoms left to right: 1 + 3 + 3 + 1 + 1
    assert layout.is_action.sum() == 6 and len(layout.initial) == 6 + 9
    np.testing.assert_allclose(layout.initial[6:], [-1.0, 0.3, 2.0, 0.5, 1.5, -0.7, 0.2, -1.0, 9.0])
    assert with_parameters(machine, layout.initial) == machine


def test_moving_the_vector_in_arrays_matches_compiling_the_rebuilt_machine():
    """The executor arrays of a candidate (what the search scores) are those of the machine
    the search writes back, for thresholds of both directions, linear atoms and n-ary nodes."""
    machine = _mixed_machine()
    layout = parameter_layout(machine)
    vector = layout.initial + np.random.default_rng(0).normal(0.0, 0.7, layout.initial.shape)
    moved = _with_vector(compile_machine(machine), layout, jnp.asarray(vector, jnp.float32))
    rebuilt = compile_machine(with_parameters(machine, vector))
    np.testing.assert_allclose(np.asarray(moved.mode_bias), np.asarray(rebuilt.mode_bias), atol=1e-5)
    np.testing.assert_allclose(np.asarray(moved.atom_bias), np.asarray(rebuilt.atom_bias), atol=1e-5)
    np.testing.assert_array_equal(np.asarray(moved.atom_weights), np.asarray(rebuilt.atom_weights))


def test_task_losses_add_time_and_the_summed_objective():
    """On the quad (whose objective is the centring term) the closed-loop loss is safety +
    goal + time weight · time + objective weight · the objective summed over the steps taken."""
    env = make("quad")
    machine = compile_machine(StateMachine.load("examples/policies/quad_authors.json"))
    params, inits = sample_episodes(env, jax.random.PRNGKey(4), "train", 3)
    outcome, loss = task_losses(env, machine, params, inits, env.caps, 0.5)
    _, scaled = task_losses(env, machine, params, inits, env.caps, 0.5, 0.25)
    plain = evaluate_batch(env, machine, params, inits, env.caps)
    np.testing.assert_array_equal(np.asarray(outcome.steps), np.asarray(plain.steps))
    from nsrl.rollout import record_rollout
    for i in range(3):
        p = jax.tree_util.tree_map(lambda a: a[i], params)
        traj = record_rollout(env, machine, p, inits[i], env.caps, int(plain.steps[i]) + 5)
        n = int(traj.length)
        objective = sum(float(env.objective(traj.states[t + 1], p)) for t in range(n))
        expected = float(plain.safety[i] + plain.goal[i]) + 0.5 * n * env.dt + objective
        assert objective > 0
        assert float(loss[i]) == pytest.approx(expected, rel=1e-4)
        assert float(scaled[i]) == pytest.approx(expected - 0.75 * objective, rel=1e-4)


def _weak_pump() -> StateMachine:
    """Mountain car, bang-bang on the sign of v but with a third of the force."""
    modes = (Mode("right", (1.6,)), Mode("left", (-1.6,)))
    transitions = (
        Transition(START, "right", Threshold(1, ">=", 0.0)),
        Transition(START, "left", Threshold(1, "<=", 0.0)),
        Transition("right", "left", Threshold(1, "<=", 0.0)),
        Transition("left", "right", Threshold(1, ">=", 0.0)),
    )
    return StateMachine(modes, transitions, ("10x", "100v"), ("force",), "mountain_car")


def test_refinement_lowers_the_loss_of_a_weak_machine_and_is_kept():
    env = make("mountain_car")
    machine = _weak_pump()
    search = sample_episodes(env, jax.random.PRNGKey(0), "train", 16)
    accept = sample_episodes(env, jax.random.PRNGKey(1), "train", 16)
    cfg = RefineConfig(generations=4, population=8, elites=3, episodes=16, action_std=1.0)
    result = refine_machine(env, machine, cfg, jax.random.PRNGKey(2), 0.001, search, accept)
    assert result.accepted and result.loss_after < result.loss_before
    assert result.success_after >= result.success_before
    assert result.machine != machine
    # only continuous parameters moved: same modes, edges and guard shapes
    assert [m.name for m in result.machine.modes] == ["right", "left"]
    assert [(t.source, t.target, type(t.guard)) for t in result.machine.transitions] == \
        [(t.source, t.target, type(t.guard)) for t in machine.transitions]
    # the stronger pushes reach the goal sooner on the acceptance episodes
    _, before = task_losses(env, compile_machine(machine), *accept, env.caps, 0.001)
    _, after = task_losses(env, compile_machine(result.machine), *accept, env.caps, 0.001)
    assert float(after.mean()) < float(before.mean())
    assert all(abs(m.bias[0]) <= 5.0 for m in result.machine.modes)


def _cartpole_seed8_loop() -> StateMachine:
    """The student of ``nsrl train cartpole --seed 8``'s teaching loop (at commit 62ce22c),
    before post-processing: safe within 0.13 rad on the short pole, it swings to 0.12 rad."""
    modes = (Mode("m0", (3.2937,)), Mode("m1", (-3.5236,)))
    transitions = (
        Transition(START, "m0", Threshold(2, ">=", -0.1440)),
        Transition(START, "m1", Threshold(2, "<=", -0.1440)),
        Transition("m0", "m1", Or((Threshold(2, "<=", -0.1366), Threshold(3, "<=", -5.8646)))),
        Transition("m1", "m0", And((Threshold(2, ">=", -0.1919), Threshold(3, ">=", -1.9296)))),
    )
    return StateMachine(modes, transitions, ("x", "v", "10theta", "5omega"), ("force",))


def test_refinement_at_a_tighter_angle_limit_shrinks_the_cartpoles_swing():
    """Scored at 0.08 rad (the cartpole's ``refine.learn_params``), refinement finds a machine
    that keeps the short pole within 0.08 rad; at 0.13 every candidate scored the same."""
    env = make("cartpole")
    machine = _cartpole_seed8_loop()
    # the episodes the cartpole's post-processing draws from (the training split at angle_limit 0.08)
    tight = env.resolve_split("train", AdaptiveConfig.for_env(env).post_processing_params())
    assert tight["angle_limit"] == (0.08, 0.08)
    search = sample_episodes(env, jax.random.PRNGKey(0), tight, 32)
    accept = sample_episodes(env, jax.random.PRNGKey(1), tight, 64)
    cfg = RefineConfig(generations=6, population=16, elites=4, episodes=32, accept_episodes=64)
    result = refine_machine(env, machine, cfg, jax.random.PRNGKey(2), 0.01, search, accept)
    assert result.accepted and result.success_after > result.success_before
    fresh = sample_episodes(env, jax.random.PRNGKey(3), tight, 100)
    before = evaluate_batch(env, compile_machine(machine), *fresh, env.caps).success.mean()
    after = evaluate_batch(env, compile_machine(result.machine), *fresh, env.caps).success.mean()
    assert float(before) < 0.5 < float(after)
    # and it still balances on the training split's own limit
    train = sample_episodes(env, jax.random.PRNGKey(4), "train", 100)
    assert bool(evaluate_batch(env, compile_machine(result.machine), *train, env.caps).success.all())


def test_without_generations_nothing_is_accepted_and_the_machine_is_returned():
    env = make("mountain_car")
    machine = _weak_pump()
    episodes = sample_episodes(env, jax.random.PRNGKey(0), "train", 4)
    result = refine_machine(env, machine, RefineConfig(generations=0), jax.random.PRNGKey(0), 0.001,
                            episodes, episodes)
    assert not result.accepted and result.machine is machine
    assert result.loss_after == pytest.approx(result.loss_before)


def test_refinement_settings_are_validated():
    for bad in ({"generations": -1}, {"population": 1}, {"elites": 0}, {"elites": 32}, {"episodes": 0},
                {"accept_episodes": 0}):
        with pytest.raises(ValueError):
            RefineConfig(**bad)


def test_nsrl_train_refines_by_default_except_the_car_and_the_swimmer():
    assert AdaptiveConfig().refine.generations == 0  # the library's default: off
    assert AdaptiveConfig.for_env(make("acrobot")).refine.generations == DEFAULT_REFINE_GENERATIONS
    assert AdaptiveConfig.for_env(make("swimmer")).refine.generations == 0
    assert AdaptiveConfig.for_env(make("car")).refine.generations == 0
