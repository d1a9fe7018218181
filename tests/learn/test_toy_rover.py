"""End to end on a toy task with a known answer: the learned machine must generalize.

The rover (``toy_rover.py``) trains on distances needing at most two recharges and is
tested on distances needing four to six; only the battery-driven machine passes.
"""

from __future__ import annotations

import pytest

from nsrl.evaluation import evaluate
from nsrl.learn.adaptive import AdaptiveConfig, AdaptiveTeaching
from nsrl.learn.teacher import TeacherConfig
from nsrl.programs.statemachine import END, START, Threshold, guard_atoms, to_text

from toy_rover import Rover

SMALL = AdaptiveConfig(
    num_teachers=6, max_iterations=4, reference_samples=20, rho=5, validation_rollouts=20,
    teacher=TeacherConfig(restarts=8, screen=4, iterations=60),
)


@pytest.fixture(scope="module")
def learned():
    env = Rover()
    return env, AdaptiveTeaching(SMALL).fit(env, seed=0)


def test_learns_the_recharge_loop_and_generalizes(learned):
    env, result = learned
    machine = result.machine
    train = evaluate(env, machine, "train", 200, seed=1)
    test = evaluate(env, machine, "test", 200, seed=1)
    assert train.success >= 0.95, to_text(machine)
    # Four to six recharges at test, never seen in training.
    assert test.success >= 0.95, to_text(machine)
    assert test.mean_switches > train.mean_switches + 3


def test_switches_on_the_battery_not_on_position(learned):
    env, result = learned
    machine = result.machine
    e = env.feature_index("e")
    # Every transition between the two working modes reads the battery level.
    inner = [t for t in machine.transitions if START not in (t.source, t.target) and t.target != END]
    assert len(inner) >= 2, to_text(machine)
    for t in inner:
        atoms = guard_atoms(t.guard)
        assert all(isinstance(a, Threshold) and a.feature == e for a in atoms), to_text(machine)
