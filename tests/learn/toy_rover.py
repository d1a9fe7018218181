"""A toy task whose right state machine is known, for testing the learner end to end.

A rover on a line must drive a distance ``D``; its battery (capacity 1) empties by one unit
per unit driven and refills at 2.5 units/s while it stands still. Raw action ``a``: driving
speed ``max(a, 0)``, charging rate ``0.5·max(-a, 0)``. Driving on an empty battery is unsafe.
Training distances need one or two recharges; test distances need four to six, so only a
machine that recharges *because the battery is low* — not because of where it is —
generalizes:

    drive (a = 5) → charge (a = −5)  if  e ≤ 0+
    charge → drive                   if  e ≥ 1−
    drive → end                      if  g ≤ 0       (g = D − x)

Features: the remaining distance ``g``, the battery ``e`` and, as a distractor, ``x``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nsrl.envs.base import Array, Env, EvalCaps, LearnDefaults, Params

CHARGE_RATE = 0.5  # per unit of raw action: at most 2.5 /s


class Rover(Env):
    name = "toy_rover"
    state_names = ("x", "e")
    feature_names = ("g", "e", "x")
    action_names = ("drive",)
    dt = 0.02
    max_dt = 0.05
    splits = {"train": {"D": (1.5, 2.5)}, "test": {"D": (4.5, 5.5)}}
    caps = EvalCaps(max_switches=20, steps_per_mode=60, max_steps=2000)
    learn_defaults = LearnDefaults(num_modes=2, num_segments=6, steps_per_segment=20, guard_depth=1,
                                   time_weight=0.01)

    def init(self, key: Array, params: Params) -> Array:
        del key
        return jnp.stack([jnp.zeros_like(params["D"]), jnp.ones_like(params["D"])])

    def step(self, state: Array, action: Array, params: Params, dt: Array | float | None = None) -> Array:
        dt = self.dt if dt is None else dt
        speed = jax.nn.relu(action[0])
        charge = CHARGE_RATE * jax.nn.relu(-action[0])
        x = state[0] + speed * dt
        e = jnp.minimum(state[1] + (charge - speed) * dt, 1.0)
        return jnp.stack([x, e])

    def features(self, state: Array, params: Params) -> Array:
        return jnp.stack([params["D"] - state[0], state[1], state[0]])

    def safety_error(self, state: Array, params: Params) -> Array:
        return jax.nn.relu(-state[1])

    def goal_error_components(self, state: Array, params: Params) -> Array:
        return jax.nn.relu(params["D"] - state[0])[None]
