"""Clearance tightening of guards after learning (nsrl.learn.clearance)."""

from __future__ import annotations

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


def _success(env, machine, params, inits) -> float:
    return float(np.asarray(evaluate_batch(env, compile_machine(machine), params, inits, env.caps).success).mean())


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
    expected, changes = tighten_clearances(env, plain.machine, seed=0, margin=0.0, config=small)
    assert tight.machine == expected
    assert tight.tightened == tuple(changes) and len(changes) == 1  # m0 → m1 on the battery
    assert tight.seconds["tightening"] > 0.0
    for change in tight.tightened:
        assert tight.machine.guard(change.source, change.target).threshold == pytest.approx(change.tightened)
        assert plain.machine.guard(change.source, change.target).threshold == pytest.approx(change.learned)
