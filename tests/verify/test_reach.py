"""The may-analysis' local subdivision of a step's safety check is a proof: whenever it
accepts a box, one step from every sampled point of the box is safe (car model)."""

from __future__ import annotations

import numpy as np

from nsrl.programs.statemachine import StateMachine
from nsrl.verify import Perturbation
from nsrl.verify.config import Bounds
from nsrl.verify.guards import Tables
from nsrl.verify.models import model_for
from nsrl.verify.numbers import ARB, FLOAT
from nsrl.verify.reach import Limits, Propagator


def test_subdivided_safety_check_is_sound_and_sharper_than_one_enclosure():
    model = model_for("car")
    tables = Tables.from_machine(StateMachine.load("examples/policies/car_authors.json"))
    propagator = Propagator(model, tables, Perturbation(0.1), Bounds(7, 400, 400, 0.02), check_goal=False,
                            limits=Limits(safety_pieces=32))
    rng = np.random.default_rng(0)
    accepted = sharper = 0
    for _ in range(200):
        # Thin boxes near the front car (d = 11.5: its bottom face at y = 9), wide in heading.
        centre = np.array([rng.uniform(0.9, 1.1), rng.uniform(6.1, 6.3), rng.uniform(1.5, 1.7), 11.5])
        half = np.array([rng.uniform(0, 0.05), rng.uniform(0, 0.01), rng.uniform(0, 0.08), 0.0])
        box = [(float(c - h), float(c + h)) for c, h in zip(centre, half)]
        mode = int(rng.integers(tables.num_modes))
        state, params = propagator._split(box)
        one = model.worst_margin(ARB, model.step(ARB, state, propagator._actions[mode], params, 0.02), params)
        ok = propagator._safe_by_subdivision(box, mode, mode)
        if bool(one <= 0):
            assert ok  # subdivision never loses a proof the whole box already has
        if not ok:
            continue
        accepted += 1
        sharper += not bool(one <= 0)
        action = list(tables.bias[mode])
        for _ in range(50):
            point = [rng.uniform(lo, hi) for lo, hi in box]
            nxt = model.step(FLOAT, point[:3], action, {"d": point[3]}, 0.02)
            assert model.worst_margin(FLOAT, nxt, {"d": point[3]}) <= 0.0, (box, mode, point)
    assert accepted > 20 and sharper >= 2, (accepted, sharper)
