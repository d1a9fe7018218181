"""The neurosymbolic transformer (thesis §3.2.3–3.2.4, eq. 3.5–3.7).

A program chooses, for every receiver and round, the set ``P(x_i, r_i)`` of senders it
listens to; the transformer's soft attention is then restricted to that set and
renormalised (eq. 3.5), and the message and output are computed from the restricted
weights (eq. 3.6–3.7). In this code base the restriction is an
:class:`~nsrl.models.masks.AttentionMask`, so a communication policy is a *mask function*
``mask_fn(key, state, obs, params, links)`` that the rollout calls at every step:

* :class:`ProgramMask` — an attention program (one rule list per round, or soft attention
  for a round without one); the step key supplies the 32-bit seed of the ``random`` rules;
* :class:`TreeMask` — the decision-tree baseline of thesis §7.5: a tree over the program
  features ``φ_ij`` that says yes or no to every link.

Both are equinox modules whose arrays are ordinary pytree leaves: jitted rollouts take
them as arguments, and a new program of the same shape does not recompile anything.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs.base import Params
from nsrl.envs.multiagent.base import Observation
from nsrl.models.masks import AttentionMask
from nsrl.models.transformer import CommTransformer
from nsrl.programs.attention import AttentionProgram, FeatureMap
from nsrl.programs.attention_executor import RuleArrays, features, program_arrays, program_selection

Array = jax.Array


class ProgramMask(eqx.Module):
    """Mask function of an attention program: ``allowed[r] = links ∧ P_r(x_i, r_i)``."""

    rounds: tuple[RuleArrays | None, ...]
    feature_map: FeatureMap = eqx.field(static=True)

    @classmethod
    def from_program(cls, program: AttentionProgram) -> ProgramMask:
        return cls(program_arrays(program), program.features)

    def selection(self, obs: Observation, links: Array, seed: Array) -> Array:
        """``(R, N, N)`` allowed senders for a step seed (``uint32``)."""
        return program_selection(self.rounds, self.feature_map, obs.node, obs.edge, links, seed)

    def __call__(self, key: Array, state: Array, obs: Observation, params: Params,
                 links: Array) -> AttentionMask:
        seed = jax.random.bits(key, (), jnp.uint32)  # a fresh seed for every step
        return AttentionMask(self.selection(obs, links, seed))


class TreeArrays(NamedTuple):
    """A fitted binary decision tree (scikit-learn's layout; ``left < 0`` marks a leaf)."""

    feature: Array  # (M,) int32
    threshold: Array  # (M,) float32: go left when φ[feature] ≤ threshold
    left: Array  # (M,) int32
    right: Array  # (M,) int32
    positive: Array  # (M,) bool: a leaf's class is "communicate"


def tree_arrays(tree: object) -> tuple[TreeArrays, int]:
    """Arrays and depth of a fitted ``sklearn.tree.DecisionTreeClassifier`` (classes 0/1)."""
    t = tree.tree_  # type: ignore[attr-defined]
    classes = list(tree.classes_)  # type: ignore[attr-defined]
    value = t.value[:, 0, :]
    if len(classes) == 1:
        positive = np.full(t.node_count, bool(classes[0]))
    else:
        positive = value[:, classes.index(1)] > value[:, classes.index(0)]
    return TreeArrays(jnp.asarray(np.maximum(t.feature, 0), jnp.int32),
                      jnp.asarray(t.threshold, jnp.float32),
                      jnp.asarray(t.children_left, jnp.int32),
                      jnp.asarray(t.children_right, jnp.int32),
                      jnp.asarray(positive)), int(t.max_depth)


def tree_predict(tree: TreeArrays, depth: int, phi: Array) -> Array:
    """The tree's yes/no for every feature vector: ``phi (..., d)`` → ``(...)`` bool."""
    node = jnp.zeros(phi.shape[:-1], jnp.int32)
    for _ in range(depth):
        value = jnp.take_along_axis(phi, tree.feature[node][..., None], axis=-1)[..., 0]
        child = jnp.where(value <= tree.threshold[node], tree.left[node], tree.right[node])
        node = jnp.where(tree.left[node] < 0, node, child)
    return tree.positive[node]


class TreeMask(eqx.Module):
    """Mask function of the decision-tree baseline: one tree per round (``None``: soft)."""

    trees: tuple[TreeArrays | None, ...]
    depths: tuple[int, ...] = eqx.field(static=True)
    feature_map: FeatureMap = eqx.field(static=True)

    def __call__(self, key: Array, state: Array, obs: Observation, params: Params,
                 links: Array) -> AttentionMask:
        phi = features(self.feature_map, obs.node, obs.edge)
        out = [links if tree is None else links & tree_predict(tree, depth, phi)
               for tree, depth in zip(self.trees, self.depths)]
        return AttentionMask(jnp.stack(out))


class NeurosymbolicTransformer(eqx.Module):
    """A transformer whose attention is restricted by a program (thesis eq. 3.5–3.7)."""

    transformer: CommTransformer
    program: ProgramMask

    def __call__(self, node: Array, edge: Array, links: Array, seed: Array, *,
                 key: Array | None = None) -> tuple[Array, Array]:
        """Actions and attention weights ``(rounds, N, N)`` for one step.

        ``links`` are the usable links, ``seed`` the step's ``uint32`` seed for ``random``
        rules; ``key`` turns on dropout as in :class:`CommTransformer`.
        """
        allowed = self.program.selection(Observation(node, edge), links, jnp.asarray(seed, jnp.uint32))
        return self.transformer(node, edge, AttentionMask(allowed), key=key)

    def mask_fn(self) -> ProgramMask:
        """The program as a mask function for :func:`nsrl.learn.comm_rollout.run_episode`."""
        return self.program
