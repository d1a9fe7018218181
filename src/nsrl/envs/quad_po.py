"""QuadPO: the quadcopter of :mod:`nsrl.envs.quad` that sees only its position, in a fixed
zig-zag tunnel (thesis §6.1, Fig. 6-2 right, Fig. 6-18; reference §3.3).

Dynamics, actions, safety, goal and the finite-train / infinite-test convention are those of
:class:`nsrl.envs.quad.TunnelQuad`. The tunnel is deterministic: floor and ceiling start at
(1, 5), move by ±0.8 per segment and turn when the floor reaches 0.5 or the ceiling 10, so the
floor zig-zags between 0.2 and 6.6 and the ceiling between 4.2 and 10.6. The policy sees only
``x/5`` and ``y`` and has to rely on the periodic structure. Training tunnels have 60
segments, test tunnels 120 (61.5 s survival).

Naming: this is the paper's "QuadPO" (the authors' RL code calls it "Quad"; reference §8,
item 10).
"""

from __future__ import annotations

from collections.abc import Mapping

import jax.numpy as jnp

from nsrl.envs.base import Array, EvalCaps, LearnDefaults, Params
from nsrl.envs.quad import MAX_SEGMENTS, X, Y, TunnelQuad, zigzag

TURN_LOW = 0.5
TURN_HIGH = 10.0
# The authors' objective for QuadPO measures the tunnel centre over [x, x + 2].
CENTRE_WINDOW = 2.0


class QuadPO(TunnelQuad):
    """Position-only quadcopter in a fixed zig-zag tunnel (the paper's "QuadPO")."""

    name = "quad_po"
    gym_id = "nsrl/QuadPO-v0"
    feature_names = ("0.2x", "y")
    splits: Mapping[str, Mapping[str, tuple[float, float]]] = {
        "train": {"segments": (60.0, 60.0), "infinite": (0.0, 0.0), "clearance": (0.0, 0.0)},
        "test": {"segments": (120.0, 120.0), "infinite": (1.0, 1.0), "clearance": (0.0, 0.0)},
    }
    # 50 mode switches, 100 steps · test_dt_scale 2 per mode, the authors' 5000-step cap
    # (the 61.5 s test survival takes 1230 steps).
    caps = EvalCaps(max_switches=50, steps_per_mode=200, max_steps=5000)
    learn_defaults = LearnDefaults(
        num_modes=2, num_segments=10, steps_per_segment=50, guard_depth=1, time_weight=0.001,
        # After refinement, the learned climb/descend loop is unrolled once and split in two
        # by a feature where the first descent ends (nsrl.learn.loop_split): the copter cannot
        # sense its forward speed vx, so one loop's period, fixed in time, drifts from the
        # tunnel's, fixed in x, over the 120 test segments; where the first pass ends tells the
        # speed, and each of the two loops is tuned to its half of the range. Refinement and
        # the split are scored with a clearance of 0.75 to floor and ceiling (the test keeps
        # none): over the 60 training segments the drift is half the test's and nearly every
        # machine survives it, while the clearance shows which ones keep away from the walls.
        # Test success on seeds 0–5: 0.982–0.995 (0.968 on seed 4), against 0.618–0.740 before;
        # a second round of block tuning gave the same (mean 0.985 both) at twice the cost
        # (BENCHMARKS.md, issue 4, session 21).
        budget=(("refine.learn_params", (("clearance", 0.75),)), ("refine.loop_split_rounds", 1)),
    )
    centre_window = CENTRE_WINDOW

    def tunnel(self, key: Array) -> tuple[Array, Array]:
        del key  # deterministic
        dtype = jnp.zeros(()).dtype
        low = jnp.full((MAX_SEGMENTS,), TURN_LOW, dtype)
        high = jnp.full((MAX_SEGMENTS,), TURN_HIGH, dtype)
        return zigzag(low[0], high[0], low, high)

    def features(self, state: Array, params: Params) -> Array:
        return jnp.stack([state[X] / 5.0, state[Y]])
