"""A cheap 2-D environment (a cart on a bumpy track between two walls) and random machines,
for the verifier's property tests.

State (x, v); parameter ``gain``; raw action a: acceleration ``0.2·gain·a − 0.3·sin(3x)``,
explicit Euler with dt = 0.1. Safety: ``|x| ≤ 1``. Goal: ``x ≥ 0.6``.
"""

from __future__ import annotations

import random

import jax.numpy as jnp

from nsrl.envs import register
from nsrl.envs.base import Array, Env, EvalCaps, Params
from nsrl.programs.statemachine import And, Mode, Or, StateMachine, Threshold, Transition
from nsrl.verify.models import register_model
from nsrl.verify.models.base import VerificationModel

DT = 0.1
WALL = 1.0
GOAL_X = 0.6


class ToyEnv(Env):
    name = "verify_toy"
    state_names = ("x", "v")
    feature_names = ("x", "v")
    action_names = ("a",)
    dt = DT
    splits = {"train": {"gain": (0.8, 1.2)}, "test": {"gain": (0.8, 1.2)}}
    caps = EvalCaps(max_switches=6, steps_per_mode=12, max_steps=30)

    def init(self, key: Array, params: Params) -> Array:
        return jnp.zeros(2)

    def step(self, state: Array, action: Array, params: Params, dt=None) -> Array:
        dt = self.dt if dt is None else dt
        x, v = state[0], state[1]
        acc = 0.2 * params["gain"] * jnp.clip(action[0], -5.0, 5.0) - 0.3 * jnp.sin(3.0 * x)
        return jnp.stack([x + v * dt, v + acc * dt])

    def features(self, state: Array, params: Params) -> Array:
        return state

    def safety_error(self, state: Array, params: Params) -> Array:
        return jnp.maximum(state[0] - WALL, 0.0) + jnp.maximum(-WALL - state[0], 0.0)

    def goal_error_components(self, state: Array, params: Params) -> Array:
        return jnp.maximum(GOAL_X - state[0], 0.0)[None]


class ToyModel(VerificationModel):
    env_name = "verify_toy"
    state_names = ("x", "v")
    feature_names = ("x", "v")
    action_names = ("a",)
    param_names = ("gain",)
    init_names = ("x0", "v0")
    dt = DT
    state_scale = (1.0, 1.0)

    def init_ranges(self):
        return {"x0": (-0.05, 0.05), "v0": (-0.05, 0.05)}

    def initial_state(self, ops, init, params):
        return [init["x0"], init["v0"]]

    def step(self, ops, state, action, params, dt):
        x, v = state
        acc = 0.2 * params["gain"] * ops.clip(action[0], -5.0, 5.0) - 0.3 * ops.sin(3.0 * x)
        return [x + v * dt, v + acc * dt]

    def features(self, ops, state, params):
        return [state[0], state[1]]

    def safety_margins(self, ops, state, params):
        return [state[0] - WALL, -WALL - state[0]]

    def goal_components(self, ops, state, params):
        return [ops.relu(GOAL_X - state[0])]


def install() -> tuple[ToyEnv, ToyModel]:
    """Register the toy env and its model (idempotent)."""
    register("verify_toy", ToyEnv)
    register_model("verify_toy", ToyModel)
    from nsrl.envs import make
    from nsrl.verify.models import model_for

    return make("verify_toy"), model_for("verify_toy")


def _atom(rng: random.Random) -> Threshold:
    feature = rng.randrange(2)
    threshold = rng.uniform(-0.8, 0.8) if feature == 0 else rng.uniform(-0.6, 0.6)
    return Threshold(feature, rng.choice(("<=", ">=")), round(threshold, 3))


def random_guard(rng: random.Random):
    roll = rng.random()
    if roll < 0.6:
        return _atom(rng)
    return (And if roll < 0.8 else Or)((_atom(rng), _atom(rng)))


def random_machine(rng: random.Random) -> StateMachine:
    """3 constant modes, random axis-aligned guards (depth ≤ 2), start and end edges.

    Always three modes (some may be unreachable) so that the JAX replays share one compiled shape.
    """
    k = 3
    names = [f"m{i}" for i in range(k)]
    modes = tuple(Mode(n, (round(rng.uniform(-5.0, 5.0), 2),)) for n in names)
    edges = []
    first = rng.choice(names)
    edges.append(Transition("start", first, random_guard(rng)))
    for target in names:
        if target != first and rng.random() < 0.5:
            edges.append(Transition("start", target, random_guard(rng)))
    for source in names:
        for target in names + ["end"]:
            if target != source and rng.random() < (0.5 if target != "end" else 0.3):
                edges.append(Transition(source, target, random_guard(rng)))
    return StateMachine(modes, tuple(edges), ("x", "v"), ("a",), env="verify_toy")


def box_ranges(rng: random.Random) -> dict[str, tuple[float, float]]:
    """A small random initial box."""
    def interval(center: float, half: float) -> tuple[float, float]:
        return (round(center - half, 4), round(center + half, 4))

    return {
        "gain": interval(rng.uniform(0.85, 1.15), rng.choice((0.0, 0.02, 0.05))),
        "x0": interval(rng.uniform(-0.3, 0.3), rng.choice((0.0, 0.01, 0.05))),
        "v0": interval(rng.uniform(-0.3, 0.3), rng.choice((0.01, 0.03))),
    }


def random_perturbation_sequence(rng: random.Random, steps: int, n: int, bound: float) -> list[list[float]]:
    """Admissible noise: uniform, or extreme (±bound), or held constant for a while."""
    style = rng.randrange(3)
    out: list[list[float]] = []
    held = [rng.choice((-bound, bound)) for _ in range(n)]
    for _ in range(steps):
        if style == 0:
            out.append([rng.uniform(-bound, bound) for _ in range(n)])
        elif style == 1:
            out.append([rng.choice((-bound, bound)) for _ in range(n)])
        else:
            if rng.random() < 0.1:
                held = [rng.choice((-bound, bound)) for _ in range(n)]
            out.append(list(held))
    return out


__all__ = ["ToyEnv", "ToyModel", "install", "random_machine", "box_ranges", "random_perturbation_sequence"]
