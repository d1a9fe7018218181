"""``random-grid`` (thesis §7.4, Fig. 1-4a; reference §2.3): three groups on a 3 × 3 grid.

Three groups of 10 start in 2.5 × 2.5 boxes centred at (−14, 0), (0, 0) and (14, 0) and fly
to an adjacent cell of the grid with spacing 14. The middle group goes left or right
(probability ½ each). Each side group goes to the centre with probability ½, otherwise up
or down (½ each); if both side groups drew the centre, one of them, chosen by a coin flip,
goes up or down instead.

A setting is three letters, one per group (left, mid, right): left ∈ {u, d, r} (r: to the
centre), mid ∈ {l, r}, right ∈ {u, d, l} (l: to the centre). The original test settings are
``rlu``, ``url``, ``ull`` and ``rrd``, 20 episodes each.

``random-grid-noisy`` is the case study of thesis §7.7.4: the same task where every
communication link fails with probability 0.5 at every step.

``group_sizes`` sets how many agents each group has (thesis §7.7.4, generalization: 2 to 20
per group instead of 10): one number for every group or one per group (left, mid, right).
Each group gets ``max(group_sizes)`` slots and ``agent_mask`` marks the real agents of the
smaller groups. The start and goal boxes keep their size, so larger groups fly closer
together. The default, 10 per group, is the original task.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp

from nsrl.envs.base import Array, EnvError, Params
from nsrl.envs.multiagent.base import CommDefaults, box_formation
from nsrl.envs.multiagent.formation import AGENTS_PER_GROUP, BOX_HALF_WIDTH, MIN_SPACING, FormationEnv

NUM_GROUPS = 3
CELL = 14.0
PROB_SIDE_TO_CENTER = 0.5
TEST_SETTINGS = ("rlu", "url", "ull", "rrd")
#: start box centres of the left, middle and right groups
STARTS = ((-CELL, 0.0), (0.0, 0.0), (CELL, 0.0))
#: goal box centre for each letter of each group's position in a setting
GOAL_CHOICES: tuple[dict[str, tuple[float, float]], ...] = (
    {"u": (-CELL, CELL), "d": (-CELL, -CELL), "r": (0.0, 0.0)},
    {"l": (-CELL, 0.0), "r": (CELL, 0.0)},
    {"u": (CELL, CELL), "d": (CELL, -CELL), "l": (0.0, 0.0)},
)


class RandomGrid(FormationEnv):
    """Three groups of 10 agents moving between cells of a 3 × 3 grid."""

    name = "random-grid"
    max_agents = NUM_GROUPS * AGENTS_PER_GROUP
    test_settings = TEST_SETTINGS
    test_episodes = 20
    comm_defaults = CommDefaults(rounds=1, degree_bound=2, bptt="episode", dist_episodes=5000)

    def __init__(self, *, group_sizes: int | Sequence[int] = AGENTS_PER_GROUP, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        sizes = (group_sizes,) * NUM_GROUPS if isinstance(group_sizes, int) else tuple(group_sizes)
        if len(sizes) != NUM_GROUPS or any(not isinstance(n, int) or n < 1 for n in sizes):
            raise EnvError(f"random-grid group_sizes: expected a positive integer or {NUM_GROUPS} of them, "
                           f"got {group_sizes!r}")
        #: real agents of the left, middle and right group
        self.group_sizes: tuple[int, ...] = sizes
        #: slots per group: every group is padded to the largest
        self.group_slots = max(sizes)
        self.max_agents = NUM_GROUPS * self.group_slots

    def setting_array(self, setting: str) -> Array:
        """Goal box centres of the three groups, ``(3, 2)``."""
        if len(setting) != 3 or any(ch not in choices for ch, choices in zip(setting, GOAL_CHOICES)):
            raise EnvError(f"random-grid setting {setting!r}: expected 3 letters, left in "
                           "{u,d,r}, mid in {l,r}, right in {u,d,l}, e.g. 'rlu'")
        if setting[0] == "r" and setting[2] == "l":
            raise EnvError(f"random-grid setting {setting!r}: both side groups cannot go to the centre")
        return jnp.array([choices[ch] for ch, choices in zip(setting, GOAL_CHOICES)], jnp.float32)

    def sample_setting(self, key: Array) -> Array:
        k_mid, k_center, k_vertical, k_which, k_redraw = jax.random.split(key, 5)
        sides = jnp.array([-CELL, CELL])
        mid_goal = jnp.stack([jnp.where(jax.random.bernoulli(k_mid), CELL, -CELL), 0.0])
        to_center = jax.random.uniform(k_center, (2,)) < PROB_SIDE_TO_CENTER
        vertical = jnp.where(jax.random.bernoulli(k_vertical, shape=(2,)), CELL, -CELL)
        # Both sides drew the centre: a coin flip picks the one that goes up or down instead,
        # with a fresh up/down draw.
        both = to_center[0] & to_center[1]
        redraw_left = jax.random.bernoulli(k_which)
        redraw = jnp.array([redraw_left, ~redraw_left]) & both
        vertical = jnp.where(redraw, jnp.where(jax.random.bernoulli(k_redraw), CELL, -CELL), vertical)
        to_center = to_center & ~redraw
        side_goals = jnp.stack([jnp.where(to_center, 0.0, sides), jnp.where(to_center, 0.0, vertical)],
                               axis=-1)
        return jnp.stack([side_goals[0], mid_goal, side_goals[1]])

    def scene(self, key: Array, setting: Array) -> Params:
        k_start, k_goal = jax.random.split(key)

        def boxes(k: Array, centers: Array) -> Array:
            per_group = jax.vmap(lambda kk, c: box_formation(
                kk, self.group_slots, c, BOX_HALF_WIDTH, MIN_SPACING))(
                jax.random.split(k, NUM_GROUPS), centers)
            return per_group.reshape(self.max_agents, 2)

        return {
            "start": boxes(k_start, jnp.array(STARTS, jnp.float32)),
            "goals": boxes(k_goal, setting),
            "group": jnp.repeat(jnp.arange(NUM_GROUPS), self.group_slots),
            "agent_mask": (jnp.arange(self.group_slots)[None, :]
                           < jnp.array(self.group_sizes)[:, None]).reshape(self.max_agents),
        }
