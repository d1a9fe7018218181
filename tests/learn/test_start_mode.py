"""One start mode for every episode after learning (nsrl.learn.start_mode)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsrl.envs import make
from nsrl.evaluation import evaluate, sample_episodes
from nsrl.learn.start_mode import first_modes, keep_majority_start
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import START, Mode, StateMachine, Threshold, Transition
from nsrl.rollout import evaluate_batch


@pytest.fixture(scope="module")
def car():
    return make("car")


def _split_start_machine(env) -> StateMachine:
    """``nsrl train car --seed 7``'s machine as learned at d14ced1: it starts in m1, forward
    and steering right with no gap guard, when the initial heading is above 1.594 rad."""
    f = env.feature_index
    return StateMachine(
        modes=(Mode("m0", (0.656, 3.893)), Mode("m1", (2.860, -3.113)), Mode("m2", (-1.940, -3.439))),
        transitions=(
            Transition(START, "m0", Threshold(f("5theta"), "<=", 7.969)),
            Transition(START, "m1", Threshold(f("5theta"), ">=", 7.969)),
            Transition(START, "m2", Threshold(f("y"), "<=", 5.11)),
            Transition("m0", "m1", Threshold(f("5theta"), ">=", 10.701)),
            Transition("m0", "m2", Threshold(f("d1"), "<=", 0.292)),
            Transition("m1", "m2", Threshold(f("5theta"), "<=", 7.618)),
            Transition("m2", "m0", Threshold(f("y"), "<=", 5.570)),
        ),
        feature_names=env.feature_names, action_names=env.action_names, env=env.name)


def _success(env, machine, params, inits) -> float:
    return float(np.asarray(evaluate_batch(env, compile_machine(machine), params, inits, env.caps).success).mean())


def test_the_start_keeps_only_its_edge_to_the_common_first_mode(car):
    learned = _split_start_machine(car)
    params, inits = sample_episodes(car, jax.random.PRNGKey(4), "train", 100)
    assert set(first_modes(car, learned, params, inits, car.caps)) == {"m0", "m1"}
    machine, choice = keep_majority_start(car, learned, params, inits, car.caps)
    assert choice is not None and choice.mode == "m0" and 0.6 < choice.share < 0.95
    assert choice.dropped == ("start → m1 if 5theta ≥ 7.97", "start → m2 if y ≤ 5.11")
    assert [t for t in machine.transitions if t.source == START] == [learned.transitions[0]]
    assert machine.transitions[1:] == learned.transitions[3:]
    assert set(first_modes(car, machine, params, inits, car.caps)) == {"m0"}  # its only edge always fires
    assert _success(car, machine, params, inits) >= _success(car, learned, params, inits) == 1.0
    # At test, the dropped branch was the one that failed.
    assert evaluate(car, learned, "test", 300, seed=1).success < 0.93
    assert evaluate(car, machine, "test", 300, seed=1).success >= 0.99


def test_a_start_split_that_success_needs_is_kept(car):
    """On test spots where two thirds of the episodes start with the heading above 1.594 rad,
    the common first mode is m1, and starting every episode there loses success (0.515
    against 0.560): nothing is dropped."""
    learned = _split_start_machine(car)
    params, inits = sample_episodes(car, jax.random.PRNGKey(5), "test", 200)
    heading = jnp.where(jnp.arange(200) % 3 == 0, jnp.pi / 2, jnp.pi / 2 + 0.035)
    inits = inits.at[:, 2].set(heading)
    assert first_modes(car, learned, params, inits, car.caps).count("m1") == 133
    assert keep_majority_start(car, learned, params, inits, car.caps) == (learned, None)


def test_a_start_with_one_target_is_left_alone(car):
    learned = _split_start_machine(car)
    one = StateMachine(modes=learned.modes, transitions=learned.transitions[:1] + learned.transitions[3:],
                       feature_names=learned.feature_names, action_names=learned.action_names, env="car")
    params, inits = sample_episodes(car, jax.random.PRNGKey(4), "train", 20)
    assert keep_majority_start(car, one, params, inits, car.caps) == (one, None)


def test_the_car_learns_with_one_start_mode_and_the_others_do_not():
    from nsrl.learn.adaptive import AdaptiveConfig

    assert AdaptiveConfig.for_env(make("car")).single_start
    assert not any(AdaptiveConfig.for_env(make(name)).single_start
                   for name in ("quad", "quad_po", "pendulum", "cartpole", "acrobot", "mountain_car", "swimmer"))
