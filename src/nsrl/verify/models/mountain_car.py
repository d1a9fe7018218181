"""Verification model of the mountain car (reference §3.7), restating ``nsrl.envs.mountain_car``.

Velocity update with the engine power as a parameter and clipping to ±0.07, position
update with clipping to [−1.2, 0.6], and the inelastic left wall; no safety constraint,
goal ``x ≥ 0.45`` (error ``5·relu(0.45 − x)``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from nsrl.envs import mountain_car as sim
from nsrl.verify.models.base import VerificationModel
from nsrl.verify.numbers import Number


class MountainCarModel(VerificationModel):
    env_name = "mountain_car"
    state_names = ("x", "v")
    feature_names = ("10x", "100v")
    action_names = ("force",)
    param_names = ("power",)
    init_names = ("x0", "v0")
    dt = sim.MountainCar.dt
    state_scale = (0.1, 0.01)  # the features' scales

    def init_ranges(self) -> dict[str, tuple[float, float]]:
        return {"x0": (sim.START_POSITION - sim.POSITION_NOISE, sim.START_POSITION + sim.POSITION_NOISE),
                "v0": (-sim.VELOCITY_NOISE, sim.VELOCITY_NOISE)}

    def initial_state(self, ops, init: Mapping[str, Number], params: Mapping[str, Number]) -> list[Number]:
        return [init["x0"], init["v0"]]

    def step(self, ops, state: Sequence[Number], action: Sequence[Number],
             params: Mapping[str, Number], dt: float) -> list[Number]:
        x, v = state
        force = sim.FORCE_SCALE * action[0]
        v = ops.clip(v + (force * params["power"] - sim.HILL * ops.cos(3 * x)) * dt, -sim.MAX_SPEED, sim.MAX_SPEED)
        x = ops.clip(x + v * dt, sim.MIN_POSITION, sim.MAX_POSITION)
        # Inelastic left wall: v = 0 where x ≤ −1.2 and v < 0 (at v = 0 both branches agree).
        v = ops.select(ops.minimum(sim.MIN_POSITION - x, -v), 0.0 * v, v)
        return [x, v]

    def features(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> list[Number]:
        return [10.0 * state[0], 100.0 * state[1]]

    def goal_components(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> list[Number]:
        return [sim.GOAL_WEIGHT * ops.relu(sim.GOAL_POSITION - state[0])]
