"""The RL communication baseline: sampled selections, the score-function gradient, learning,
resume, and its row in ``nsrl bench comm``.

Training runs on random-cross with one group and an 8-step horizon, all with one
configuration, so the update compiles once.
"""

import functools
from dataclasses import replace

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsrl.envs.multiagent.base import Observation
from nsrl.envs.multiagent.random_cross import RandomCross
from nsrl.errors import UserInputError
from nsrl.learn.comm_checkpoint import read_state
from nsrl.learn.comm_rl import (
    CommPolicy,
    CommRLConfig,
    CommRLTrainer,
    PolicyConfig,
    load_rl,
    reinforce_surrogate,
    rl_comm_method,
    rl_episode,
)
from nsrl.learn.comm_rollout import run_episode


class OneGroup(RandomCross):
    """random-cross with group 0 only and 8 steps: one agent count, short episodes."""

    horizon = 8
    test_settings = ("0",)
    test_episodes = 2

    def sample_setting(self, key):
        return jnp.arange(4) == 0


ENV = OneGroup(name="one-group")
#: communication is expensive, so a policy that learns must select fewer senders
TINY = CommRLConfig(episodes=48, comm_cost=20.0, policy_learning_rate=0.03, checkpoint_every=24)


#: XLA options for functions compiled only for one check
FAST_COMPILE = {"xla_backend_optimization_level": 0}


def leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(eqx.filter(tree, eqx.is_array))]


def assert_same(a, b):
    for x, y in zip(leaves(a), leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)


def toy_observation(n, key=0):
    k1, k2 = jax.random.split(jax.random.PRNGKey(key))
    return Observation(jax.random.normal(k1, (n, 2)), 3.0 * jax.random.normal(k2, (n, n, 2)))


def test_selection_respects_degree_bound_links_and_absent_agents():
    n, slots = 6, 3
    policy = CommPolicy(PolicyConfig(2, 2, rounds=2, slots=slots), key=jax.random.PRNGKey(1))
    present = jnp.array([True, True, True, True, False, True])
    links = present[:, None] & present[None, :] & ~jnp.eye(n, dtype=bool)
    links = links.at[0, 1].set(False).at[2, 3].set(False)  # two broken links
    obs = toy_observation(n)
    sample = jax.jit(jax.vmap(lambda k: policy.sample(k, obs, links)), compiler_options=FAST_COMPILE)
    selections, log_probs = sample(jax.random.split(jax.random.PRNGKey(2), 500))
    assert selections.shape == (500, 2, n, n)
    assert not np.any(np.asarray(selections) & ~np.asarray(links))  # only usable links, never absent agent 4
    in_degree = np.asarray(selections).sum(axis=-1)
    assert in_degree.max() <= slots and in_degree[:, :, 4].max() == 0
    assert in_degree.max() == slots  # the bound is reached, so the check above can fail
    assert np.all(np.isfinite(np.asarray(log_probs)))
    greedy, _ = policy.with_greedy().sample(jax.random.PRNGKey(3), obs, links)
    assert not np.any(np.asarray(greedy) & ~np.asarray(links))
    assert np.asarray(greedy).sum(axis=-1).max() <= slots


def test_sampling_follows_the_policy_probabilities():
    n = 5
    policy = CommPolicy(PolicyConfig(2, 2, rounds=1, slots=1), key=jax.random.PRNGKey(4))
    links = ~jnp.eye(n, dtype=bool)
    obs = toy_observation(n, key=5)
    expected = np.exp(np.asarray(policy.log_probs(obs, links))[0, 0, :, :n])  # P(slot picks j)
    selections, _ = jax.jit(jax.vmap(lambda k: policy.sample(k, obs, links)))(
        jax.random.split(jax.random.PRNGKey(6), 20000))
    frequency = np.asarray(selections)[:, 0].mean(axis=0)
    np.testing.assert_allclose(frequency, expected, atol=0.015)
    assert expected.max() - expected[~np.eye(n, dtype=bool)].min() > 0.05  # not uniform: a real check


def test_score_function_gradient_equals_the_exact_gradient_on_a_bernoulli():
    """Receiver 0 can hear only agent 1: one slot chooses 'agent 1' or 'nobody', a Bernoulli.

    The cost is 3 when agent 1 is chosen and 1 otherwise, so ``E[c] = 1 + 2 p`` and the exact
    gradient is ``2 ∇p``; the estimator's mean over many samples must match it.
    """
    policy = CommPolicy(PolicyConfig(2, 2, rounds=1, slots=1), key=jax.random.PRNGKey(7))
    links = jnp.array([[False, True], [False, False]])
    obs = toy_observation(2, key=8)

    def exact(p):
        chosen = jnp.exp(p.log_probs(obs, links)[0, 0, 0, 1])
        return 1.0 + 2.0 * chosen

    def surrogate(p, keys):
        def one(k):
            selection, log_prob = p.sample(k, obs, links)
            return log_prob, jnp.where(selection[0, 0, 1], 3.0, 1.0)
        log_probs, costs = jax.vmap(one)(keys)
        return reinforce_surrogate(log_probs[:, None], jax.lax.stop_gradient(costs)[:, None])

    want = leaves(eqx.filter_grad(exact)(policy))
    got = leaves(eqx.filter_jit(eqx.filter_grad(surrogate))(policy, jax.random.split(jax.random.PRNGKey(9), 40000)))
    want_flat = np.concatenate([w.ravel() for w in want])
    got_flat = np.concatenate([g.ravel() for g in got])
    assert np.linalg.norm(want_flat) > 0.05
    assert np.linalg.norm(got_flat - want_flat) < 0.05 * np.linalg.norm(want_flat)


def test_the_training_rollout_is_run_episode_with_the_policy_as_mask():
    model, policy = CommRLTrainer(TINY).initial(ENV, 0)
    params = ENV.compact_params(ENV.sample_params(jax.random.PRNGKey(1)), 10)
    key = jax.random.PRNGKey(2)

    @functools.partial(jax.jit, compiler_options=FAST_COMPILE)  # one compilation for both
    def both(m, p):
        return rl_episode(m, p, ENV, params, key, train=False), run_episode(m, ENV, p, params, key, train=False)

    mine, theirs = both(model, policy)
    np.testing.assert_allclose(float(mine.loss), float(theirs.loss), rtol=1e-6)
    np.testing.assert_allclose(float(mine.max_in_degree), float(theirs.max_in_degree))
    assert mine.log_probs.shape == (ENV.horizon,) and np.all(np.asarray(mine.log_probs) < 0)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    model, policy = CommRLTrainer(TINY).fit(ENV, seed=0, checkpoint_dir=out)
    return model, policy, out


def test_policy_gradient_lowers_the_communication_cost(uninterrupted):
    history = np.array(read_state(uninterrupted[2])["history"])  # episodes, loss, in, out per update
    assert history.shape == (TINY.episodes // TINY.batch_size, 4)
    first, last = history[:3].mean(axis=0), history[-3:].mean(axis=0)
    # the per-step cost weighs degree by 20 against a loss of about 17 per step: the
    # selections must become sparser (they start near the bound of 5 senders)
    assert first[2] > 3.5
    assert last[2] < first[2] - 1.0
    assert last[2] + last[3] < first[2] + first[3] - 2.0


def test_resume_equals_uninterrupted(uninterrupted, tmp_path):
    CommRLTrainer(replace(TINY, episodes=24)).fit(ENV, seed=0, checkpoint_dir=tmp_path)
    assert read_state(tmp_path)["episodes_done"] == 24
    model, policy = CommRLTrainer(TINY).fit(ENV, seed=0, checkpoint_dir=tmp_path, resume=True)
    assert_same(model, uninterrupted[0])
    assert_same(policy, uninterrupted[1])
    loaded_model, loaded_policy, state = load_rl(tmp_path)
    assert_same(loaded_model, model)
    assert_same(loaded_policy, policy)
    assert state["episodes_done"] == 48 and state["complete"] and state["baseline"] == "rl-comm"
    with pytest.raises(UserInputError, match="comm_cost"):
        CommRLTrainer(replace(TINY, comm_cost=1.0)).fit(ENV, seed=0, checkpoint_dir=tmp_path, resume=True)
    with pytest.raises(UserInputError, match="already holds"):
        CommRLTrainer(TINY).fit(ENV, seed=0, checkpoint_dir=tmp_path)


def test_bad_settings_are_user_errors():
    with pytest.raises(UserInputError, match="samples"):
        CommRLTrainer(CommRLConfig(samples=1))
    with pytest.raises(UserInputError, match="comm_cost"):
        CommRLTrainer(CommRLConfig(comm_cost=-1.0))


def test_bench_row_evaluates_the_trained_policy(uninterrupted, tmp_path):
    import shutil

    from nsrl.bench.comm_methods import COMM_METHODS, CommContext

    assert COMM_METHODS["rl-comm"].run is rl_comm_method
    ctx = CommContext(ENV, tmp_path, train_seed=0, eval_episodes=2, log=lambda _: None)
    shutil.copytree(uninterrupted[2], ctx.model_dir("rl-comm", 48))  # complete: reused, not retrained
    row = rl_comm_method(ctx, 48)
    summary = row.evaluation.summary
    assert row.cached and row.method == "rl-comm" and row.evaluation.degree_bound == 5
    assert 0 < summary["max_in_degree"].mean <= 5
    assert summary["max_out_degree"].mean > 0 and np.isfinite(summary["loss"].mean)
    again = rl_comm_method(ctx, 48)
    assert again.eval_cached and again.evaluation.summary["loss"].mean == summary["loss"].mean


@pytest.mark.parametrize("argv, message", [
    (["--baseline", "rl-comm", "--padded"], "--padded is not available for rl-comm"),
    (["--baseline", "rl-comm", "--batch", "5"], "multiple of --samples"),
    (["--comm-cost", "1"], "only for --baseline rl-comm"),
])
def test_train_comm_rejects_bad_rl_options(argv, message, tmp_path, capsys):
    from nsrl.cli import main

    assert main(["train-comm", "random-cross", "--out", str(tmp_path / "run"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
