"""Mountain car with engine-power generalization (thesis §6.1, Fig. 6-5, Fig. 6-22;
reference §3.7).

Gymnasium's ``MountainCarContinuous-v0`` dynamics with the engine power as an episode
parameter and an integration step ``dt`` (the base step is 1, Gymnasium's). The car starts
near the valley bottom and must reach x ≥ 0.45; its engine is too weak to climb directly,
so it has to rock back and forth. Synthesis-environment power ranges: training [5, 10]·1e-4,
test [3, 5]·1e-4 (reference §3.7, §8 item 3; the thesis' Fig. 6-1 lists the RL baseline's
training range [5, 15]·1e-4). Raw action ``a`` gives force F = a/5 (no clipping, as in the
authors' code: a ∈ [−5, 5] gives F ∈ [−1, 1]).
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import jax.numpy as jnp

from nsrl.envs.base import Array, Env, EvalCaps, LearnDefaults, Params

MIN_POSITION = -1.2
MAX_POSITION = 0.6
MAX_SPEED = 0.07
GOAL_POSITION = 0.45
GOAL_WEIGHT = 5.0
HILL = 0.0025  # gravity term 0.0025·cos(3x)
FORCE_SCALE = 0.2  # F = a/5
START_POSITION = -0.6
POSITION_NOISE = 0.04
VELOCITY_NOISE = 0.004


class MountainCar(Env):
    """State (x, v); parameter ``power``; raw action ``a`` (F = a/5)."""

    name = "mountain_car"
    gym_id = "nsrl/MountainCar-v0"
    state_names = ("x", "v")
    feature_names = ("10x", "100v")
    action_names = ("force",)
    dt = 1.0
    max_dt = 0.1 / 0.1  # dt_scale 0.1
    infinite = False
    splits: Mapping[str, Mapping[str, tuple[float, float]]] = {
        "train": {"power": (5e-4, 10e-4)},
        "test": {"power": (3e-4, 5e-4)},
    }
    # 20 mode switches, 100 steps · test_dt_scale 2 per mode; they bind before the authors'
    # 50000-step cap.
    caps = EvalCaps(max_switches=20, steps_per_mode=200, max_steps=50_000)
    # Depth-1 guards first, as the authors' (reference §3.9), then depth 2 if no depth-1
    # student solves every validation episode. When a seed's teachers turn from the right
    # push to the left one while the car still moves right, the left segment starts with
    # v > 0, so no depth-1 velocity guard can end it at the turn: with depth 1 alone, seeds
    # 2–5 of 0–5 learned no student with training success above 0.53 in 20 iterations
    # (session 11). Depth 2 fits every seed, but on seeds 1 and 3 it learned a conjunction
    # with a position that the weakest test engines do not reach (test 0.953 and 0.972),
    # where depth 1 learns a velocity switch (BENCHMARKS.md, issue 4, session 13).
    # Before refinement, up to two guard rewrites that lower the closed-loop loss on training
    # episodes (nsrl.learn.guard_search). The loop's guards can switch on a position that the
    # strong training engines reach and the weak test engines do not: held-out seeds 6–8
    # learned `m1 → m0 if 10x ≤ -10.19` (-9.89, -9.66), push right again only high up the
    # left slope, and scored 0.729, 0.301 and 0.244 at test. The search replaces that guard
    # with one on the velocity (seed 3's depth-2 position conjunction moves too), and seeds
    # 0–11 reach 0.997 or more (BENCHMARKS.md, issue 4, session 20).
    learn_defaults = LearnDefaults(
        num_modes=2, num_segments=6, steps_per_segment=50, guard_depth=1, time_weight=0.001,
        budget=(("fallback_guard_atoms", 2), ("refine.guard_search_rounds", 2)),
    )

    def init(self, key: Array, params: Params) -> Array:
        kx, kv = jax.random.split(key)
        x = START_POSITION + jax.random.uniform(kx, (), minval=-POSITION_NOISE, maxval=POSITION_NOISE)
        v = jax.random.uniform(kv, (), minval=-VELOCITY_NOISE, maxval=VELOCITY_NOISE)
        return jnp.stack([x, v])

    def step(self, state: Array, action: Array, params: Params, dt: Array | float | None = None) -> Array:
        dt = self.dt if dt is None else dt
        x, v = state[0], state[1]
        force = FORCE_SCALE * action[0]
        v = jnp.clip(v + (force * params["power"] - HILL * jnp.cos(3 * x)) * dt, -MAX_SPEED, MAX_SPEED)
        x = jnp.clip(x + v * dt, MIN_POSITION, MAX_POSITION)
        v = jnp.where((x <= MIN_POSITION) & (v < 0), 0.0, v)  # inelastic left wall
        return jnp.stack([x, v])

    def features(self, state: Array, params: Params) -> Array:
        return jnp.stack([10.0 * state[0], 100.0 * state[1]])

    def safety_error(self, state: Array, params: Params) -> Array:
        return jnp.zeros((), state.dtype)  # no safety property

    def goal_error_components(self, state: Array, params: Params) -> Array:
        return (GOAL_WEIGHT * jax.nn.relu(GOAL_POSITION - state[0]))[None]
