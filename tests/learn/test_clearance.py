"""Clearance tightening of guards after learning (nsrl.learn.clearance)."""

from __future__ import annotations

from dataclasses import replace

import jax
import numpy as np
import pytest

from nsrl.evaluation import evaluate, sample_episodes
from nsrl.learn.clearance import tighten_clearance_guards
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import END, START, Mode, StateMachine, Threshold, Transition
from nsrl.rollout import evaluate_batch

from toy_rover import Rover


class BatteryRover(Rover):
    """The rover with its battery level declared a clearance (distance to an empty battery)."""

    clearance_features = ("e",)


def _cautious_machine(env: Rover) -> StateMachine:
    """Recharges at 60 % battery: safe everywhere, but each stroke uses only 0.35 of the battery,
    so the long test distances need more mode switches than the executor allows."""
    g, e = env.feature_index("g"), env.feature_index("e")
    return StateMachine(
        modes=(Mode("drive", (5.0,)), Mode("charge", (-5.0,))),
        transitions=(
            Transition(START, "drive", Threshold(e, ">=", 0.5)),
            Transition("drive", "charge", Threshold(e, "<=", 0.6)),
            Transition("charge", "drive", Threshold(e, ">=", 0.95)),
            Transition("drive", END, Threshold(g, "<=", 0.0)),
        ),
        feature_names=env.feature_names, action_names=env.action_names, env=env.name)


def _success(env, machine, params, inits, caps=None) -> float:
    outcome = evaluate_batch(env, compile_machine(machine), params, inits, caps or env.caps)
    return float(np.asarray(outcome.success).mean())


@pytest.fixture(scope="module")
def tightened():
    env = BatteryRover()
    params, inits = sample_episodes(env, jax.random.PRNGKey(3), "train", 30)
    learned = _cautious_machine(env)
    machine, changes = tighten_clearance_guards(env, learned, params, inits, env.caps, margin=0.1)
    return env, params, inits, learned, machine, changes


def test_only_the_clearance_guard_moves_to_closest_safe_plus_margin(tightened):
    env, params, inits, learned, machine, changes = tightened
    assert len(changes) == 1
    change = changes[0]
    assert (change.source, change.target, change.feature) == ("drive", "charge", "e")
    assert change.learned == pytest.approx(0.6)
    assert change.tightened == pytest.approx(change.closest_safe + 0.1)
    assert change.tightened < 0.5
    assert machine.guard("drive", "charge").threshold == pytest.approx(change.tightened)
    # The start guard, the ≥ guard and the guard on another feature are untouched, in order.
    for old, new in zip(learned.transitions, machine.transitions):
        assert (old.source, old.target) == (new.source, new.target)
        if (old.source, old.target) != ("drive", "charge"):
            assert old == new


def test_the_closest_safe_threshold_is_a_real_boundary(tightened):
    env, params, inits, learned, machine, changes = tightened
    required = _success(env, learned, params, inits)
    assert required == 1.0
    closest = changes[0].closest_safe
    assert 0.0 < closest < 0.3

    def at(value: float) -> StateMachine:
        return machine.replace_guard("drive", "charge", Threshold(env.feature_index("e"), "<=", value))

    assert _success(env, at(closest), params, inits) >= required
    assert _success(env, at(closest - 0.02), params, inits) < required
    assert _success(env, machine, params, inits) >= required


def test_tightening_lets_the_rover_reach_the_longer_test_distances(tightened):
    env, _, _, learned, machine, _ = tightened
    assert evaluate(env, learned, "test", 100, seed=1).success < 0.5
    assert evaluate(env, machine, "test", 100, seed=1).success >= 0.95


def test_a_guard_fitted_closer_than_the_margin_is_raised_to_keep_it():
    env = BatteryRover()
    params, inits = sample_episodes(env, jax.random.PRNGKey(3), "train", 30)
    e = env.feature_index("e")
    late = _cautious_machine(env).replace_guard("drive", "charge", Threshold(e, "<=", 0.06))
    assert _success(env, late, params, inits) == 1.0  # recharging at 6 % is still safe in training
    machine, changes = tighten_clearance_guards(env, late, params, inits, env.caps, margin=0.1)
    assert [(c.source, c.target) for c in changes] == [("drive", "charge")]
    change = changes[0]
    assert 0.0 < change.closest_safe <= 0.06 and change.tightened == pytest.approx(change.closest_safe + 0.1)
    assert change.tightened > 0.1
    assert machine.guard("drive", "charge").threshold == pytest.approx(change.tightened)
    assert _success(env, machine, params, inits) == 1.0
    # Where raising would lose validation success, the guard stays: with six mode entries
    # allowed, recharging at about half the battery cannot finish the training distances.
    six = replace(env.caps, max_switches=6)
    assert tighten_clearance_guards(env, late, params, inits, six, margin=0.5) == (late, [])


def test_no_clearance_features_no_change_and_a_negative_margin_is_refused():
    env = Rover()
    params, inits = sample_episodes(env, jax.random.PRNGKey(0), "train", 5)
    machine = _cautious_machine(env)
    assert tighten_clearance_guards(env, machine, params, inits, env.caps, margin=0.1) == (machine, [])
    with pytest.raises(ValueError, match="non-negative"):
        tighten_clearance_guards(BatteryRover(), machine, params, inits, env.caps, margin=-0.1)


def test_fit_tightens_after_the_loop_and_records_what_it_moved():
    from dataclasses import replace

    from nsrl.learn.adaptive import AdaptiveConfig, AdaptiveTeaching, tighten_clearances
    from nsrl.learn.teacher import TeacherConfig

    small = AdaptiveConfig(num_teachers=6, max_iterations=1, reference_samples=20, rho=5, validation_rollouts=20,
                           teacher=TeacherConfig(restarts=8, screen=4, iterations=60))
    env = BatteryRover()
    plain = AdaptiveTeaching(replace(small, clearance_margin=None)).fit(env, seed=0)
    assert plain.tightened == () and plain.seconds["tightening"] == 0.0
    # A margin of 0 moves every clearance guard that sits above its closest safe value.
    tight = AdaptiveTeaching(replace(small, clearance_margin=0.0)).fit(env, seed=0)
    expected, rewritten, changes = tighten_clearances(env, plain.machine, seed=0, margin=0.0, config=small)
    assert rewritten == [] and tight.rewritten == ()  # one clearance: nothing to rewrite to
    assert tight.machine == expected
    assert tight.tightened == tuple(changes) and len(changes) == 1  # m0 → m1 on the battery
    assert tight.seconds["tightening"] > 0.0
    for change in tight.tightened:
        assert tight.machine.guard(change.source, change.target).threshold == pytest.approx(change.tightened)
        assert plain.machine.guard(change.source, change.target).threshold == pytest.approx(change.learned)


# --- Rewriting receding guards (rewrite_receding_guards) ---------------------------------

def _receding_car_machine(env) -> StateMachine:
    """``nsrl train car --seed 15``'s machine as learned at caeb0c6: its reverse stroke m1 ends on
    ``d1 ≥ 1.39``, the room gained from the front car, and not on the back car's gap ``d2``."""
    f = env.feature_index
    return StateMachine(
        modes=(Mode("m0", (4.443, 4.915)), Mode("m1", (-2.970, -4.385)), Mode("m2", (4.698, -4.526))),
        transitions=(
            Transition(START, "m0", Threshold(f("x"), "<=", 1.136)),
            Transition("m0", "m1", Threshold(f("d1"), "<=", 0.329)),
            Transition("m0", "m2", Threshold(f("x"), "<=", -1.032)),
            Transition("m1", "m0", Threshold(f("d1"), ">=", 1.393)),
        ),
        feature_names=env.feature_names, action_names=env.action_names, env=env.name)


@pytest.fixture(scope="module")
def rewritten():
    from nsrl.envs import make
    from nsrl.learn.clearance import rewrite_receding_guards

    env = make("car")
    params, inits = sample_episodes(env, jax.random.PRNGKey(3), "train", 60)
    learned = _receding_car_machine(env)
    machine, changes = rewrite_receding_guards(env, learned, params, inits, env.caps, margin=0.1)
    return env, params, inits, learned, machine, changes


def test_the_receding_reverse_guard_becomes_one_on_the_gap_it_approaches(rewritten):
    env, params, inits, learned, machine, changes = rewritten
    assert len(changes) == 1
    change = changes[0]
    assert (change.source, change.target, change.feature, change.new_feature) == ("m1", "m0", "d1", "d2")
    assert change.learned == pytest.approx(1.393)
    assert change.threshold == pytest.approx(change.closest_safe + 0.1)
    assert machine.guard("m1", "m0") == Threshold(env.feature_index("d2"), "<=", change.threshold)
    for old, new in zip(learned.transitions, machine.transitions):
        if (old.source, old.target) != ("m1", "m0"):
            assert old == new


def test_the_rewritten_guard_sits_at_a_real_safety_boundary(rewritten):
    env, params, inits, learned, machine, changes = rewritten
    required = _success(env, learned, params, inits)
    assert required == 1.0
    closest = changes[0].closest_safe
    assert 0.0 < closest < 0.5  # the back car's gap: the car backs up until close to it

    def at(value: float) -> StateMachine:
        return machine.replace_guard("m1", "m0", Threshold(env.feature_index("d2"), "<=", value))

    assert _success(env, at(closest), params, inits) >= required
    assert _success(env, at(closest - 0.03), params, inits) < required
    assert _success(env, machine, params, inits) >= required


def test_the_rewritten_car_backs_up_often_enough_for_the_test_spots(rewritten):
    env, _, _, learned, machine, _ = rewritten
    assert evaluate(env, learned, "test", 200, seed=1).success < 0.5
    assert evaluate(env, machine, "test", 200, seed=1).success >= 0.97


def test_without_receding_guards_or_a_second_clearance_nothing_is_rewritten(rewritten):
    from nsrl.learn.clearance import rewrite_receding_guards

    env, params, inits, _, machine, _ = rewritten
    assert rewrite_receding_guards(env, machine, params, inits, env.caps, margin=0.1) == (machine, [])
    rover = BatteryRover()
    rover_params, rover_inits = sample_episodes(rover, jax.random.PRNGKey(0), "train", 5)
    cautious = _cautious_machine(rover)  # its charge → drive guard is e ≥ 0.95, on the only clearance
    assert rewrite_receding_guards(rover, cautious, rover_params, rover_inits, rover.caps, 0.1) == (cautious, [])
    with pytest.raises(ValueError, match="non-negative"):
        rewrite_receding_guards(env, machine, params, inits, env.caps, margin=-0.1)


def test_the_learner_rewrites_before_tightening_and_only_when_asked():
    from dataclasses import replace

    from nsrl.envs import make
    from nsrl.learn.adaptive import AdaptiveConfig, tighten_clearances

    env = make("car")
    learned = _receding_car_machine(env)
    config = AdaptiveConfig.for_env(env)
    machine, rewritten, tightened = tighten_clearances(env, learned, seed=15, margin=0.1, config=config)
    assert [(g.source, g.target) for g in rewritten] == [("m1", "m0")]
    assert ("m1", "m0") not in {(g.source, g.target) for g in tightened}  # set once, not moved again
    assert machine.guard("m1", "m0").threshold == pytest.approx(rewritten[0].threshold)
    off = replace(config, clearance_rewrite=False)
    kept, none, _ = tighten_clearances(env, learned, seed=15, margin=0.1, config=off)
    assert none == [] and kept.guard("m1", "m0") == learned.guard("m1", "m0")


# --- Rewriting strokes that end on the agent's own state (rewrite_stroke_ends) ------------

def _car_machine(env, actions, transitions) -> StateMachine:
    f = env.feature_index
    return StateMachine(
        modes=tuple(Mode(f"m{k}", a) for k, a in enumerate(actions)),
        transitions=tuple(Transition(s, t, Threshold(f(name), op, c)) for s, t, name, op, c in transitions),
        feature_names=env.feature_names, action_names=env.action_names, env=env.name)


def _depth_reverse_car_machine(env) -> StateMachine:
    """``nsrl train car --seed 64``'s machine at d4a7c04: its reverse stroke m2 ends at a learned
    depth, ``y ≤ 5.72``, and not on the back car's gap ``d2``."""
    return _car_machine(env, ((3.969, 4.367), (4.654, -4.333), (-3.096, -4.144)), (
        (START, "m0", "x", "<=", 1.1398), ("m0", "m1", "x", "<=", -1.1384),
        ("m0", "m2", "d1", "<=", 0.3262), ("m2", "m0", "y", "<=", 5.7173)))


def _short_learned_stroke_car_machine(env) -> StateMachine:
    """``nsrl train car --seed 41``'s machine at d4a7c04: its reverse stroke m1 ends on
    ``y ≤ 5.57``, which in training came as close as 0.37 to the back car."""
    return _car_machine(env, ((4.165, -4.379), (-2.622, -3.576), (4.176, 4.667)), (
        (START, "m2", "y", "<=", 5.31), ("m1", "m2", "y", "<=", 5.5728),
        ("m2", "m0", "x", "<=", -1.6990), ("m2", "m1", "d1", "<=", 0.3257)))


@pytest.fixture(scope="module")
def stroke_end_episodes():
    from nsrl.envs import make
    from nsrl.learn.adaptive import AdaptiveConfig, _Run

    env = make("car")
    run = _Run(env, AdaptiveConfig.for_env(env).resolved(env), 64)  # the run's own validation episodes
    return env, run.val_params, run.val_inits, run.trial_caps()


def test_a_reverse_stroke_that_ends_at_a_depth_ends_on_the_back_gap(stroke_end_episodes):
    from nsrl.learn.clearance import rewrite_stroke_ends

    env, params, inits, caps = stroke_end_episodes
    learned = _depth_reverse_car_machine(env)
    machine, changes = rewrite_stroke_ends(env, learned, params, inits, caps, margin=0.1)
    assert [(c.source, c.target, c.feature, c.op, c.new_feature) for c in changes] == [("m2", "m0", "y", "<=", "d2")]
    change = changes[0]
    assert change.learned == pytest.approx(5.7173)
    assert 0.0 < change.closest_safe < 0.4 and change.threshold == pytest.approx(change.closest_safe + 0.1)
    assert "y ≤ 5.717 → d2 ≤" in change.describe()
    assert machine.guard("m2", "m0") == Threshold(env.feature_index("d2"), "<=", change.threshold)
    # The exit to the lane (m0 → m1, x ≤ -1.14) approaches the front car too, but no guard on
    # d1 can end the manoeuvre there, so it stays.
    assert machine.guard("m0", "m1") == learned.guard("m0", "m1")
    required = _success(env, learned, params, inits, caps)
    assert _success(env, machine, params, inits, caps) >= required
    assert evaluate(env, learned, "test", 200, seed=1).success < 0.95
    assert evaluate(env, machine, "test", 200, seed=1).success >= 0.99


def test_a_stroke_the_clearance_would_cut_short_keeps_its_learned_guard(stroke_end_episodes):
    from nsrl.envs import make
    from nsrl.learn.adaptive import AdaptiveConfig, _Run
    from nsrl.learn.clearance import rewrite_stroke_ends

    env = make("car")
    run = _Run(env, AdaptiveConfig.for_env(env).resolved(env), 41)
    learned = _short_learned_stroke_car_machine(env)
    machine, changes = rewrite_stroke_ends(env, learned, run.val_params, run.val_inits, run.trial_caps(), 0.1)
    assert (machine, changes) == (learned, [])
    # Without that check the rewrite would pass validation and lose test episodes: the reverse
    # stroke would need d2 ≤ 0.41 + 0.1, where the learned one backed up to 0.37.
    cut_short = learned.replace_guard("m1", "m2", Threshold(env.feature_index("d2"), "<=", 0.51))
    assert _success(env, cut_short, run.val_params, run.val_inits, run.trial_caps()) == 1.0
    assert evaluate(env, cut_short, "test", 300, seed=1).success < evaluate(env, learned, "test", 300, seed=1).success


def test_stroke_ends_need_clearances_and_a_non_negative_margin(stroke_end_episodes):
    from nsrl.learn.clearance import rewrite_stroke_ends

    env, params, inits, caps = stroke_end_episodes
    rover = Rover()
    rover_params, rover_inits = sample_episodes(rover, jax.random.PRNGKey(0), "train", 5)
    cautious = _cautious_machine(rover)
    assert rewrite_stroke_ends(rover, cautious, rover_params, rover_inits, rover.caps, 0.1) == (cautious, [])
    with pytest.raises(ValueError, match="non-negative"):
        rewrite_stroke_ends(env, _depth_reverse_car_machine(env), params, inits, caps, margin=-0.1)


def test_the_learner_rewrites_stroke_ends_only_when_asked():
    from nsrl.envs import make
    from nsrl.learn.adaptive import AdaptiveConfig, tighten_clearances

    env = make("car")
    learned = _depth_reverse_car_machine(env)
    config = AdaptiveConfig.for_env(env)
    machine, rewritten, tightened = tighten_clearances(env, learned, seed=64, margin=0.1, config=config)
    assert [(g.source, g.target, g.feature) for g in rewritten] == [("m2", "m0", "y")]
    assert ("m2", "m0") not in {(g.source, g.target) for g in tightened}
    off = replace(config, stroke_end_rewrite=False)
    kept, none, _ = tighten_clearances(env, learned, seed=64, margin=0.1, config=off)
    assert none == [] and kept.guard("m2", "m0") == learned.guard("m2", "m0")
