"""Formation flying (thesis §7.4): groups of agents fly from start boxes to goal boxes.

Shared by ``random-cross`` and ``random-grid``. Each agent has a labelled goal ``g_i``;
its node observation is ``g_i − x_i`` and its action is a velocity, norm-clipped to 2.
The per-step loss, evaluated at the state after the step (reference §2.4), is

    L_t = Σ_i ‖x_i − g_i‖ + C_intra + C_inter,

a sum over agents with no normalisation. ``C_intra`` is a ramp penalty (p = 5, d_c = 0.1)
over unordered pairs within a group; ``C_inter`` is the original code's hidden default
(p = 25, d_c = 2.0) over unordered pairs from different groups. The inter-group term is
active below 4 units and dominates how groups cross each other, so it is reproduced
exactly. Relational observations carry Gaussian noise with σ = 0.05.
"""

from __future__ import annotations

import jax.numpy as jnp

from nsrl.envs.base import Array, Params
from nsrl.envs.multiagent.base import (
    MultiAgentEnv,
    pairwise_distances,
    ramp_penalty,
    safe_norm,
)

AGENTS_PER_GROUP = 10
#: half-width of every start and goal box: 10 agents / box_width_ratio 8 (reference §2.2)
BOX_HALF_WIDTH = 1.25
MIN_SPACING = 0.5
INTRA_PENALTY = 5.0
INTRA_DISTANCE = 0.1
INTER_PENALTY = 25.0
INTER_DISTANCE = 2.0
NOISE_STD = 0.05


class FormationEnv(MultiAgentEnv):
    """Common dynamics, observations and loss of the formation tasks."""

    node_dim = 2
    action_dim = 2
    horizon = 200
    noise_std = NOISE_STD
    per_agent_params = ("start", "goals", "group", "agent_mask")

    def velocity(self, state: Array, action: Array, params: Params) -> Array:
        return action

    def node_observation(self, state: Array, params: Params) -> Array:
        return params["goals"] - state

    def loss_components(self, state: Array, action: Array, next_state: Array,
                        params: Params) -> dict[str, Array]:
        mask = params["agent_mask"]
        group = params["group"]
        distance = jnp.sum(jnp.where(mask, safe_norm(next_state - params["goals"]), 0.0))
        gaps = pairwise_distances(next_state)
        n = mask.shape[0]
        pair = mask[:, None] & mask[None, :] & ~jnp.eye(n, dtype=bool)
        same_group = group[:, None] == group[None, :]
        # Each unordered pair appears twice in the (N, N) matrix: halve the sums.
        intra = 0.5 * jnp.sum(jnp.where(pair & same_group,
                                        ramp_penalty(gaps, INTRA_PENALTY, INTRA_DISTANCE), 0.0))
        inter = 0.5 * jnp.sum(jnp.where(pair & ~same_group,
                                        ramp_penalty(gaps, INTER_PENALTY, INTER_DISTANCE), 0.0))
        return {"distance": distance, "intra_collision": intra, "inter_collision": inter}
