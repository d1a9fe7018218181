"""The communication baselines of thesis §7.5 as attention-mask functions.

A *mask function* decides, at every step, whom each agent may listen to:
``mask_fn(key, state, obs, params, links) -> AttentionMask``. ``links`` are the usable
links the environment offers (real agents, no self-messages, working links); ``key`` is
fresh randomness for stochastic selections. The baselines are:

* ``tf-full``: every usable link (soft attention over all other agents);
* ``hard-attn``: the tf-full teacher at test time, each receiver keeping its ``d0`` highest
  attention scores;
* ``dist``: each receiver's ``d0`` nearest neighbours by true distance (trained from
  scratch with this mask);
* ``no-comm``: no messages at all (trained from scratch);
* ``rl-comm``: a communication policy trained by policy gradient together with the
  transformer (thesis §7.7.1; :mod:`nsrl.learn.comm_rl`), its mask sampled by the policy.

An attention program (thesis §3.2.2) is one more mask function of the same signature: it
maps ``(obs, state)`` to the per-agent selection ``j ∈ P(x_i, r_i)`` and returns
``AttentionMask(links & selection)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import jax
import jax.numpy as jnp

from nsrl.envs.base import Params
from nsrl.envs.multiagent.base import Observation
from nsrl.errors import UserInputError
from nsrl.models.masks import AttentionMask, nearest_neighbours

Array = jax.Array

BASELINES = ("tf-full", "hard-attn", "dist", "no-comm")
#: baselines whose transformer is trained with that baseline's own mask
TRAINED_BASELINES = ("tf-full", "dist", "no-comm")
#: test-time variants of a trained model: hard-attn evaluates the tf-full teacher
TEST_TIME_VARIANTS = {"tf-full": ("tf-full", "hard-attn"), "dist": ("dist",), "no-comm": ("no-comm",)}
#: baselines whose mask is a trained stochastic policy (:mod:`nsrl.learn.comm_rl`, thesis §7.7.1)
POLICY_BASELINES = ("rl-comm",)


class MaskFn(Protocol):
    """Chooses the attention mask of one step."""

    def __call__(self, key: Array, state: Array, obs: Observation, params: Params,
                 links: Array) -> AttentionMask: ...


@dataclass(frozen=True)
class BaselineMask:
    """The mask function of a named baseline with degree bound ``d0`` (hashable, so jit-static)."""

    baseline: str
    degree_bound: int

    def __post_init__(self) -> None:
        if self.baseline not in BASELINES:
            raise UserInputError(f"unknown baseline {self.baseline!r}; known: {', '.join(BASELINES)}")
        if self.degree_bound < 1:
            raise UserInputError(f"degree bound must be at least 1, got {self.degree_bound}")

    def __call__(self, key: Array, state: Array, obs: Observation, params: Params,
                 links: Array) -> AttentionMask:
        if self.baseline == "tf-full":
            return AttentionMask(links)
        if self.baseline == "hard-attn":
            return AttentionMask(links, top_k=self.degree_bound)
        if self.baseline == "dist":
            # true (noise-free) distances, as in the original
            return AttentionMask(nearest_neighbours(state, links, self.degree_bound))
        return AttentionMask(jnp.zeros_like(links))
