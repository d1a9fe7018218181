"""``unlabeled-goals`` (thesis §7.4, Fig. 7-1; reference §2.5): cover unassigned goals.

Ten agents start in a 4 × 4 square at the origin (at least 1 apart) and ten goals lie in a
16 × 16 square (at least 2 apart). No agent is told which goal is its own: they must agree
by communicating. Agent ``i`` observes its position and the ten vectors ``g_k − x_i``,
listed nearest first in the order of distance at the start of the episode (kept for the
whole episode). Relational observations ``x_j − x_i`` are noise-free.

The action is ten logits; ``p_i = softmax(logits)`` are weights over goals and the agent
moves along the ``p``-weighted sum of unit directions to the goals, scaled by the speed
limit (then norm-clipped to 2). The per-step loss is ``−Σ_k max_i p_ik``, so ``10 + L_t``
is a soft count of uncovered goals (thesis Fig. 7-2c; no communication: 4.13).

As in the original code, the logits index goals in one fixed (global) order while the
observation lists them in each agent's own distance order; the network is never told
the global index, so in effect the agents must pick *distinct* labels — a symmetry
breaking problem that needs communication. This is kept so that losses are comparable.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from nsrl.envs.base import Array, EnvError, Params
from nsrl.envs.multiagent.base import CommDefaults, MultiAgentEnv, box_formation, safe_norm

NUM_AGENTS = 10
START_HALF_WIDTH = 2.0
START_SPACING = 1.0
GOAL_HALF_WIDTH = 8.0
GOAL_SPACING = 2.0


class UnlabeledGoals(MultiAgentEnv):
    """Ten agents, ten unassigned goals, two rounds of communication per step."""

    name = "unlabeled-goals"
    max_agents = NUM_AGENTS
    node_dim = 2 + 2 * NUM_AGENTS
    action_dim = NUM_AGENTS
    horizon = 100
    noise_std = 0.0
    test_settings = (None,)
    test_episodes = 100
    report_offset = float(NUM_AGENTS)
    comm_defaults = CommDefaults(rounds=2, degree_bound=5, bptt="step", dist_episodes=10_000)

    def setting_array(self, setting: str) -> Array:
        raise EnvError(f"unlabeled-goals has no named settings (got {setting!r}); "
                       "every episode is drawn from one distribution")

    def sample_setting(self, key: Array) -> Array:
        return jnp.zeros(())

    def scene(self, key: Array, setting: Array) -> Params:
        k_start, k_goal = jax.random.split(key)
        start = box_formation(k_start, NUM_AGENTS, jnp.zeros(2), START_HALF_WIDTH, START_SPACING)
        goals = box_formation(k_goal, NUM_AGENTS, jnp.zeros(2), GOAL_HALF_WIDTH, GOAL_SPACING)
        distances = jnp.linalg.norm(start[:, None, :] - goals[None, :, :], axis=-1)
        return {
            "start": start,
            "goals": goals,
            # goal_order[i, k]: index of agent i's k-th nearest goal at the start
            "goal_order": jnp.argsort(distances, axis=1),
            "group": jnp.zeros(NUM_AGENTS, jnp.int32),
            "agent_mask": jnp.ones(NUM_AGENTS, bool),
        }

    def node_observation(self, state: Array, params: Params) -> Array:
        ordered_goals = params["goals"][params["goal_order"]]  # (N, K, 2)
        to_goals = ordered_goals - state[:, None, :]
        return jnp.concatenate([state, to_goals.reshape(state.shape[0], -1)], axis=1)

    def velocity(self, state: Array, action: Array, params: Params) -> Array:
        weights = jax.nn.softmax(action, axis=-1)  # (N, K) over goals in global order
        to_goals = params["goals"][None, :, :] - state[:, None, :]
        distance = safe_norm(to_goals)[..., None]
        directions = to_goals / jnp.where(distance > 0, distance, 1.0)
        return self.max_speed * jnp.sum(weights[..., None] * directions, axis=1)

    def loss_components(self, state: Array, action: Array, next_state: Array,
                        params: Params) -> dict[str, Array]:
        weights = jax.nn.softmax(action, axis=-1)
        real = params["agent_mask"][:, None]
        covered = jnp.max(jnp.where(real, weights, 0.0), axis=0)
        return {"coverage": -jnp.sum(covered)}
