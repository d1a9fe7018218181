"""Attention masks: which senders each receiver may listen to, in each round.

Every variant of communication in chapter 7 is one :class:`AttentionMask`:

* ``allowed`` — a boolean ``(N, N)`` array, or ``(R, N, N)`` with one matrix per round of
  attention; ``allowed[r, i, j]`` means receiver ``i`` may listen to sender ``j`` in round
  ``r``. It already combines everything known before attention scores are computed: real
  agents only, no self-messages, working links (thesis §7.7.4), a k-nearest-neighbour
  restriction (``dist``), or the per-agent selection of an attention program
  ``j ∈ P(x_i, r_i)`` (thesis §3.2.2 — a program supplies exactly this array);
* ``top_k`` — optionally, each receiver further keeps only its ``k`` highest attention
  scores among the allowed senders (``hard-attn``, thesis §7.5).

The transformer computes its soft attention over the selected senders only, which is
thesis eq. 3.5: restricting the softmax of eq. 3.2 to the set ``S_i`` equals
``α_ij / Σ_{j∈S_i} α_ij``. A receiver with no selected sender gets no message.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

Array = jax.Array

#: an attention weight above this counts as an edge of the communication graph (reference §9)
EDGE_THRESHOLD = 1e-6


class AttentionMask(eqx.Module):
    """The selection of senders per receiver and round; see the module docstring."""

    allowed: Array
    top_k: int | None = eqx.field(static=True, default=None)

    def round_allowed(self, round_index: int) -> Array:
        """The ``(N, N)`` allowed matrix of one round."""
        return self.allowed if self.allowed.ndim == 2 else self.allowed[round_index]

    def select(self, scores: Array, round_index: int) -> Array:
        """Boolean ``(N, N)`` selection of one round given that round's attention scores."""
        allowed = self.round_allowed(round_index)
        if self.top_k is None:
            return allowed
        return allowed & top_k_selection(scores, allowed, self.top_k)


def top_k_selection(scores: Array, allowed: Array, k: int) -> Array:
    """Per row, the ``k`` allowed entries with the highest scores (fewer if fewer allowed)."""
    n = scores.shape[-1]
    k = min(k, n)
    ranked = jnp.where(allowed, jax.lax.stop_gradient(scores), -jnp.inf)
    _, index = jax.lax.top_k(ranked, k)
    chosen = jnp.zeros(scores.shape, bool)
    rows = jnp.arange(scores.shape[0])[:, None]
    return chosen.at[rows, index].set(True) & allowed


def nearest_neighbours(positions: Array, allowed: Array, k: int) -> Array:
    """``allowed`` restricted to each receiver's ``k`` nearest allowed senders (``dist``)."""
    squared = jnp.sum((positions[:, None, :] - positions[None, :, :]) ** 2, axis=-1)
    return top_k_selection(-squared, allowed, k)


def communication_degrees(attention: Array, receivers: Array,
                          threshold: float = EDGE_THRESHOLD) -> tuple[Array, Array]:
    """Maximum in-degree and out-degree of the communication graph, averaged over rounds.

    ``attention`` is ``(R, N, N)`` (``attention[r, i, j]``: weight receiver i puts on
    sender j); ``receivers`` marks the real agents. The in-degree of ``i`` counts the senders
    it listens to, the out-degree of ``j`` the receivers that listen to it (reference §9).
    """
    edges = (attention > threshold) & receivers[None, :, None] & receivers[None, None, :]
    in_degree = jnp.max(jnp.sum(edges, axis=2), axis=1)
    out_degree = jnp.max(jnp.sum(edges, axis=1), axis=1)
    return jnp.mean(in_degree.astype(jnp.float32)), jnp.mean(out_degree.astype(jnp.float32))
