"""Guard centering (nsrl.learn.centering) on the toy rover, whose working thresholds are easy
to reason about: it must recharge before its battery runs dry, and not so often that it runs
out of its 20 switches."""

from __future__ import annotations

from dataclasses import replace

import jax
import numpy as np
import pytest

from nsrl.evaluation import sample_episodes
from nsrl.learn.adaptive import AdaptiveConfig, AdaptiveTeaching, center_learned_guards
from nsrl.learn.centering import center_guards, feature_ranges, with_threshold
from nsrl.learn.teacher import TeacherConfig
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import END, START, Mode, StateMachine, Threshold, Transition
from nsrl.rollout import evaluate_batch

from toy_rover import Rover

G, E, X = 0, 1, 2  # the rover's features


def rover_machine(recharge_at: float, drive_at: float) -> StateMachine:
    """drive → charge once the battery is down to ``recharge_at``, back at ``drive_at``."""
    return StateMachine(
        modes=(Mode("drive", (5.0,)), Mode("charge", (-5.0,))),
        transitions=(Transition(START, "drive", Threshold(G, ">=", -1.0)),
                     Transition("drive", "charge", Threshold(E, "<=", recharge_at)),
                     Transition("charge", "drive", Threshold(E, ">=", drive_at)),
                     Transition("drive", END, Threshold(G, "<=", 0.0))),
        feature_names=Rover.feature_names, action_names=Rover.action_names, env=Rover.name)


@pytest.fixture(scope="module")
def episodes():
    env = Rover()
    params, inits = sample_episodes(env, jax.random.PRNGKey(3), "train", 20)
    return env, params, inits


def success(env, machine, params, inits) -> float:
    return float(np.asarray(evaluate_batch(env, compile_machine(machine), params, inits, env.caps).success).mean())


def test_a_threshold_at_the_edge_of_success_moves_to_the_middle(episodes):
    env, params, inits = episodes
    edge = rover_machine(0.12, 0.95)
    assert success(env, edge, params, inits) == 1.0
    centered, moved = center_guards(env, edge, params, inits, env.caps)
    recharge = next(a for a in moved if a.source == "drive" and a.target == "charge")
    assert recharge.learned == 0.12 and recharge.feature == "e" and recharge.op == "<="
    # Above, recharging too often runs out of switches: a real failure. Below, the scan stops
    # at the lowest battery level the episodes reach (a step drains 0.1).
    assert recharge.high_open is False and recharge.low_open is True
    lowest, _ = feature_ranges(env, edge, params, inits, env.caps)
    assert recharge.low == pytest.approx(lowest[E]) and 0.0 < recharge.low < 0.12 < recharge.high < 1.0
    assert success(env, with_threshold(edge, 1, (), recharge.high + 0.05), params, inits) < 1.0
    assert recharge.centered == pytest.approx((recharge.low + recharge.high) / 2)
    assert recharge.centered > 0.3
    assert recharge.to_text().startswith("drive → charge: e <= 0.120 → ") and "(range edge)" in recharge.to_text()
    assert centered.guard("drive", "charge").threshold == pytest.approx(recharge.centered)
    assert success(env, centered, params, inits) == 1.0
    # The start edge and the edge into end are not searched.
    assert centered.guard(START, "drive") == edge.guard(START, "drive")
    assert centered.guard("drive", END) == edge.guard("drive", END)


def test_a_machine_that_never_succeeds_is_left_alone(episodes):
    env, params, inits = episodes
    dry = rover_machine(-0.5, 0.95)  # drives the battery flat every time
    assert success(env, dry, params, inits) == 0.0
    centered, moved = center_guards(env, dry, params, inits, env.caps)
    assert moved == [] and centered == dry


def test_the_learner_centers_only_when_asked():
    small = AdaptiveConfig(num_teachers=6, max_iterations=1, reference_samples=20, rho=5, validation_rollouts=20,
                           teacher=TeacherConfig(restarts=8, screen=4, iterations=60))
    env = Rover()
    plain = AdaptiveTeaching(small).fit(env, seed=0)
    assert plain.centered == () and plain.seconds["centering"] == 0.0
    centered = AdaptiveTeaching(replace(small, center_guards=True)).fit(env, seed=0)
    expected, moved = center_learned_guards(env, plain.machine, seed=0, config=small)
    assert centered.machine == expected and centered.centered == tuple(moved)
    assert centered.seconds["centering"] > 0.0
    assert {"centered_guards"} <= set(centered.summary())
    # Limited to the distractor x, it leaves the learned machine as it is.
    assert center_learned_guards(env, plain.machine, seed=0, config=small, features=("x",)) == (plain.machine, [])
