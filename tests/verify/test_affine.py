"""The zonotope enclosure (nsrl.verify.affine) contains what it claims to contain.

* Dual numbers: the derivative enclosures over a ball contain the derivative at sampled points
  (smooth functions) and the one-sided slopes (clip, max, abs).
* One step of each benchmark model and of the toy env: every sampled point of the zonotope,
  stepped in float64, lands in the box hull of the enclosure; over 200 steps (the wrapping
  effect) the zonotope stays far narrower than the box enclosure and still contains the points.
* Restriction, Girard's hull and reduction contain the points of their inputs.
* The affine prover alone (no falsifier) never proves a box that strong adversaries break
  (toy env, random machines), and the verifier with ``enclosure="affine"`` proves the
  pendulum's swing-up from a small box where the box enclosure cannot.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from flint import arb
from verify_toy import box_ranges, install, random_machine, random_perturbation_sequence

from nsrl.programs.statemachine import StateMachine
from nsrl.verify import SAFE, Box, Perturbation
from nsrl.verify.affine import DUAL, AffinePropagator, Dual, Zonotope, hull_zonotopes, zonotope_of_box
from nsrl.verify.config import Bounds
from nsrl.verify.guards import Tables
from nsrl.verify.models import model_for
from nsrl.verify.numbers import ARB, FLOAT, arb_from_bounds
from nsrl.verify.reach import PROVED, Limits, Propagator
from nsrl.verify.simulate import NONE, run_python


def _inside(point, hull) -> bool:
    return all(lo <= p <= hi for p, (lo, hi) in zip(point, hull))


def _sample(z: Zonotope, rng: np.random.Generator, n: int) -> np.ndarray:
    eps = rng.uniform(-1, 1, size=(n, z.gens.shape[1]))
    eps[: min(n, 4)] = np.sign(eps[: min(n, 4)])  # some vertices
    return z.center + eps @ z.gens.T


def test_dual_derivatives_enclose_the_true_slopes():
    rng = random.Random(3)
    cases = [
        (lambda o, x: o.sin(x) * x, lambda x: math.cos(x) * x + math.sin(x)),
        (lambda o, x: o.atan(0.5 * o.tan(x)), lambda x: 0.5 / math.cos(x) ** 2 / (1 + 0.25 * math.tan(x) ** 2)),
        (lambda o, x: 3.0 / (2.0 + o.cos(x)), lambda x: 3.0 * math.sin(x) / (2.0 + math.cos(x)) ** 2),
        (lambda o, x: o.sqr(x - 0.3) - x / (1.5 + x * x), lambda x: 2 * (x - 0.3) - (1.5 - x * x) / (1.5 + x * x) ** 2),
    ]
    for f, df in cases:
        for _ in range(40):
            lo = rng.uniform(-1.0, 1.0)
            hi = lo + rng.uniform(0.0, 0.5)
            d = f(DUAL, Dual(arb_from_bounds(lo, hi), [arb(1)]))
            for _ in range(5):
                x = rng.uniform(lo, hi)
                assert d.v.contains(arb(f(FLOAT, x))) or abs(float(d.v.mid()) - f(FLOAT, x)) < 1e-12
                assert d.g[0].contains(arb(df(x))) or abs(float(d.g[0].mid()) - df(x)) <= float(d.g[0].rad()) + 1e-9
    # Lipschitz pieces: every difference quotient over the ball lies in the slope enclosure.
    pieces = [lambda o, x: o.clip(2.0 * x, -0.5, 0.7), lambda o, x: o.maximum(x, 0.2 - x), lambda o, x: o.abs(x - 0.1)]
    for f in pieces:
        for _ in range(40):
            lo = rng.uniform(-1.0, 1.0)
            hi = lo + rng.uniform(0.0, 0.8)
            d = f(DUAL, Dual(arb_from_bounds(lo, hi), [arb(1)]))
            # a plain ball: constant over the ball (e.g. clipped everywhere), slope 0
            slope = d.g[0] if isinstance(d, Dual) else arb(0)
            slope_lo, slope_hi = float(slope.lower()), float(slope.upper())
            for _ in range(10):
                a, b = sorted((rng.uniform(lo, hi), rng.uniform(lo, hi)))
                if b - a < 1e-9:
                    continue
                q = (f(FLOAT, b) - f(FLOAT, a)) / (b - a)
                assert slope_lo - 1e-9 <= q <= slope_hi + 1e-9


@pytest.mark.parametrize("env_name, ranges, mode_count", [
    ("pendulum", {"mass": (2.0, 2.2), "theta0": (3.0, 3.1), "theta_dot0": (-0.3, 0.2)}, 2),
    ("cartpole", {"length": (0.5, 0.5), "duration": (5.0, 5.0), "angle_limit": (0.21, 0.21),
                  "x0": (-0.05, 0.05), "v0": (-0.05, 0.05),
                  "theta0": (-0.05, 0.05), "omega0": (-0.05, 0.05)}, 2),
    ("mountain_car", {"power": (3e-4, 5e-4), "x0": (-0.6, -0.5), "v0": (-0.004, 0.004)}, 2),
    ("car", {"d": (11.0, 12.0), "x0": (0.96, 1.04), "theta0": (1.53, 1.61)}, 3),
])
def test_steps_of_every_model_contain_the_simulated_points(env_name, ranges, mode_count):
    model = model_for(env_name)
    machine = StateMachine.load(f"examples/policies/{env_name}_authors.json")
    tables = Tables.from_machine(machine)
    dt = model.dt
    prop = AffinePropagator(model, tables, Perturbation(), Bounds(10, 300, 300, dt))
    box = Box.from_ranges(ranges)
    rng = np.random.default_rng(1)
    z = zonotope_of_box(box, model, prop.param_names)
    points = np.array([box.low, box.high, box.center]
                      + [rng.uniform(box.low, box.high) for _ in range(60)])
    names = list(box.names)
    states = []
    for pt in points:
        values = dict(zip(names, pt))
        params = {n: values[n] for n in model.param_names}
        states.append((model.initial_state(FLOAT, {n: values[n] for n in model.init_names}, params), params))
    for s, params in states:
        assert _inside(list(s) + list(params.values()), z.hull())
    for step in range(40):
        mode = step // 10 % mode_count
        z = prop._step(z, z.hull(), mode).reduce(3 * z.dim)
        hull = z.hull()
        action = list(tables.bias[mode])
        moved = []
        for s, params in states:
            s = model.step(FLOAT, s, action, params, dt)
            assert _inside(list(s) + list(params.values()), hull), (env_name, step, s, hull)
            moved.append((s, params))
        states = moved


def test_zonotope_beats_boxes_over_a_long_pendulum_horizon():
    """200 steps of the pendulum's m0 from a small box: the box enclosure wraps, the zonotope does not."""
    model = model_for("pendulum")
    tables = Tables.from_machine(StateMachine.load("examples/policies/pendulum_authors.json"))
    prop = AffinePropagator(model, tables, Perturbation(), Bounds(10, 300, 300, model.dt))
    box = Box.from_ranges({"mass": (2.0, 2.0), "theta0": (3.13, 3.15), "theta_dot0": (-0.01, 0.01)})
    z = zonotope_of_box(box, model, prop.param_names)
    balls = box.to_arb()
    state, params = [balls[1], balls[2]], {"mass": balls[0]}
    rng = np.random.default_rng(2)
    points = [[rng.uniform(3.13, 3.15), rng.uniform(-0.01, 0.01)] for _ in range(30)]
    for _ in range(200):
        z = prop._step(z, z.hull(), 0).reduce(3 * z.dim)
        state = model.step(ARB, state, prop._actions[0], params, model.dt)
        points = [model.step(FLOAT, p, list(tables.bias[0]), {"mass": 2.0}, model.dt) for p in points]
    hull = z.hull()
    for p in points:
        assert _inside(p, hull)
    zono_width = hull[1][1] - hull[1][0]
    box_width = float(state[1].rad()) * 2
    assert zono_width < 0.1 * box_width, (zono_width, box_width)


def test_restrict_hull_and_reduce_contain_their_inputs():
    rng = np.random.default_rng(4)
    for _ in range(100):
        n, p, extra = int(rng.integers(2, 5)), int(rng.integers(1, 4)), int(rng.integers(0, 12))
        za = Zonotope(rng.normal(size=n), rng.normal(size=(n, p + extra)) * rng.uniform(0.01, 1), p)
        zb = Zonotope(za.center + rng.normal(size=n) * 0.1, za.gens + rng.normal(size=za.gens.shape) * 0.05, p)
        merged = hull_zonotopes(za, zb)
        reduced = za.reduce(int(rng.integers(0, 4)))
        for point in np.concatenate([_sample(za, rng, 30), _sample(zb, rng, 30)]):
            assert _inside(point, merged.hull())
        for point in _sample(za, rng, 30):
            assert _inside(point, reduced.hull())
        # restriction: points whose initial symbols lie in the sub-box stay inside
        lo = rng.uniform(-1, 0.5, size=p)
        hi = np.minimum(1.0, lo + rng.uniform(0, 1, size=p))
        sub = list(zip(lo.tolist(), hi.tolist()))
        restricted = za.restrict(sub)
        eps = rng.uniform(-1, 1, size=(40, za.gens.shape[1]))
        eps[:, :p] = rng.uniform(lo, hi, size=(40, p))
        for point in za.center + eps @ za.gens.T:
            assert _inside(point, restricted.hull())
            assert _inside(point, za.hull(sub))


def _simulate(model, tables, point, names, noise, bounds, check_goal, adversary=None):
    values = dict(zip(names, point))
    params = {n: values[n] for n in model.param_names}
    state = model.initial_state(FLOAT, {n: values[n] for n in model.init_names}, params)
    return run_python(model, tables, state, params, noise, None, bounds, check_goal, adversary)


def test_affine_prover_alone_never_proves_a_box_some_adversary_breaks():
    from nsrl.verify.falsify import Falsifier

    env, model = install()
    rng = random.Random(2026)
    proved = 0
    for case in range(150):
        machine = random_machine(rng)
        tables = Tables.from_machine(machine)
        delta = rng.choice((0.0, 0.05, 0.15))
        disturbance = rng.choice((0.0, 0.0, 0.2))
        perturbation = Perturbation(delta, disturbance)
        bounds = Bounds(rng.choice((3, 6)), 30, 12, 0.1)
        check_goal = rng.random() < 0.5
        box = Box.from_ranges(box_ranges(rng))
        prop = AffinePropagator(model, tables, perturbation, bounds, check_goal,
                                Limits(max_symbolic_states=rng.choice((2, 16)), shave_iterations=3))
        prop.merge = rng.random() < 0.3  # the optional merging (Girard's hull) too
        result = prop.run(box)
        if result.status != PROVED:
            continue
        proved += 1
        falsifier = Falsifier(model, tables, perturbation, bounds, box.names, check_goal, seed=case)
        points = np.array([box.center] + box.corners()
                          + [tuple(rng.uniform(lo, hi) for lo, hi in zip(box.low, box.high)) for _ in range(4)])
        candidates, _ = falsifier.search(points, falsifier.fixed_strategies(limit=64), mixed=8)
        assert not candidates, f"case {case}: proved, but {candidates[0].point} is broken\n{machine.to_json()}"
        w = perturbation.step_disturbance(bounds.dt)
        for point in points[:6]:
            for _ in range(4):
                noise = random_perturbation_sequence(rng, bounds.max_steps, model.feature_dim, delta)
                dist = random_perturbation_sequence(rng, bounds.max_steps, model.state_dim, w) if w else None
                values = dict(zip(box.names, point))
                params = {n: values[n] for n in model.param_names}
                state = model.initial_state(FLOAT, {n: values[n] for n in model.init_names}, params)
                trace = run_python(model, tables, state, params, noise, dist, bounds, check_goal)
                assert trace.violation == NONE, f"case {case}: proved, but {tuple(point)} violates"
                if result.complete:
                    assert trace.stop in (1, 2), f"case {case}: proved with goal, but the run did not end there"
    assert proved > 30, proved


def test_affine_enclosure_proves_the_pendulum_swing_up_where_boxes_cannot(tmp_path, capsys):
    import json

    from nsrl.cli import main

    model = model_for("pendulum")
    machine = StateMachine.load("examples/policies/pendulum_authors.json")
    box = Box.from_ranges({"mass": (2.0, 2.0), "theta0": (3.141, 3.143), "theta_dot0": (-0.001, 0.001)})
    tables = Tables.from_machine(machine)
    bounds = Bounds(100, 10000, 200, model.dt)
    assert Propagator(model, tables, Perturbation(), bounds).run(box).status != PROVED
    out = tmp_path / "r.json"
    rc = main(["verify", "examples/policies/pendulum_authors.json", "--param", "mass=2:2", "--box",
               "theta0=3.141:3.143", "--box", "theta_dot0=-0.001:0.001", "--enclosure", "affine",
               "--time-limit", "30", "--max-depth", "2", "--counterexamples", "0", "--quiet", "--json", str(out)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "safe with goal 100.0%" in text and "affine enclosure" in text, text
    report = json.loads(out.read_text())
    assert report["settings"]["enclosure"] == "affine" and report["answer"] == SAFE
    rng = random.Random(0)
    for _ in range(20):
        point = tuple(rng.uniform(lo, hi) for lo, hi in zip(box.low, box.high))
        trace = _simulate(model, tables, point, box.names, [], bounds, True)
        assert trace.violation == NONE and trace.stop == 1
