"""Closed-loop episodes: the scan with pre-drawn randomness and rematerialised steps is the
plain step-by-step episode (same loss, same gradient)."""

import equinox as eqx
import jax
import numpy as np

from nsrl.envs.multiagent.random_cross import RandomCross
from nsrl.learn.comm_baselines import BaselineMask
from nsrl.learn.comm_rollout import run_episode
from nsrl.models import CommTransformer, TransformerConfig


class ShortCross(RandomCross):
    horizon = 3


ENV = ShortCross(name="rollout-short-cross")


def plain_episode_loss(model, env, mask_fn, params, key, train):
    """The definition: step t splits split(key, T)[t] into (noise, links, mask, dropout) keys."""
    state, total = env.init(params), 0.0
    for step_key in jax.random.split(key, env.horizon):
        k_obs, k_links, k_mask, k_dropout = jax.random.split(step_key, 4)
        obs = env.observe(k_obs, state, params)
        mask = mask_fn(k_mask, state, obs, params, env.links(k_links, params))
        action, _ = model(obs.node, obs.edge, mask, key=k_dropout if train else None)
        next_state = env.step(state, action, params)
        total = total + env.loss(state, action, next_state, params)
        state = next_state
    return total


def test_scan_episode_is_the_plain_step_by_step_episode():
    model = CommTransformer(TransformerConfig(2, 2, 2), key=jax.random.PRNGKey(1))
    mask = BaselineMask("hard-attn", 5)

    @eqx.filter_jit
    def both(m, key):  # dropout on: every kind of pre-drawn randomness is used
        params = ENV.compact_params(ENV.sample_params(jax.random.PRNGKey(2), "0,1"), 20)
        scan = eqx.filter_value_and_grad(lambda m: run_episode(m, ENV, mask, params, key, train=True).loss)(m)
        plain = eqx.filter_value_and_grad(lambda m: plain_episode_loss(m, ENV, mask, params, key, True))(m)
        return scan, plain

    (loss, grads), (ref_loss, ref_grads) = both(model, jax.random.PRNGKey(3))
    np.testing.assert_allclose(float(loss), float(ref_loss), rtol=1e-5)
    for g, r in zip(jax.tree_util.tree_leaves(grads), jax.tree_util.tree_leaves(ref_grads), strict=True):
        np.testing.assert_allclose(np.asarray(g), np.asarray(r), rtol=1e-3, atol=1e-3 * float(np.max(np.abs(r))))
    # noise and dropout matter: another key gives another episode
    (other, _), _ = both(model, jax.random.PRNGKey(4))
    assert float(other) != float(loss)
