"""Verification model of the cartpole (reference §3.5), restating ``nsrl.envs.cartpole``.

Gymnasium's cart-pole equations with explicit Euler, force ``2a`` clipped to ±10 N, half
pole length, required duration and angle limit as parameters, time as the last state
component; safety ``|θ| ≤ angle_limit`` (0.21 in both splits); goal error = time still to
survive.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from nsrl.envs import cartpole as sim
from nsrl.verify.models.base import VerificationModel
from nsrl.verify.numbers import Number


class CartpoleModel(VerificationModel):
    env_name = "cartpole"
    state_names = ("x", "v", "theta", "omega", "time")
    feature_names = ("x", "v", "10theta", "5omega")
    action_names = ("force",)
    param_names = ("length", "duration", "angle_limit")
    init_names = ("x0", "v0", "theta0", "omega0")
    dt = sim.Cartpole.dt
    state_scale = (1.0, 1.0, 0.1, 0.2, 1.0)  # the features' scales

    def init_ranges(self) -> dict[str, tuple[float, float]]:
        n = sim.INIT_NOISE
        return {"x0": (-n, n), "v0": (-n, n), "theta0": (-n, n), "omega0": (-n, n)}

    def initial_state(self, ops, init: Mapping[str, Number], params: Mapping[str, Number]) -> list[Number]:
        return [init["x0"], init["v0"], init["theta0"], init["omega0"], ops.const(0.0)]

    def step(self, ops, state: Sequence[Number], action: Sequence[Number],
             params: Mapping[str, Number], dt: float) -> list[Number]:
        x, v, theta, omega, time = state
        length = params["length"]
        force = ops.clip(sim.FORCE_SCALE * action[0], -sim.MAX_FORCE, sim.MAX_FORCE)
        cos, sin = ops.cos(theta), ops.sin(theta)
        temp = (force + sim.POLE_MASS * length * ops.sqr(omega) * sin) / sim.TOTAL_MASS
        theta_acc = (sim.GRAVITY * sin - cos * temp) / (
            length * (4.0 / 3.0 - sim.POLE_MASS * ops.sqr(cos) / sim.TOTAL_MASS))
        x_acc = temp - sim.POLE_MASS * length * theta_acc * cos / sim.TOTAL_MASS
        return [x + v * dt, v + x_acc * dt, theta + omega * dt, omega + theta_acc * dt, time + dt]

    def features(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> list[Number]:
        return [state[0], state[1], 10.0 * state[2], 5.0 * state[3]]

    def safety_margins(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> list[Number]:
        return [ops.abs(state[2]) - params["angle_limit"]]

    def goal_components(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> list[Number]:
        return [ops.relu(params["duration"] - state[4])]
