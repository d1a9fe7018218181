"""Closed-loop episodes and evaluation: masks per baseline, padding, gradient cuts."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsrl.envs.multiagent.random_cross import RandomCross
from nsrl.envs.multiagent.unlabeled_goals import UnlabeledGoals
from nsrl.learn.comm_baselines import BaselineMask
from nsrl.learn.comm_eval import evaluate_comm
from nsrl.learn.comm_rollout import run_episode
from nsrl.models import CommTransformer, TransformerConfig


class ShortCross(RandomCross):
    horizon = 6
    test_settings = ("0", "0,2")
    test_episodes = 2


ENV = ShortCross(name="short-cross-eval")
MODEL = CommTransformer(TransformerConfig(2, 2, 2, 1), key=jax.random.PRNGKey(0))


@pytest.mark.parametrize("baseline,in_degrees,out_positive", [
    ("tf-full", [9, 19], True), ("hard-attn", [5, 5], True), ("dist", [5, 5], True),
    ("no-comm", [0, 0], False)])
def test_degrees_of_each_baseline(baseline, in_degrees, out_positive):
    result = evaluate_comm(ENV, MODEL, baseline)
    assert [s.setting for s in result.settings] == ["0", "0,2"]
    assert [s.metrics["max_in_degree"].mean for s in result.settings] == in_degrees
    out = [s.metrics["max_out_degree"].mean for s in result.settings]
    assert all(o >= i for o, i in zip(out, in_degrees)) if out_positive else out == [0, 0]
    summary = result.summary
    assert summary["loss"].mean == pytest.approx(np.mean([s.metrics["loss"].mean for s in result.settings]))
    assert set(summary) == {"loss", "max_in_degree", "max_out_degree", "distance",
                            "intra_collision", "inter_collision"}
    assert "mean" in result.to_text() and result.to_dict()["baseline"] == baseline


def test_padded_agents_do_not_change_an_episode():
    params = ENV.sample_params(jax.random.PRNGKey(1), "0,2")
    real = params["agent_mask"][:, None]
    junk = 5.0 * jax.random.normal(jax.random.PRNGKey(2), (40, 2))
    moved = dict(params, start=jnp.where(real, params["start"], junk),
                 goals=jnp.where(real, params["goals"], -junk))
    episode = jax.jit(lambda p: run_episode(MODEL, ENV, BaselineMask("tf-full", 5), p,
                                            jax.random.PRNGKey(3), train=True))
    a, b = episode(params), episode(moved)
    assert float(a.loss) == float(b.loss)
    assert float(a.max_out_degree) == float(b.max_out_degree) == 19


def test_step_mode_cuts_the_gradient_through_the_state():
    env = UnlabeledGoals()
    env.horizon = 4
    model = CommTransformer(TransformerConfig(22, 2, 10, 2), key=jax.random.PRNGKey(0))
    params = env.sample_params(jax.random.PRNGKey(4))
    mask = BaselineMask("tf-full", 5)

    def loss(start, bptt):
        return run_episode(model, env, mask, dict(params, start=start), jax.random.PRNGKey(5),
                           train=False, bptt=bptt).loss

    through = jax.grad(loss)(params["start"], "episode")
    cut = jax.grad(loss)(params["start"], "step")
    assert float(jnp.abs(through).sum()) > 0 and float(jnp.abs(cut).sum()) == 0
    assert float(loss(params["start"], "episode")) == float(loss(params["start"], "step"))
