"""The communication transformer of thesis §3.2.1 / §7.3 (reference §3), in equinox.

One call maps the observations of all ``N`` agents at one step to their actions. Agent
``i`` embeds its node observation, ``h_i = ReLU(W₁ o_i + b₁)``, and every relational
observation ``o_ij`` into an edge key ``ek_ij`` and an edge value ``ev_ij`` (shared by all
rounds). Each round of communication is one attention layer:

* query ``q_i = W_q h_i``; score ``s_ij = ⟨q_i, ek_ij⟩ / √d`` in the first round, so whom
  ``i`` listens to depends only on ``(o_i, o_ij)`` — what an attention program sees — and
  ``s_ij = (⟨q_i, k_j⟩ + ⟨q_i, ek_ij⟩) / √d`` with a node key ``k_j = W_k h_j`` in later
  rounds (as in the original code). Queries and keys always come from the original
  embedding ``h`` (thesis §3.2.4);
* ``α_i = softmax_j(s_ij)`` over the senders that the :class:`~nsrl.models.masks.AttentionMask`
  selects (thesis eq. 3.2, restricted as in eq. 3.5);
* message ``m_i = W_o Σ_j α_ij (W_v u_j + ev_ij) + b_o`` (eq. 3.3), where ``u`` is ``h`` in the
  first round and the previous round's output afterwards;
* ``z_i = LN(u_i + m_i)``, ``u'_i = LN(z_i + W_f2 ReLU(W_f1 z_i))`` — the internal network
  ``π^H`` of §3.2.4, a standard transformer encoder block.

The output network is ``y_i = W₂ u'_i + b₂`` (eq. 3.4). Sizes follow the original: model
and feed-forward width 16, one head, dropout 0.1 in training (on the attention weights, the
message, inside and after the feed-forward block).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import equinox as eqx
import jax
import jax.numpy as jnp

from nsrl.models.masks import AttentionMask

Array = jax.Array
#: finite stand-in for −∞ in masked scores, so that an empty row stays NaN-free
_MASKED_SCORE = -1e30


@dataclass(frozen=True)
class TransformerConfig:
    """Sizes of a communication transformer."""

    node_dim: int
    edge_dim: int
    out_dim: int
    rounds: int = 1
    model_dim: int = 16
    ff_dim: int = 16
    dropout: float = 0.1

    def to_dict(self) -> dict[str, int | float]:
        return asdict(self)


def _xavier_linear(key: Array, in_dim: int, out_dim: int, fan_out: int) -> eqx.nn.Linear:
    """A linear layer with Xavier-uniform weights and zero bias (PyTorch's in-projection init).

    ``fan_out`` is that of the original fused projection matrix, whose init is reproduced.
    """
    bound = math.sqrt(6.0 / (in_dim + fan_out))
    weight = jax.random.uniform(key, (out_dim, in_dim), minval=-bound, maxval=bound)
    layer = eqx.nn.Linear(in_dim, out_dim, key=key)  # its own init is replaced below
    return eqx.tree_at(lambda m: (m.weight, m.bias), layer, (weight, jnp.zeros(out_dim)))


def _dropout(x: Array, rate: float, keep: Array | None) -> Array:
    """Inverted dropout with the keep mask ``keep`` (None: no dropout)."""
    if keep is None:
        return x
    return jnp.where(keep, x / (1.0 - rate), 0.0)


def _linear_rows(layer: eqx.nn.Linear, x: Array) -> Array:
    """Apply a linear layer along the last axis of an array of any rank."""
    return x @ layer.weight.T + layer.bias


class AttentionRound(eqx.Module):
    """One round of communication (one attention layer and its encoder block)."""

    query: eqx.nn.Linear
    node_key: eqx.nn.Linear | None
    value: eqx.nn.Linear
    out: eqx.nn.Linear
    ff1: eqx.nn.Linear
    ff2: eqx.nn.Linear
    norm1: eqx.nn.LayerNorm
    norm2: eqx.nn.LayerNorm
    dropout: float = eqx.field(static=True)

    def __init__(self, dim: int, ff_dim: int, dropout: float, node_keys: bool, *, key: Array) -> None:
        keys = jax.random.split(key, 6)
        # The original fuses query and key into one (2d × d) matrix, value into a (d × d) one.
        self.query = _xavier_linear(keys[0], dim, dim, 2 * dim)
        self.node_key = _xavier_linear(keys[1], dim, dim, 2 * dim) if node_keys else None
        self.value = _xavier_linear(keys[2], dim, dim, dim)
        out = eqx.nn.Linear(dim, dim, key=keys[3])
        self.out = eqx.tree_at(lambda m: m.bias, out, jnp.zeros(dim))
        self.ff1 = eqx.nn.Linear(dim, ff_dim, key=keys[4])
        self.ff2 = eqx.nn.Linear(ff_dim, dim, key=keys[5])
        self.norm1 = eqx.nn.LayerNorm(dim)
        self.norm2 = eqx.nn.LayerNorm(dim)
        self.dropout = dropout

    def scores(self, embedding: Array, edge_keys: Array) -> Array:
        """Attention logits ``s_ij`` of thesis eq. 3.2, shape ``(N, N)``."""
        query = _linear_rows(self.query, embedding)  # (N, d)
        logits = jnp.einsum("id,ijd->ij", query, edge_keys)
        if self.node_key is not None:
            logits = logits + query @ _linear_rows(self.node_key, embedding).T
        return logits / math.sqrt(query.shape[-1])

    def dropout_masks(self, key: Array, count: int) -> tuple[Array, ...] | None:
        """Keep masks of the four dropout sites (attention weights, message, inside and after
        the feed-forward block) for ``count`` agents; None without dropout."""
        if self.dropout == 0.0:
            return None
        dim, ff_dim = self.ff1.in_features, self.ff1.out_features
        shapes = ((count, count), (count, dim), (count, ff_dim), (count, dim))
        return tuple(jax.random.bernoulli(k, 1.0 - self.dropout, shape)
                     for k, shape in zip(jax.random.split(key, 4), shapes))

    def __call__(self, embedding: Array, inputs: Array, edge_keys: Array, edge_values: Array,
                 mask: AttentionMask, round_index: int, key: Array | None,
                 keep: tuple[Array, ...] | None = None) -> tuple[Array, Array]:
        """``(outputs (N, d), attention (N, N))`` of this round.

        Dropout uses the masks ``keep`` if given, else draws them from ``key`` (none if both
        are None).
        """
        if keep is None and key is not None:
            keep = self.dropout_masks(key, embedding.shape[0])
        keys = (None,) * 4 if keep is None else keep
        scores = self.scores(embedding, edge_keys)
        selected = mask.select(scores, round_index)
        # thesis eq. 3.2 over the selected senders only (= eq. 3.5 renormalisation)
        weights = jax.nn.softmax(jnp.where(selected, scores, _MASKED_SCORE), axis=-1)
        attention = jnp.where(selected, weights, 0.0)
        dropped = _dropout(attention, self.dropout, keys[0])
        # eq. 3.3, Σ_j α_ij (W_v u_j + ev_ij) split in two so that no (N, N, d) sum is built
        mixed = dropped @ _linear_rows(self.value, inputs) + jnp.einsum("ij,ijd->id", dropped, edge_values)
        message = _linear_rows(self.out, mixed)
        hidden = jax.vmap(self.norm1)(inputs + _dropout(message, self.dropout, keys[1]))
        inner = _dropout(jax.nn.relu(_linear_rows(self.ff1, hidden)), self.dropout, keys[2])
        block = _dropout(_linear_rows(self.ff2, inner), self.dropout, keys[3])
        return jax.vmap(self.norm2)(hidden + block), attention


class CommTransformer(eqx.Module):
    """Transformer policy shared by all agents; ``model(node, edge, mask)`` → actions."""

    config: TransformerConfig = eqx.field(static=True)
    node_embed: eqx.nn.Linear
    edge_key: eqx.nn.Linear
    edge_value: eqx.nn.Linear
    rounds: tuple[AttentionRound, ...]
    output: eqx.nn.Linear

    def __init__(self, config: TransformerConfig, *, key: Array) -> None:
        if config.rounds < 1:
            raise ValueError(f"a transformer needs at least one round, got {config.rounds}")
        keys = jax.random.split(key, 4 + config.rounds)
        dim = config.model_dim
        self.config = config
        self.node_embed = eqx.nn.Linear(config.node_dim, dim, key=keys[0])
        self.edge_key = eqx.nn.Linear(config.edge_dim, dim, key=keys[1])
        self.edge_value = eqx.nn.Linear(config.edge_dim, dim, key=keys[2])
        self.output = eqx.nn.Linear(dim, config.out_dim, key=keys[3])
        self.rounds = tuple(
            AttentionRound(dim, config.ff_dim, config.dropout, node_keys=r > 0, key=keys[4 + r])
            for r in range(config.rounds)
        )

    def dropout_masks(self, key: Array, count: int) -> tuple[tuple[Array, ...] | None, ...]:
        """The dropout keep masks that ``model(..., key=key)`` uses for ``count`` agents.

        Drawing them in advance (``vmap`` over the steps of an episode) and passing them as
        ``dropout=`` gives the same actions as passing ``key``, without random-number
        generation inside a rollout's loop over time.
        """
        round_keys = jax.random.split(key, len(self.rounds))
        return tuple(layer.dropout_masks(k, count) for layer, k in zip(self.rounds, round_keys))

    def __call__(self, node: Array, edge: Array, mask: AttentionMask, *, key: Array | None = None,
                 dropout: tuple[tuple[Array, ...] | None, ...] | None = None) -> tuple[Array, Array]:
        """Actions ``(N, out_dim)`` and attention weights ``(rounds, N, N)``.

        ``node`` is ``(N, node_dim)``, ``edge`` is ``(N, N, edge_dim)`` with ``edge[i, j]``
        agent i's observation of agent j. ``key`` turns on dropout (training mode), or
        ``dropout`` gives its masks drawn in advance (:meth:`dropout_masks`); without either
        the model is deterministic (evaluation mode).
        """
        embedding = jax.nn.relu(_linear_rows(self.node_embed, node))
        edge_keys = jax.nn.relu(_linear_rows(self.edge_key, edge))
        edge_values = jax.nn.relu(_linear_rows(self.edge_value, edge))
        if dropout is None and key is not None:
            dropout = self.dropout_masks(key, node.shape[0])
        keeps = (None,) * len(self.rounds) if dropout is None else dropout
        hidden = embedding
        attentions = []
        for r, (layer, keep) in enumerate(zip(self.rounds, keeps)):
            hidden, attention = layer(embedding, hidden, edge_keys, edge_values, mask, r, None, keep)
            attentions.append(attention)
        return _linear_rows(self.output, hidden), jnp.stack(attentions)


def parameter_count(model: CommTransformer) -> int:
    """Number of trainable scalars."""
    return sum(x.size for x in jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_array)))
