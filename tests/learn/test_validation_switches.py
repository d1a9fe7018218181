"""What learning validates on: the switch budget (``AdaptiveConfig.validation_switches``) and
the learning episodes' parameters (``AdaptiveConfig.learn_params``)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import jax
import numpy as np
import pytest

from nsrl.envs import make
from nsrl.errors import UserInputError
from nsrl.learn.adaptive import AdaptiveConfig, _Run
from nsrl.learn.refine import RefineConfig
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


def test_the_quads_post_processing_budget_and_features():
    """24 switches, the test cap's rate (50 in (80 + 3)/2 s) over a 40-segment training
    tunnel (20 s), for the guard search and refinement; validation keeps the test caps."""
    from nsrl.envs.quad import SEGMENT_LENGTH, START_VX, SURVIVAL_SPEED, X_OFFSET

    env = make("quad")
    cfg = AdaptiveConfig.for_env(env).resolved(env)
    train_seconds = env.splits["train"]["segments"][0] * SEGMENT_LENGTH / START_VX
    test_seconds = (env.splits["test"]["segments"][0] * SEGMENT_LENGTH + X_OFFSET) / SURVIVAL_SPEED
    assert cfg.refine.max_switches == int(env.caps.max_switches * train_seconds / test_seconds) == 24
    run = _Run(env, replace(cfg, validation_rollouts=4), seed=0)
    assert cfg.validation_switches is None and run.validation_caps().max_switches == 50
    assert run.refinement_caps().max_switches == 24
    assert run.guard_search_features() == (1, 2, 3, 4)  # the sensors; 0.2x is index 0
    assert _Run(make("cartpole"), AdaptiveConfig.for_env(make("cartpole")).resolved(make("cartpole")),
                seed=0).guard_search_features() == (2, 3)  # the cartpole's guard features
    # with both set, the smaller budget holds for the post-processing
    both = _Run(env, replace(cfg, validation_rollouts=4, validation_switches=10), seed=0)
    assert both.validation_caps().max_switches == 10 and both.refinement_caps().max_switches == 10
    assert AdaptiveConfig.for_env(make("acrobot")).refine.max_switches is None
    with pytest.raises(ValueError, match="refinement switches must be positive"):
        RefineConfig(max_switches=0)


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


def test_post_processing_episodes_take_the_refine_params_over_the_learn_params():
    """refine.learn_params reach only the guard search's, refinement's and selection's
    episodes: the quad's training tunnels under the test's infinite protocol, say."""
    env = make("quad")
    cfg = AdaptiveConfig.for_env(env).resolved(env)
    assert cfg.refine.learn_params == (("infinite", 1.0), ("segments", (30.0, 40.0)))  # the quad's default
    assert AdaptiveConfig.for_env(make("acrobot")).refine.learn_params == ()
    run = _Run(env, replace(cfg, validation_rollouts=4), seed=0)
    assert run.refine_split["infinite"] == (1.0, 1.0) and run.refine_split["segments"] == (30.0, 40.0)
    assert run.learn_split["infinite"] == (0.0, 0.0) and run.learn_split["segments"] == (40.0, 40.0)
    # the post-processing's tunnels end at whole segments all over 30..40, the loop's at 40
    counts = jax.vmap(lambda k: env.sample_params(k, run.refine_split)["segments"])(
        jax.random.split(jax.random.PRNGKey(0), 200))
    counts = np.asarray(counts)
    assert set(np.unique(counts)) <= set(range(30, 41)) and len(np.unique(counts)) == 11
    np.testing.assert_array_equal(np.asarray(run.val_params["segments"]), 40.0)
    np.testing.assert_array_equal(np.asarray(run.val_params["infinite"]), 0.0)  # the loop keeps its protocol
    # both layers: refine.learn_params win where they name the same parameter
    cartpole = make("cartpole")
    ccfg = AdaptiveConfig.for_env(cartpole).resolved(cartpole)
    both = _Run(cartpole, replace(ccfg, validation_rollouts=4,
                                  refine=replace(ccfg.refine, learn_params=(("angle_limit", 0.15),))), seed=0)
    assert both.learn_split["angle_limit"] == (0.13, 0.13) and both.refine_split["angle_limit"] == (0.15, 0.15)
    with pytest.raises(UserInputError, match="unknown parameter 'angle'"):
        AdaptiveConfig(refine=RefineConfig(learn_params=(("angle", 0.1),))).resolved(cartpole)


def test_the_swimmer_validates_toward_20_units_and_reports_its_training_split_at_8():
    """The swimmer's learn_params move only the learning episodes' goal (session 30): its
    validation episodes ask for x ≥ 20, the training split that eval reports for x ≥ 8."""
    env = make("swimmer")
    cfg = AdaptiveConfig.for_env(env).resolved(env)
    run = _Run(env, replace(cfg, validation_rollouts=4), seed=0)
    assert run.learn_split["distance"] == (20.0, 20.0) and run.learn_split["link_length"] == (1.0, 1.0)
    np.testing.assert_array_equal(np.asarray(run.val_params["distance"]), 20.0)
    assert env.resolve_split("train")["distance"] == (8.0, 8.0)
