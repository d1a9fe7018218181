"""The decision-tree baseline of thesis §7.5 (``dt`` / ``dt-retrained``; reference §8).

Labels come from *hardening* the teacher's soft attention at every dataset state: edges
are taken in decreasing order of weight and kept while the receiver's in-degree and the
sender's out-degree both stay below ``k`` (the degree bound, to match the number of rules
of a program). A scikit-learn ``DecisionTreeClassifier`` (balanced classes) is then fitted
on the program features ``φ_ij`` of every usable (receiver, sender) pair, one tree per
round; the depth is chosen from ``depths`` by accuracy on held-out states. The tree's yes/no
becomes the attention mask (:class:`nsrl.models.neurosymbolic.TreeMask`); unlike a
program, nothing bounds its degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs.multiagent.base import MultiAgentEnv
from nsrl.learn.attention_synth import SynthDataset
from nsrl.models.neurosymbolic import TreeMask, tree_arrays
from nsrl.programs.attention import feature_map_for
from nsrl.programs.attention_executor import features

Array = jax.Array
DEPTHS = (3, 5, 10, 20)


def harden(attention: Array, links: Array, k: int) -> Array:
    """Greedy degree-constrained hardening of one ``(N, N)`` attention matrix.

    ``attention[i, j]`` is the weight receiver ``i`` puts on sender ``j``. Returns the kept
    edges: every receiver keeps at most ``k`` senders and every sender at most ``k`` receivers.
    """
    n = attention.shape[0]
    weights = jnp.where(links, attention, -jnp.inf).reshape(-1)
    order = jnp.argsort(-weights)

    def body(t: int, carry: tuple[Array, Array, Array]) -> tuple[Array, Array, Array]:
        kept, indeg, outdeg = carry
        e = order[t]
        i, j = e // n, e % n
        ok = jnp.isfinite(weights[e]) & (indeg[i] < k) & (outdeg[j] < k)
        return (kept.at[e].set(ok), indeg.at[i].add(ok.astype(jnp.int32)), outdeg.at[j].add(ok.astype(jnp.int32)))

    start = (jnp.zeros(n * n, bool), jnp.zeros(n, jnp.int32), jnp.zeros(n, jnp.int32))
    kept, _, _ = jax.lax.fori_loop(0, n * n, body, start)
    return kept.reshape(n, n)


@dataclass
class TreeFit:
    """What was fitted for one round."""

    depth: int
    validation_accuracy: float
    accuracies: dict[int, float] = field(default_factory=dict)
    positive_fraction: float = 0.0


def fit_tree_mask(env: MultiAgentEnv, data: SynthDataset, k: int, feature_kind: str = "polar",
                  depths: tuple[int, ...] = DEPTHS, max_pairs: int = 200_000,
                  seed: int = 0) -> tuple[TreeMask, list[TreeFit]]:
    """Fit one tree per round to the hardened teacher attention (see the module docstring)."""
    from sklearn.tree import DecisionTreeClassifier

    feature_map = feature_map_for(env, feature_kind)
    phi = np.asarray(jax.vmap(lambda n, e: features(feature_map, n, e))(data.node, data.edge))
    links = np.asarray(data.links)
    rng = np.random.default_rng(seed)
    states = data.size
    validation = np.zeros(states, bool)
    validation[rng.permutation(states)[: max(1, states // 5)]] = True
    trees, depth_list, fits = [], [], []
    rounds = data.attention.shape[1]
    hardened_all = jax.jit(jax.vmap(jax.vmap(lambda a, l: harden(a, l, k), in_axes=(0, None))))(
        data.attention, data.links)
    hardened_all = np.asarray(hardened_all)
    for r in range(rounds):
        labels = hardened_all[:, r]
        pair_state = np.broadcast_to(np.arange(states)[:, None, None], links.shape)[links]
        x, y = phi[links], labels[links]
        train, valid = ~validation[pair_state], validation[pair_state]
        train_idx, valid_idx = np.nonzero(train)[0], np.nonzero(valid)[0]
        if len(train_idx) > max_pairs:
            train_idx = rng.choice(train_idx, max_pairs, replace=False)
        if len(valid_idx) > max_pairs:
            valid_idx = rng.choice(valid_idx, max_pairs, replace=False)
        best, accuracies = None, {}
        for depth in depths:
            tree = DecisionTreeClassifier(max_depth=depth, class_weight="balanced", random_state=seed)
            tree.fit(x[train_idx], y[train_idx])
            accuracies[depth] = float(tree.score(x[valid_idx], y[valid_idx]))
            if best is None or accuracies[depth] > accuracies[best[0]]:
                best = (depth, tree)
        assert best is not None
        arrays, depth = tree_arrays(best[1])
        trees.append(arrays)
        depth_list.append(max(depth, 1))
        fits.append(TreeFit(best[0], accuracies[best[0]], accuracies, float(y.mean())))
    return TreeMask(tuple(trees), tuple(depth_list), feature_map), fits
