"""``random-cross`` (thesis §7.4; reference §2.2): up to four groups cross through the origin.

Group ``g`` (0–3) starts in a 2.5 × 2.5 box centred at ``R(2πg/4)·(−7, 0)`` — left, bottom,
right, top — and its goals lie in the diametrically opposite box, 14 units away. In
training, one group chosen uniformly is present and each other group joins independently
with probability 0.33, so an episode has 10–40 agents. The four groups always occupy the
same slots (agents ``10g … 10g+9``); absent groups are padding.

Settings name the groups present, e.g. ``"0,2"`` (head-on) or ``"0,1,2,3"``. The original
test settings are {0}, {1}, {0,2}, {0,1}, {0,1,2} and {0,1,2,3}, 20 episodes each.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from nsrl.envs.base import Array, EnvError, Params
from nsrl.envs.multiagent.base import CommDefaults, box_formation
from nsrl.envs.multiagent.formation import AGENTS_PER_GROUP, BOX_HALF_WIDTH, MIN_SPACING, FormationEnv

NUM_GROUPS = 4
ARM_LENGTH = 7.0
PROB_EXTRA_GROUP = 0.33
TEST_SETTINGS = ("0", "1", "0,2", "0,1", "0,1,2", "0,1,2,3")


def start_centers() -> Array:
    """Centres of the four start boxes, ``(4, 2)``; goal boxes are their negatives."""
    angles = [2.0 * math.pi * g / NUM_GROUPS for g in range(NUM_GROUPS)]
    # Counter-clockwise rotation of (−l, 0) by the group's angle.
    return jnp.array([[-ARM_LENGTH * math.cos(a), -ARM_LENGTH * math.sin(a)] for a in angles],
                     jnp.float32)


class RandomCross(FormationEnv):
    """Up to 4 groups of 10 agents crossing; groups present at random."""

    name = "random-cross"
    max_agents = NUM_GROUPS * AGENTS_PER_GROUP
    test_settings = TEST_SETTINGS
    test_episodes = 20
    comm_defaults = CommDefaults(rounds=1, degree_bound=5, bptt="episode", dist_episodes=5000)

    def setting_array(self, setting: str) -> Array:
        try:
            groups = {int(part) for part in setting.split(",")}
        except ValueError:
            groups = set()
        if not groups or not groups <= set(range(NUM_GROUPS)):
            raise EnvError(f"random-cross setting {setting!r}: expected comma-separated group "
                           f"numbers from 0 to {NUM_GROUPS - 1}, e.g. '0,2'")
        return jnp.array([g in groups for g in range(NUM_GROUPS)])

    def sample_setting(self, key: Array) -> Array:
        k_first, k_extra = jax.random.split(key)
        first = jax.random.randint(k_first, (), 0, NUM_GROUPS)
        extra = jax.random.uniform(k_extra, (NUM_GROUPS,)) < PROB_EXTRA_GROUP
        return extra | (jnp.arange(NUM_GROUPS) == first)

    def scene(self, key: Array, setting: Array) -> Params:
        centers = start_centers()
        k_start, k_goal = jax.random.split(key)

        def boxes(k: Array, box_centers: Array) -> Array:
            per_group = jax.vmap(lambda kk, c: box_formation(
                kk, AGENTS_PER_GROUP, c, BOX_HALF_WIDTH, MIN_SPACING))(
                jax.random.split(k, NUM_GROUPS), box_centers)
            return per_group.reshape(self.max_agents, 2)

        group = jnp.repeat(jnp.arange(NUM_GROUPS), AGENTS_PER_GROUP)
        return {
            "start": boxes(k_start, centers),
            "goals": boxes(k_goal, -centers),
            "group": group,
            "agent_mask": setting[group],
        }
