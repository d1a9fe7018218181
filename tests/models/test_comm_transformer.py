"""The communication transformer: shapes, masks, hard attention, gradients, dropout."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsrl.models import AttentionMask, CommTransformer, TransformerConfig, parameter_count

N = 7


def make_model(rounds=1, node_dim=2, out_dim=2, seed=0):
    return CommTransformer(TransformerConfig(node_dim, 2, out_dim, rounds), key=jax.random.PRNGKey(seed))


def inputs(node_dim=2, seed=1):
    k1, k2 = jax.random.split(jax.random.PRNGKey(seed))
    return jax.random.normal(k1, (N, node_dim)), jax.random.normal(k2, (N, N, 2))


NO_SELF = ~jnp.eye(N, dtype=bool)


def test_sizes_match_the_original_network():
    # formation: 1 round, 2 → 2; unlabeled goals: 2 rounds, 22 → 10 (reference §3)
    assert parameter_count(make_model()) == 1602
    assert parameter_count(make_model(2, 22, 10)) == 3754


@pytest.mark.parametrize("rounds", [1, 2])
def test_shapes_and_attention_rows_sum_to_one_over_allowed_senders(rounds):
    model = make_model(rounds)
    node, edge = inputs()
    out, attention = model(node, edge, AttentionMask(NO_SELF))
    assert out.shape == (N, 2) and attention.shape == (rounds, N, N)
    np.testing.assert_allclose(attention.sum(-1), 1.0, rtol=1e-5)
    assert np.all(np.asarray(attention)[:, np.eye(N, dtype=bool)] == 0)


def test_per_round_masks_apply_to_their_round():
    model = make_model(2)
    node, edge = inputs()
    second = NO_SELF & (jnp.arange(N)[None, :] < 3)
    _, attention = model(node, edge, AttentionMask(jnp.stack([NO_SELF, second])))
    assert np.all(np.asarray(attention[0] > 0) == np.asarray(NO_SELF))
    assert np.all(np.asarray(attention[1] > 0) == np.asarray(second))


def test_a_masked_out_sender_has_no_effect_on_a_receiver():
    model = make_model(1)
    node, edge = inputs()
    allowed = NO_SELF.at[0, 3].set(False).at[0, 5].set(False)

    def receiver_output(node, edge):
        return jnp.sum(model(node, edge, AttentionMask(allowed))[0][0])

    d_node, d_edge = jax.grad(receiver_output, argnums=(0, 1))(node, edge)
    assert np.all(np.asarray(d_node[3]) == 0) and np.all(np.asarray(d_node[5]) == 0)
    assert np.all(np.asarray(d_edge[0, 3]) == 0) and np.all(np.asarray(d_edge[0, 5]) == 0)
    assert np.any(np.asarray(d_node[4]) != 0) and np.any(np.asarray(d_edge[0, 4]) != 0)


def test_a_sender_nobody_listens_to_has_no_effect_after_two_rounds():
    model = make_model(2)
    node, edge = inputs()
    allowed = NO_SELF.at[:, 2].set(False)
    grads = jax.grad(lambda n: jnp.sum(model(n, edge, AttentionMask(allowed))[0][jnp.arange(N) != 2]))(node)
    assert np.all(np.asarray(grads[2]) == 0) and np.any(np.asarray(grads) != 0)


def test_no_messages_make_agents_independent():
    model = make_model(2)
    node, edge = inputs()
    silent = AttentionMask(jnp.zeros((N, N), bool))
    out, attention = model(node, edge, silent)
    assert np.all(np.asarray(attention) == 0) and np.all(np.isfinite(np.asarray(out)))
    jac = jax.jacobian(lambda n: model(n, edge, silent)[0])(node)  # (N, out, N, in)
    off_diagonal = np.asarray(jac).transpose(0, 2, 1, 3)[~np.eye(N, dtype=bool)]
    assert np.all(off_diagonal == 0)


@pytest.mark.parametrize("k", [1, 3])
def test_hard_attention_keeps_the_top_k_scores(k):
    model = make_model(1)
    node, edge = inputs()
    allowed = NO_SELF.at[1, 4].set(False)
    _, attention = model(node, edge, AttentionMask(allowed, top_k=k))
    embedding = jax.nn.relu(node @ model.node_embed.weight.T + model.node_embed.bias)
    edge_keys = jax.nn.relu(edge @ model.edge_key.weight.T + model.edge_key.bias)
    scores = np.where(np.asarray(allowed), np.asarray(model.rounds[0].scores(embedding, edge_keys)), -np.inf)
    chosen = np.asarray(attention[0] > 0)
    assert np.all(chosen.sum(axis=1) == k)
    for i in range(N):
        assert set(np.flatnonzero(chosen[i])) == set(np.argsort(-scores[i])[:k])


def test_mask_restriction_is_the_renormalised_soft_attention():
    # thesis eq. 3.5: α^P_ij = α_ij / Σ_{j∈S} α_ij
    model = make_model(1)
    node, edge = inputs()
    _, full = model(node, edge, AttentionMask(NO_SELF))
    subset = NO_SELF & (jnp.arange(N)[None, :] % 2 == 0)
    _, restricted = model(node, edge, AttentionMask(subset))
    expected = np.where(subset, full[0], 0.0)
    expected = expected / np.maximum(expected.sum(axis=1, keepdims=True), 1e-30)
    np.testing.assert_allclose(restricted[0], expected, rtol=1e-5, atol=1e-7)


def test_agents_are_interchangeable():
    model = make_model(2)
    node, edge = inputs()
    perm = jnp.array([3, 0, 6, 1, 5, 2, 4])
    out, _ = model(node, edge, AttentionMask(NO_SELF))
    out_perm, _ = model(node[perm], edge[perm][:, perm], AttentionMask(NO_SELF))
    np.testing.assert_allclose(out_perm, out[perm], rtol=1e-5, atol=1e-6)


def test_dropout_only_with_a_key():
    model = make_model(1)
    node, edge = inputs()
    mask = AttentionMask(NO_SELF)
    a = model(node, edge, mask)[0]
    np.testing.assert_array_equal(a, model(node, edge, mask)[0])
    b = model(node, edge, mask, key=jax.random.PRNGKey(0))[0]
    assert not np.allclose(a, b)
    np.testing.assert_array_equal(b, model(node, edge, mask, key=jax.random.PRNGKey(0))[0])


def test_jit_and_vmap_over_scenes():
    model = make_model(1)
    nodes = jax.random.normal(jax.random.PRNGKey(2), (5, N, 2))
    edges = jax.random.normal(jax.random.PRNGKey(3), (5, N, N, 2))
    masks = AttentionMask(jnp.tile(NO_SELF, (5, 1, 1)))
    out, attention = eqx.filter_jit(jax.vmap(lambda m, n, e, a: m(n, e, a), in_axes=(None, 0, 0, 0)))(
        model, nodes, edges, masks)
    assert out.shape == (5, N, 2) and attention.shape == (5, 1, N, N)
    np.testing.assert_allclose(out[2], model(nodes[2], edges[2], AttentionMask(NO_SELF))[0], rtol=1e-5, atol=1e-6)
