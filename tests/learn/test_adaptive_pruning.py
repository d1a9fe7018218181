"""Edge pruning of fitted students and the teachers' placement (nsrl.learn.adaptive)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from nsrl.envs import make
from nsrl.learn.adaptive import AdaptiveConfig, _Run
from nsrl.learn.em import ModeGaussians
from nsrl.learn.student import Student
from nsrl.programs.statemachine import StateMachine, Threshold, Transition

POLICY = Path(__file__).resolve().parents[2] / "examples" / "policies" / "car_seed0.json"


def _student(machine: StateMachine) -> Student:
    m, a = len(machine.modes), len(machine.action_names)
    modes = ModeGaussians(np.zeros((m, a)), np.ones((m, a)), np.full(m, 1.0 / m))
    return Student(machine, modes, np.full((m + 1, m + 1), 0.02), np.zeros((1, m)), 0.0)


def test_a_stray_transition_is_pruned_and_the_others_kept():
    env = make("car")
    good = StateMachine.load(POLICY)
    # While straightening (m1), reverse whenever the heading is below 1.7 rad: the kind of edge
    # one stray teacher segment can produce; it stops the car from ever finishing.
    stray = Transition("m1", "m2", Threshold(good.feature_names.index("5theta"), "<=", 8.5))
    bad = replace(good, transitions=good.transitions + (stray,))
    run = _Run(env, AdaptiveConfig(validation_rollouts=20).resolved(env), seed=0)
    assert run._validation_cost(bad) > run._validation_cost(good) + 0.1
    pruned = run._pruned(_student(bad)).machine
    assert stray not in pruned.transitions
    assert run._validation_cost(pruned) <= run._validation_cost(good) + 1e-9
    # Every transition of the working machine that matters survives.
    assert {(t.source, t.target) for t in pruned.transitions} >= {("m0", "m2"), ("m2", "m0")}


def test_half_the_teachers_go_to_the_worst_episodes():
    env = make("car")
    cfg = AdaptiveConfig(num_teachers=6, worst_teachers=2, validation_rollouts=10).resolved(env)
    run = _Run(env, cfg, seed=0)
    run.worst = np.array([7, 3, 1, 0, 2, 4])
    captured = {}

    def stop(*args, **kwargs):
        captured["inits"] = args[2]
        raise StopIteration

    import nsrl.learn.adaptive as adaptive
    original = adaptive.optimize_teachers
    adaptive.optimize_teachers = stop
    try:
        try:
            run.iterate()
        except StopIteration:
            pass
    finally:
        adaptive.optimize_teachers = original
    inits = np.asarray(captured["inits"])
    assert inits.shape[0] == 6
    np.testing.assert_array_equal(inits[:2], np.asarray(run.val_inits)[[7, 3]])
    # The other four are fresh training draws, not validation episodes.
    val = np.asarray(run.val_inits)
    assert not any(np.allclose(row, v) for row in inits[2:] for v in val)
