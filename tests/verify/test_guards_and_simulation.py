"""Switching over enclosures over-approximates the exact rule; the NumPy closed loop, the
pure-Python replay and the JAX rollout agree without perturbation."""

from __future__ import annotations

import random

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs import make
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import evaluate_batch
from nsrl.verify.config import Bounds
from nsrl.verify.guards import Tables, decide, possible_outcomes
from nsrl.verify.models import model_for
from nsrl.verify.numbers import arb_from_bounds
from nsrl.verify.simulate import GOAL, BatchPlan, run_batch, run_python


def test_possible_outcomes_contain_every_exact_decision():
    rng = random.Random(3)
    for _ in range(3000):
        n = rng.randint(1, 4)
        centres = [rng.choice((0.0, rng.uniform(-1, 1))) for _ in range(n)]
        widths = [rng.choice((0.0, 0.01, 0.3)) for _ in range(n)]
        at_start = rng.random() < 0.2
        forced_lo, forced_hi = sorted(rng.choice((False, True)) for _ in range(2))
        forced = "yes" if forced_lo else ("maybe" if forced_hi else "no")
        balls = [arb_from_bounds(c - w, c + w) for c, w in zip(centres, widths)]
        allowed = possible_outcomes(balls, at_start, forced)
        for _ in range(10):
            values = [rng.uniform(c - w, c + w) if rng.random() < 0.8 else rng.choice((c - w, c + w))
                      for c, w in zip(centres, widths)]
            f = forced_lo or (forced_hi and rng.random() < 0.5)
            assert decide(values, at_start, f) in allowed


def test_numpy_and_python_closed_loops_match_the_jax_rollout():
    env, model = make("car"), model_for("car")
    machine = StateMachine.load("examples/policies/car_authors.json")
    tables = Tables.from_machine(machine)
    rng = np.random.default_rng(4)
    n = 24
    d = rng.uniform(11, 12, n)
    states = np.stack([rng.uniform(0.96, 1.04, n), np.full(n, 5.21), rng.uniform(1.5308, 1.6108, n)], axis=1)
    caps = env.caps
    bounds = Bounds(caps.max_switches, caps.max_steps, caps.steps_per_mode, env.dt)
    k, f = tables.num_modes, model.feature_dim
    plan = BatchPlan(np.zeros((n, 1, k + 1, f)), np.zeros((n, 1, k + 1, 3)), np.ones((n, 1)))
    batch = run_batch(model, tables, states, {"d": d}, plan, bounds, check_goal=True, stop_on_violation=False)
    with jax.enable_x64(True):
        out = evaluate_batch(env, compile_machine(machine, dtype=jnp.float64), {"d": jnp.asarray(d)},
                             jnp.asarray(states), caps)
    np.testing.assert_array_equal(batch.steps, np.asarray(out.steps))
    np.testing.assert_array_equal(batch.switches, np.asarray(out.switches))
    np.testing.assert_allclose(batch.final_state, np.asarray(out.final_state), atol=1e-9)
    assert np.all(batch.stop == GOAL)
    for i in range(4):
        trace = run_python(model, tables, list(states[i]), {"d": float(d[i])}, [], None, bounds)
        assert len(trace.states) - 1 == batch.steps[i] and trace.stop == GOAL
        np.testing.assert_allclose(trace.states[-1], batch.final_state[i], atol=1e-12)
