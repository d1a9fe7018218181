"""Acrobot swing-up with mass generalization (thesis §6.1, Fig. 6-5, Fig. 6-21; reference §3.6).

Two links of length 1 hang down from a fixed pivot; only the joint between them is actuated.
The goal is to raise the tip to height ≥ 1 above the pivot. Gymnasium's ``Acrobot-v1``
"book" dynamics integrated with one RK4 step per control step, angles wrapped to [−π, π],
velocities clipped to 4π and 9π. Unlike Gymnasium, each link's moment of inertia scales with
its mass, I_i = 1.0·m_i (reference §3.6). The link masses are episode parameters, drawn
independently: training [0.2, 0.5], test [0.5, 2]. Raw action ``a`` gives torque τ = a/5
(no clipping, as in the authors' code: a ∈ [−5, 5] gives τ ∈ [−1, 1]).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import jax
import jax.numpy as jnp

from nsrl.envs.base import Array, Env, EvalCaps, LearnDefaults, Params

GRAVITY = 9.8
LINK_LENGTH_1 = 1.0
LINK_COM_1 = 0.5
LINK_COM_2 = 0.5
INERTIA_PER_MASS = 1.0  # I_i = 1.0·m_i
MAX_VEL_1 = 4.0 * math.pi
MAX_VEL_2 = 9.0 * math.pi
TORQUE_SCALE = 0.2  # τ = a/5
GOAL_HEIGHT = 1.0
INIT_NOISE = 0.04


def wrap_angle(theta: Array) -> Array:
    """``theta`` wrapped into [−π, π] by whole turns, as Gymnasium's ``wrap``."""
    turn = 2.0 * math.pi
    down = jnp.ceil((theta - math.pi) / turn)  # turns to remove above π
    up = jnp.ceil((-math.pi - theta) / turn)  # turns to add below −π
    return jnp.where(theta > math.pi, theta - down * turn, jnp.where(theta < -math.pi, theta + up * turn, theta))


def derivatives(state: Array, torque: Array, m1: Array, m2: Array) -> Array:
    """Time derivative of (θ1, θ2, θ̇1, θ̇2): the "book" equations of Gymnasium's Acrobot."""
    theta1, theta2, dtheta1, dtheta2 = state[0], state[1], state[2], state[3]
    l1, lc1, lc2 = LINK_LENGTH_1, LINK_COM_1, LINK_COM_2
    i1, i2 = INERTIA_PER_MASS * m1, INERTIA_PER_MASS * m2
    d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * jnp.cos(theta2)) + i1 + i2
    d2 = m2 * (lc2**2 + l1 * lc2 * jnp.cos(theta2)) + i2
    phi2 = m2 * lc2 * GRAVITY * jnp.cos(theta1 + theta2 - math.pi / 2.0)
    phi1 = (
        -m2 * l1 * lc2 * dtheta2**2 * jnp.sin(theta2)
        - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * jnp.sin(theta2)
        + (m1 * lc1 + m2 * l1) * GRAVITY * jnp.cos(theta1 - math.pi / 2)
        + phi2
    )
    ddtheta2 = (torque + d2 / d1 * phi1 - m2 * l1 * lc2 * dtheta1**2 * jnp.sin(theta2) - phi2) / (
        m2 * lc2**2 + i2 - d2**2 / d1
    )
    ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
    return jnp.stack([dtheta1, dtheta2, ddtheta1, ddtheta2])


class Acrobot(Env):
    """State (θ1, θ2, θ̇1, θ̇2); parameters ``m1``, ``m2``; raw action ``a`` (τ = a/5)."""

    name = "acrobot"
    gym_id = "nsrl/Acrobot-v0"
    state_names = ("theta1", "theta2", "theta1_dot", "theta2_dot")
    #: 5θ1, 5θ2, cos θ1 + cos(θ1 + θ2) (minus the tip height), θ̇1, θ̇2
    feature_names = ("5theta1", "5theta2", "cos_sum", "theta1_dot", "theta2_dot")
    action_names = ("torque",)
    dt = 0.05
    max_dt = 0.1  # dt_scale 1
    infinite = False
    splits: Mapping[str, Mapping[str, tuple[float, float]]] = {
        "train": {"m1": (0.2, 0.5), "m2": (0.2, 0.5)},
        "test": {"m1": (0.5, 2.0), "m2": (0.5, 2.0)},
    }
    # 50 mode switches, 50 steps · test_dt_scale 2 per mode; the switch and mode caps bind
    # long before the authors' 50000-step cap.
    caps = EvalCaps(max_switches=50, steps_per_mode=100, max_steps=50_000)
    # Guards read the joint velocities only, and the best of four learning runs is kept.
    # The elbow's torque adds energy when it has the sign of the swing's velocity, so a
    # switch on the velocities follows the swing's phase at any amplitude, while an angle
    # threshold is an amplitude that heavy links reach late. Whether a machine generalizes
    # still depends on its run's seed, with either guards; on held-out seeds 20–29 the best
    # of four velocity runs met the test target on 6 seeds, the single run on all features on
    # 1 (mean 0.972 against 0.928; BENCHMARKS.md, issue 4, session 18).
    learn_defaults = LearnDefaults(
        num_modes=2, num_segments=8, steps_per_segment=20, guard_depth=2, time_weight=0.01,
        budget=(("guard_features", ("theta1_dot", "theta2_dot")), ("best_of", 4)),
    )

    def init(self, key: Array, params: Params) -> Array:
        return jax.random.uniform(key, (4,), minval=-INIT_NOISE, maxval=INIT_NOISE)

    def step(self, state: Array, action: Array, params: Params, dt: Array | float | None = None) -> Array:
        dt = self.dt if dt is None else dt
        torque = TORQUE_SCALE * action[0]

        def f(s: Array) -> Array:
            return derivatives(s, torque, params["m1"], params["m2"])

        k1 = f(state)
        k2 = f(state + dt / 2.0 * k1)
        k3 = f(state + dt / 2.0 * k2)
        k4 = f(state + dt * k3)
        new = state + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return jnp.stack([
            wrap_angle(new[0]),
            wrap_angle(new[1]),
            jnp.clip(new[2], -MAX_VEL_1, MAX_VEL_1),
            jnp.clip(new[3], -MAX_VEL_2, MAX_VEL_2),
        ])

    def features(self, state: Array, params: Params) -> Array:
        theta1, theta2 = state[0], state[1]
        cos_sum = jnp.cos(theta1) + jnp.cos(theta1 + theta2)
        return jnp.stack([5.0 * theta1, 5.0 * theta2, cos_sum, state[2], state[3]])

    def safety_error(self, state: Array, params: Params) -> Array:
        return jnp.zeros((), state.dtype)  # no safety property

    def goal_error_components(self, state: Array, params: Params) -> Array:
        theta1, theta2 = state[0], state[1]
        height = -jnp.cos(theta1) - jnp.cos(theta1 + theta2)
        return jax.nn.relu(GOAL_HEIGHT - height)[None]
