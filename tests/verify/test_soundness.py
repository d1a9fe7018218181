"""Soundness of the verifier on hundreds of random machines and boxes (toy env) and on the car.

* Whatever the verifier proves (``safe`` / ``safe-to-bound``) survives random admissible
  perturbations: no simulation from a point of a proven box violates the property.
* Every refuted box is broken, at every sampled point, by the adversary recorded for it.
* Every reported counterexample is admissible and replays, in the JAX simulator and in the
  pure-Python interpreter, to a violation of the kind it claims.
"""

from __future__ import annotations

import random

import numpy as np
import pytest
from verify_toy import box_ranges, install, random_machine, random_perturbation_sequence

from nsrl.programs.statemachine import StateMachine
from nsrl.verify import SAFE, SAFE_TO_BOUND, UNSAFE, Box, Perturbation, VerifyConfig, verify
from nsrl.verify.config import Bounds
from nsrl.verify.guards import Tables
from nsrl.verify.numbers import FLOAT
from nsrl.verify.reach import Limits, Strategy
from nsrl.verify.simulate import NONE, run_python

CASES = 200
SAMPLES_PER_BOX = 6
SEQUENCES_PER_POINT = 4

FAST = dict(time_limit=5.0, jobs=1, max_depth=3, root_points=4, root_mixed=1, root_strategy_limit=12,
            box_points=2, box_mixed=1, box_strategies=3, max_counterexamples=1,
            limits=Limits(max_symbolic_states=16, shave_iterations=3))


@pytest.fixture(scope="module")
def toy():
    return install()


def _points(box: Box, rng: random.Random, n: int) -> list[tuple[float, ...]]:
    pts = [box.center] + box.corners()[:2]
    pts += [tuple(rng.uniform(lo, hi) for lo, hi in zip(box.low, box.high)) for _ in range(n)]
    return pts


def _simulate(model, tables, point, names, noise, disturbance, bounds, check_goal, adversary=None):
    values = dict(zip(names, point))
    params = {n: values[n] for n in model.param_names}
    state = model.initial_state(FLOAT, {n: values[n] for n in model.init_names}, params)
    return run_python(model, tables, state, params, noise, disturbance, bounds, check_goal, adversary)


def test_random_machines_are_verified_soundly(toy):
    _check_random_machines(toy, "box", CASES, 20240611, minimum=20)


def test_random_machines_are_verified_soundly_with_the_affine_enclosure(toy):
    """The same end-to-end check with zonotope proofs (nsrl.verify.affine)."""
    _check_random_machines(toy, "affine", 100, 20261215, minimum=10)


def _check_random_machines(toy, enclosure: str, cases: int, seed: int, minimum: int) -> None:
    env, model = toy
    rng = random.Random(seed)
    verdict_counts = {SAFE: 0, SAFE_TO_BOUND: 0, UNSAFE: 0, "unknown": 0}
    counterexamples = 0
    for case in range(cases):
        machine = random_machine(rng)
        delta = rng.choice((0.0, 0.0, 0.02, 0.1))
        disturbance = rng.choice((0.0, 0.0, 0.2))
        check_goal = rng.random() < 0.7
        config = VerifyConfig(perturbation=Perturbation(delta, disturbance), max_switches=rng.choice((3, 6)),
                              check_goal=check_goal, seed=case, enclosure=enclosure, **FAST)
        root = Box.from_ranges(box_ranges(rng))
        report = verify(machine, env, init_box=root, config=config)
        b = report.settings["bounds"]
        bounds = Bounds(b["max_switches"], b["max_steps"], b["steps_per_mode"], b["dt"])
        tables = Tables.from_machine(machine)
        w = config.perturbation.step_disturbance(bounds.dt)
        for cex in report.counterexamples:
            counterexamples += 1
            assert cex.admissible(config.perturbation, bounds.dt), f"case {case}: inadmissible counterexample"
            assert cex.replays, f"case {case}: counterexample does not replay: {cex.replay}"
        for verdict in report.boxes:
            verdict_counts[verdict.verdict] += 1
            if verdict.verdict in (SAFE, SAFE_TO_BOUND):
                for point in _points(verdict.box, rng, SAMPLES_PER_BOX):
                    for _ in range(SEQUENCES_PER_POINT):
                        noise = random_perturbation_sequence(rng, bounds.max_steps, model.feature_dim, delta)
                        dist = random_perturbation_sequence(rng, bounds.max_steps, model.state_dim, w) if w else None
                        trace = _simulate(model, tables, point, root.names, noise, dist, bounds, check_goal)
                        assert trace.violation == NONE, (
                            f"case {case}: proved {verdict.verdict} but {point} violates "
                            f"(kind {trace.violation} at step {trace.violation_step})\n{machine.to_json()}")
                        if verdict.verdict == SAFE:
                            assert trace.stop in (1, 2), f"case {case}: proved safe with goal, but no goal"
            elif verdict.verdict == UNSAFE:
                adversary = verdict.strategy
                strategy = Strategy(tuple(map(tuple, adversary["noise"])), tuple(map(tuple, adversary["disturbance"])))
                for point in _points(verdict.box, rng, SAMPLES_PER_BOX):
                    trace = _simulate(model, tables, point, root.names, [], None, bounds, check_goal,
                                      adversary=lambda t, m: (strategy.noise[m], strategy.disturbance[m]))
                    assert trace.violation != NONE, f"case {case}: refuted box, but {point} survives its adversary"
    # The random cases must exercise every verdict, or this test proves little.
    assert verdict_counts[SAFE] + verdict_counts[SAFE_TO_BOUND] > minimum, verdict_counts
    assert verdict_counts[UNSAFE] > minimum, verdict_counts
    assert counterexamples > minimum
    print(verdict_counts, counterexamples)


def test_car_proof_and_refutation_are_sound():
    from nsrl.envs import make
    from nsrl.verify import model_for

    env, model = make("car"), model_for("car")
    machine = StateMachine.load("examples/policies/car_authors.json")
    tables = Tables.from_machine(machine)
    box = Box(("d", "x0", "theta0"), (11.6, 0.999, 1.5703), (11.604, 1.001, 1.5713))
    rng = random.Random(7)
    for delta, expect in ((0.02, (SAFE_TO_BOUND,)), (0.24, (UNSAFE,))):
        config = VerifyConfig(perturbation=Perturbation(delta, perturb_start=False), max_switches=5,
                              check_goal=False, time_limit=20.0, root_points=4, root_strategy_limit=32,
                              max_counterexamples=1, max_depth=3)
        report = verify(machine, env, init_box=box, config=config)
        assert {b.verdict for b in report.boxes} <= set(expect) | {"unknown"}
        assert report.fraction(expect[0]) > 0.5, report.to_text()
        b = report.settings["bounds"]
        bounds = Bounds(b["max_switches"], b["max_steps"], b["steps_per_mode"], b["dt"])
        if expect[0] == UNSAFE:
            assert report.counterexamples and all(c.replays for c in report.counterexamples)
            cex = report.counterexamples[0]
            assert cex.kind == "safety" and cex.replay["jax"].amount > 0
            continue
        for verdict in report.boxes:
            if verdict.verdict != SAFE_TO_BOUND:
                continue
            for point in _points(verdict.box, rng, 4):
                for _ in range(6):
                    noise = random_perturbation_sequence(rng, 400, 5, delta)
                    noise = [[0.0] * 5] + noise  # exact start decision
                    trace = _simulate(model, tables, point, verdict.box.names, noise, None, bounds, False)
                    assert trace.violation == NONE


def test_counterexample_replays_identically_in_both_simulators():
    from nsrl.envs import make
    from nsrl.verify import model_for
    from nsrl.verify.replay import replay_jax, replay_python

    env, model = make("car"), model_for("car")
    machine = StateMachine.load("examples/policies/car_authors.json")
    config = VerifyConfig(perturbation=Perturbation(0.24), max_switches=7, check_goal=False, time_limit=20.0,
                          root_points=6, root_strategy_limit=32, max_counterexamples=2, max_depth=2)
    box = Box(("d", "x0", "theta0"), (11.0, 0.96, 1.5308), (11.2, 1.04, 1.6108))
    report = verify(machine, env, init_box=box, config=config)
    assert report.answer == UNSAFE and report.counterexamples
    b = report.settings["bounds"]
    bounds = Bounds(b["max_switches"], b["max_steps"], b["steps_per_mode"], b["dt"])
    for cex in report.counterexamples:
        assert box.contains(list(cex.point.values()))
        py, py_trace = replay_python(model, Tables.from_machine(machine), cex, bounds, False)
        jx, jx_trace = replay_jax(env, machine, cex, bounds, False)
        assert py.violated and jx.violated and py.step == jx.step == cex.step
        np.testing.assert_allclose(np.asarray(py_trace.states), jx_trace.states, atol=1e-4)


def test_prover_alone_never_proves_a_box_some_adversary_breaks(toy):
    """The may-analysis on its own (no falsifier in front of it) against strong adversaries:
    every fixed per-mode noise strategy at the box's corners, centre and random points, and
    random admissible sequences."""
    from nsrl.verify.falsify import Falsifier
    from nsrl.verify.reach import PROVED, propagate

    env, model = toy
    rng = random.Random(99)
    proved = 0
    for case in range(150):
        machine = random_machine(rng)
        tables = Tables.from_machine(machine)
        delta = rng.choice((0.0, 0.05, 0.15))
        perturbation = Perturbation(delta)
        bounds = Bounds(rng.choice((3, 6)), 30, 12, 0.1)
        check_goal = rng.random() < 0.5
        box = Box.from_ranges(box_ranges(rng))
        result = propagate(model, tables, box, perturbation, bounds, check_goal,
                           limits=Limits(max_symbolic_states=16, shave_iterations=3))
        if result.status != PROVED:
            continue
        proved += 1
        falsifier = Falsifier(model, tables, perturbation, bounds, box.names, check_goal, seed=case)
        points = np.array([box.center] + box.corners()
                          + [tuple(rng.uniform(lo, hi) for lo, hi in zip(box.low, box.high)) for _ in range(4)])
        candidates, _ = falsifier.search(points, falsifier.fixed_strategies(limit=64), mixed=8)
        assert not candidates, f"case {case}: proved, but {candidates[0].point} is broken\n{machine.to_json()}"
        for point in points[:6]:
            for _ in range(4):
                noise = random_perturbation_sequence(rng, bounds.max_steps, model.feature_dim, delta)
                trace = _simulate(model, tables, tuple(point), box.names, noise, None, bounds, check_goal)
                assert trace.violation == NONE, f"case {case}: proved, but {tuple(point)} violates"
    assert proved > 30


def test_refuter_alone_only_refutes_boxes_the_adversary_breaks_everywhere(toy):
    """The must-analysis on its own, with random fixed adversaries and no corner pre-check:
    every point of a refuted box (corners, centre and many random points) violates."""
    from nsrl.verify.falsify import Falsifier
    from nsrl.verify.reach import REFUTED, propagate

    env, model = toy
    rng = random.Random(5)
    refuted = 0
    for case in range(150):
        machine = random_machine(rng)
        tables = Tables.from_machine(machine)
        perturbation = Perturbation(rng.choice((0.05, 0.15, 0.3)), rng.choice((0.0, 0.3)))
        bounds = Bounds(rng.choice((3, 6)), 30, 12, 0.1)
        check_goal = rng.random() < 0.5
        ranges = box_ranges(rng)
        ranges["x0"] = (ranges["x0"][0] - 0.1, ranges["x0"][1] + 0.1)  # wider boxes: partly broken
        box = Box.from_ranges(ranges)
        falsifier = Falsifier(model, tables, perturbation, bounds, box.names, check_goal, seed=case)
        for strategy in falsifier.fixed_strategies(limit=6)[1:]:
            if propagate(model, tables, box, perturbation, bounds, check_goal, strategy=strategy).status != REFUTED:
                continue
            refuted += 1
            points = [box.center] + box.corners() + [tuple(rng.uniform(lo, hi) for lo, hi in zip(box.low, box.high))
                                                     for _ in range(30)]
            for point in points:
                trace = _simulate(model, tables, point, box.names, [], None, bounds, check_goal,
                                  adversary=lambda t, m: (strategy.noise[m], strategy.disturbance[m]))
                assert trace.violation != NONE, f"case {case}: refuted, but {point} survives the adversary"
    assert refuted > 30
