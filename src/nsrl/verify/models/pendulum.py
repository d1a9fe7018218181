"""Verification model of the pendulum swing-up (reference §3.4), restating ``nsrl.envs.pendulum``.

Explicit Euler with the *old* angular velocity for the angle, no velocity clip, torque
``0.4·a`` clipped to ±2; no safety constraint, goal ``|wrap(θ)| ≤ 0.05``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from nsrl.envs import pendulum as sim
from nsrl.verify.models.base import VerificationModel
from nsrl.verify.numbers import Number


class PendulumModel(VerificationModel):
    env_name = "pendulum"
    state_names = ("theta", "theta_dot")
    feature_names = ("theta", "theta_dot")
    action_names = ("torque",)
    param_names = ("mass",)
    init_names = ("theta0", "theta_dot0")
    dt = sim.Pendulum.dt
    state_scale = (1.0, 1.0)

    def init_ranges(self) -> dict[str, tuple[float, float]]:
        return {"theta0": (math.pi - sim.INIT_NOISE, math.pi + sim.INIT_NOISE),
                "theta_dot0": (-sim.INIT_NOISE, sim.INIT_NOISE)}

    def initial_state(self, ops, init: Mapping[str, Number], params: Mapping[str, Number]) -> list[Number]:
        return [init["theta0"], init["theta_dot0"]]

    def step(self, ops, state: Sequence[Number], action: Sequence[Number],
             params: Mapping[str, Number], dt: float) -> list[Number]:
        theta, theta_dot = state
        torque = ops.clip(sim.TORQUE_SCALE * action[0], -sim.MAX_TORQUE, sim.MAX_TORQUE)
        accel = (-3.0 * sim.GRAVITY / (2.0 * sim.LENGTH) * ops.sin(theta + math.pi)
                 + 3.0 / (params["mass"] * sim.LENGTH**2) * torque)
        return [theta + theta_dot * dt, theta_dot + accel * dt]

    def features(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> list[Number]:
        return [state[0], state[1]]

    def goal_components(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> list[Number]:
        return [ops.relu(ops.abs_wrapped(state[0], 2.0 * math.pi) - sim.GOAL_TOL)]
