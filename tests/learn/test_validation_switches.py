"""What learning validates on: the switch budget (``AdaptiveConfig.validation_switches``) and
the learning episodes' parameters (``AdaptiveConfig.learn_params``)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from nsrl.envs import make
from nsrl.errors import UserInputError
from nsrl.learn.adaptive import AdaptiveConfig, _Run
from nsrl.programs.statemachine import START, And, Mode, StateMachine, Threshold, Transition

AUTHORS = Path(__file__).resolve().parents[2] / "examples" / "policies" / "cartpole_authors.json"
FEATURES = ("x", "v", "10theta", "5omega")


def _chattering_cartpole() -> StateMachine:
    """A machine learned with guards on v, θ, ω only (seed 0, session 16): both switching
    conditions hold for 0.027 ≤ θ ≤ 0.144 rad at moderate ω, so on the training split it
    switches about every step (413 mode entries in 5 s) and balances by blending its modes."""
    theta, omega = FEATURES.index("10theta"), FEATURES.index("5omega")
    return StateMachine(
        env="cartpole", feature_names=FEATURES, action_names=("force",),
        modes=(Mode("m0", (-3.29,)), Mode("m1", (3.78,))),
        transitions=(
            Transition(START, "m0", Threshold(theta, "<=", 0.0)),
            Transition(START, "m1", Threshold(theta, ">=", 0.0)),
            Transition("m0", "m1", And((Threshold(theta, ">=", 0.27), Threshold(omega, ">=", -1.46)))),
            Transition("m1", "m0", And((Threshold(theta, "<=", 1.44), Threshold(omega, "<=", 3.57)))),
        ))


def test_the_budget_rejects_a_chattering_student_and_keeps_one_that_switches_seldom():
    env = make("cartpole")
    chatter, authors = _chattering_cartpole(), StateMachine.load(AUTHORS)
    unbudgeted = _Run(env, AdaptiveConfig(validation_rollouts=20).resolved(env), seed=0)
    budgeted = _Run(env, AdaptiveConfig(validation_rollouts=20, validation_switches=40).resolved(env), seed=0)
    assert budgeted.validation_caps().max_switches == 40
    assert unbudgeted.validation_caps() == env.caps
    # Under the test caps (10000 switches) chattering balances the short pole for 5 s ...
    assert unbudgeted._validation_cost(chatter) < 0.1
    # ... with 40 switches it stops long before 5 s (the goal error is the time left).
    assert budgeted._validation_cost(chatter) > 2.0
    # The authors' machine switches about twice a second and passes either way.
    assert budgeted._validation_cost(authors) < 0.1
    assert unbudgeted._validation_cost(authors) < 0.1
    # Pruning trials of an infinite system run under the same budget.
    assert budgeted.trial_caps().max_switches == 40


def test_cartpole_validates_at_the_test_caps_switch_rate():
    env = make("cartpole")
    cfg = AdaptiveConfig.for_env(env).resolved(env)
    # 10000 switches in 300 s, over a 5 s training episode
    train_seconds = env.splits["train"]["duration"][0]
    test_seconds = env.splits["test"]["duration"][0]
    assert cfg.validation_switches == int(env.caps.max_switches * train_seconds / test_seconds) == 166
    run = _Run(env, replace(cfg, validation_rollouts=10), seed=0)
    assert run.validation_caps().max_switches == 166
    assert AdaptiveConfig.for_env(make("car")).validation_switches is None


def test_a_budget_below_one_switch_is_refused():
    env = make("cartpole")
    with pytest.raises(UserInputError, match="validation switches must be positive"):
        AdaptiveConfig(validation_switches=0).resolved(env)


def test_learning_episodes_take_the_learn_params_and_evaluation_keeps_the_split():
    env = make("cartpole")
    cfg = AdaptiveConfig.for_env(env).resolved(env)
    assert cfg.learn_params == (("angle_limit", 0.13),)
    run = _Run(env, replace(cfg, validation_rollouts=10), seed=0)
    np.testing.assert_allclose(np.asarray(run.val_params["angle_limit"]), 0.13)
    assert env.splits["train"]["angle_limit"] == env.splits["test"]["angle_limit"] == (0.21, 0.21)
    # The authors' machine swings to 0.106 rad at most, so it passes within the margin too.
    authors = StateMachine.load(AUTHORS)
    assert run._validation_cost(authors) < 0.1
    plain = _Run(env, replace(cfg, validation_rollouts=10, learn_params=()), seed=0)
    np.testing.assert_allclose(np.asarray(plain.val_params["angle_limit"]), 0.21)


def test_an_unknown_learning_parameter_is_refused():
    env = make("cartpole")
    with pytest.raises(UserInputError, match="unknown parameter 'angle'"):
        AdaptiveConfig(learn_params=(("angle", 0.1),)).resolved(env)
