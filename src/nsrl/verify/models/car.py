"""Verification model of the car (thesis Fig. 1-1, reference §3.1), restating ``nsrl.envs.car``.

Every formula follows :class:`nsrl.envs.car.Car` operation for operation, with the
constants imported from that module: kinematic bicycle with explicit Euler steps, the
clearance features ``d1``/``d2``, safety circles against the two faces of each parked car
that count, and road boundaries.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from nsrl.envs import car as sim
from nsrl.verify.models.base import VerificationModel
from nsrl.verify.numbers import Number

_ALONG = (sim.HALF_LENGTH, sim.HALF_LENGTH, -sim.HALF_LENGTH, -sim.HALF_LENGTH)
_ACROSS = (sim.HALF_WIDTH, -sim.HALF_WIDTH, -sim.HALF_WIDTH, sim.HALF_WIDTH)
_OFFSETS = (0.0, sim.CIRCLE_OFFSET, -sim.CIRCLE_OFFSET)


class CarModel(VerificationModel):
    env_name = "car"
    state_names = ("x", "y", "theta")
    feature_names = ("x", "y", "5theta", "d1", "d2")
    action_names = ("v", "w")
    param_names = ("d",)
    init_names = ("x0", "theta0")
    dt = sim.Car.dt
    state_scale = (1.0, 1.0, 1.0)

    def init_ranges(self) -> dict[str, tuple[float, float]]:
        return {
            "x0": (sim.LANE_X - sim.INIT_NOISE, sim.LANE_X + sim.INIT_NOISE),
            "theta0": (sim.GOAL_HEADING - sim.INIT_NOISE, sim.GOAL_HEADING + sim.INIT_NOISE),
        }

    def initial_state(self, ops, init: Mapping[str, Number], params: Mapping[str, Number]) -> list[Number]:
        return [init["x0"], ops.const(sim.START_Y), init["theta0"]]

    def step(self, ops, state: Sequence[Number], action: Sequence[Number],
             params: Mapping[str, Number], dt: float) -> list[Number]:
        x, y, theta = state
        v = ops.clip(action[0], -sim.MAX_SPEED, sim.MAX_SPEED)
        steer = ops.clip(action[1] / 10.0, -sim.MAX_STEER, sim.MAX_STEER)
        beta = ops.atan(0.5 * ops.tan(steer))
        heading = theta + beta
        return [
            x + v * ops.cos(heading) * dt,
            y + v * ops.sin(heading) * dt,
            theta + v / sim.HALF_LENGTH * ops.sin(beta) * dt,
        ]

    @staticmethod
    def _corners(ops, x: Number, y: Number, c: Number, s: Number) -> list[tuple[Number, Number]]:
        # nsrl.envs.car.vertices: front-right first, clockwise
        return [(x + a * c + b * s, y + a * s - b * c) for a, b in zip(_ALONG, _ACROSS)]

    def features(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> list[Number]:
        x, y, theta = state
        return self._features(ops, x, y, theta, params["d"], self._corners(ops, x, y, ops.cos(theta), ops.sin(theta)))

    @staticmethod
    def _features(ops, x: Number, y: Number, theta: Number, d: Number,
                  corners: list[tuple[Number, Number]]) -> list[Number]:
        front = back = None
        for vx, vy in corners:
            beside = sim.LANE_INNER_X - vx
            f = ops.maximum(d - sim.HALF_LENGTH - vy, beside)
            b = ops.maximum(vy - sim.HALF_LENGTH, beside)
            front = f if front is None else ops.minimum(front, f)
            back = b if back is None else ops.minimum(back, b)
        return [x, y, 5.0 * theta, front, back]

    def safety_margins(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> list[Number]:
        x, y, theta = state
        c, s = ops.cos(theta), ops.sin(theta)
        return self._margins(ops, x, y, c, s, params["d"], self._corners(ops, x, y, c, s))

    def observe(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> tuple[list[Number], list[Number]]:
        x, y, theta = state
        c, s = ops.cos(theta), ops.sin(theta)
        corners = self._corners(ops, x, y, c, s)
        return (self._features(ops, x, y, theta, params["d"], corners),
                self._margins(ops, x, y, c, s, params["d"], corners))

    @staticmethod
    def _margins(ops, x: Number, y: Number, c: Number, s: Number, d: Number,
                 corners: list[tuple[Number, Number]]) -> list[Number]:
        circles = [(x + o * c, y + o * s, sim.BIG_CIRCLE_RADIUS) for o in _OFFSETS]
        circles += [(vx, vy, sim.CORNER_RADIUS) for vx, vy in corners]
        margins: list[Number] = []
        for cx, cy, r in circles:
            left = sim.LANE_INNER_X - cx - r
            top = cy - sim.HALF_LENGTH - r  # back car: left and top faces count
            margins.append(-ops.maximum(left, top))
        for cx, cy, r in circles:
            left = sim.LANE_INNER_X - cx - r
            bottom = (d - sim.HALF_LENGTH) - cy - r  # front car: left and bottom faces count
            margins.append(-ops.maximum(left, bottom))
        right_most = left_most = corners[0][0]
        for vx, _ in corners[1:]:
            right_most = ops.maximum(right_most, vx)
            left_most = ops.minimum(left_most, vx)
        margins.append(right_most - sim.ROAD_RIGHT)
        margins.append(sim.ROAD_LEFT - left_most)
        return margins

    def goal_components(self, ops, state: Sequence[Number], params: Mapping[str, Number]) -> list[Number]:
        x, _, theta = state
        return [
            ops.relu(x - sim.GOAL_X),
            5.0 * ops.relu(ops.abs(theta - sim.GOAL_HEADING) - sim.HEADING_TOL),
        ]
