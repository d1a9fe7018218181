"""Teacher training by backpropagation through the simulator: episodes, baselines' masks,
evaluation, learning, determinism, checkpoints and resume.

Everything runs on one short-horizon random-cross so that each jitted function compiles once.
"""

from dataclasses import replace

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsrl.envs.multiagent.random_cross import RandomCross
from nsrl.errors import UserInputError
from nsrl.learn.comm_baselines import BaselineMask
from nsrl.learn.comm_checkpoint import load_model, read_state
from nsrl.learn.comm_eval import evaluate_comm
from nsrl.learn.comm_rollout import run_episode
from nsrl.learn.comm_teacher import CommTeacher, CommTeacherConfig
from nsrl.models import CommTransformer, communication_degrees


class ShortCross(RandomCross):
    """random-cross with a 12-step horizon, to keep the tests fast."""

    horizon = 12
    test_settings = ("0", "0,2")
    test_episodes = 2


ENV = ShortCross(name="short-cross")
TINY = CommTeacherConfig(episodes=16, batch_size=4, checkpoint_every=8)


def leaves(model):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_array))]


def assert_same(a, b):
    for x, y in zip(leaves(a), leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    seen = []
    model = CommTeacher(TINY).fit(ENV, seed=3, checkpoint_dir=out, callback=seen.append)
    return model, out, seen


def initial_model(seed=3):
    """The model ``fit`` starts from."""
    return CommTransformer(CommTeacher(TINY).transformer_config(ENV), key=jax.random.PRNGKey(seed))


@pytest.fixture(scope="module")
def initial_evaluation():
    return evaluate_comm(ENV, initial_model(), "tf-full")


def test_training_lowers_the_test_loss(uninterrupted, initial_evaluation):
    trained = evaluate_comm(ENV, uninterrupted[0], "tf-full").summary["loss"].mean
    assert trained < initial_evaluation.summary["loss"].mean - 1.0


def test_evaluation_reports_loss_and_degrees_per_setting(initial_evaluation):
    result = initial_evaluation
    assert [s.setting for s in result.settings] == ["0", "0,2"]
    assert [s.episodes for s in result.settings] == [2, 2]
    # soft attention over everyone (10 and 20 real agents); weights ≤ 1e-6 are not edges
    for s, others in zip(result.settings, (9, 19)):
        assert others / 2 < s.metrics["max_in_degree"].mean <= others
        assert 0 < s.metrics["max_out_degree"].mean <= others
    loss = result.summary["loss"]
    assert loss.mean == pytest.approx(np.mean([s.metrics["loss"].mean for s in result.settings]))
    assert loss.std == pytest.approx(np.sqrt(np.mean([s.metrics["loss"].std ** 2 for s in result.settings])))
    parts = sum(result.settings[1].metrics[n].mean for n in ("distance", "intra_collision", "inter_collision"))
    assert result.settings[1].metrics["loss"].mean == pytest.approx(parts, rel=1e-5)
    assert "mean" in result.to_text() and result.to_dict()["baseline"] == "tf-full"


@pytest.mark.parametrize("baseline,expected_in", [("tf-full", 19), ("hard-attn", 5), ("dist", 5),
                                                  ("no-comm", 0)])
def test_each_baselines_mask_bounds_the_in_degree(baseline, expected_in):
    params = ENV.sample_params(jax.random.PRNGKey(1), "0,2")
    state = ENV.init(params)
    obs = ENV.observe(jax.random.PRNGKey(2), state, params)
    links = ENV.links(jax.random.PRNGKey(3), params)
    mask = BaselineMask(baseline, 5)(jax.random.PRNGKey(4), state, obs, params, links)
    _, attention = initial_model()(obs.node, obs.edge, mask)
    real = np.asarray(params["agent_mask"])
    listened = np.asarray(attention[0] > 0)
    assert np.all(listened[real].sum(axis=1) == expected_in) and not listened[~real].any()
    assert not listened[:, ~real].any()
    max_in, max_out = communication_degrees(attention, params["agent_mask"])
    assert float(max_in) <= expected_in and float(max_out) <= 19
    if baseline == "dist":  # the 5 nearest by true distance
        chosen = np.flatnonzero(np.asarray(attention[0, 0]) > 0)
        gaps = np.linalg.norm(np.asarray(state) - np.asarray(state[0]), axis=1)
        gaps[~np.asarray(params["agent_mask"])] = np.inf
        gaps[0] = np.inf
        assert set(chosen) == set(np.argsort(gaps)[:5])


@jax.jit
def episode_and_start_gradients(params):
    """Stats of one episode and d loss / d start, without and with the per-step gradient cut."""
    model, mask = initial_model(), BaselineMask("tf-full", 5)

    def loss(start, bptt):
        stats = run_episode(model, ENV, mask, dict(params, start=start), jax.random.PRNGKey(5),
                            train=False, bptt=bptt)
        return stats.loss, stats

    return [jax.grad(loss, has_aux=True)(params["start"], b) for b in ("episode", "step")]


def test_padded_agents_do_not_change_an_episode():
    params = ENV.sample_params(jax.random.PRNGKey(1), "0,2")
    real = params["agent_mask"][:, None]
    junk = 5.0 * jax.random.normal(jax.random.PRNGKey(2), (40, 2))
    moved = dict(params, start=jnp.where(real, params["start"], junk),
                 goals=jnp.where(real, params["goals"], -junk))
    (grad_a, a), _ = episode_and_start_gradients(params)
    (grad_b, b), _ = episode_and_start_gradients(moved)
    assert float(a.loss) == float(b.loss)
    assert float(a.max_in_degree) == float(b.max_in_degree) > 9
    assert float(a.max_out_degree) == float(b.max_out_degree)
    rows = np.asarray(real[:, 0])
    np.testing.assert_array_equal(np.asarray(grad_a)[rows], np.asarray(grad_b)[rows])


def test_step_mode_cuts_the_gradient_through_the_state():
    params = ENV.sample_params(jax.random.PRNGKey(1), "0,2")
    (through, episode), (cut, step) = episode_and_start_gradients(params)
    assert float(episode.loss) == float(step.loss)
    assert float(jnp.abs(through).sum()) > 0 and float(jnp.abs(cut).sum()) == 0

def test_compacted_params_keep_the_real_agents_in_slot_order():
    params = ENV.sample_params(jax.random.PRNGKey(1), "0,2")
    compact = ENV.compact_params(params, 20)
    rows = np.flatnonzero(np.asarray(params["agent_mask"]))
    assert rows.tolist() == list(range(10)) + list(range(20, 30))
    for name in ("start", "goals", "group", "agent_mask"):
        np.testing.assert_array_equal(np.asarray(compact[name]), np.asarray(params[name])[rows])
    assert ENV.compact_params(params, 40) is params


class QuietShortCross(ShortCross):
    """ShortCross without observation noise: episodes are deterministic given the model."""

    noise_std = 0.0


def test_compacted_agents_train_on_the_same_episodes():
    # Without noise and dropout nothing random depends on the slot count, so one update on
    # per-count compacted episodes equals one on the padded vmap batch.
    env = QuietShortCross(name="quiet-short-cross")
    config = replace(TINY, episodes=4, dropout=0.0)
    seen_compact, seen_padded = [], []
    compact = CommTeacher(config).fit(env, seed=3, callback=seen_compact.append)
    padded = CommTeacher(replace(config, compact_agents=False)).fit(env, seed=3, callback=seen_padded.append)
    np.testing.assert_allclose(seen_compact[0].loss_per_step, seen_padded[0].loss_per_step, rtol=1e-5)
    for x, y in zip(leaves(compact), leaves(padded), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-6)
    assert any(not np.array_equal(x, y) for x, y in zip(leaves(compact), leaves(initial_model())))


def test_progress_and_checkpoint_state(uninterrupted):
    _, out, seen = uninterrupted
    assert [p.episodes_done for p in seen] == [4, 8, 12, 16]
    assert all(p.episodes_total == 16 and np.isfinite(p.loss_per_step) for p in seen)
    state = read_state(out)
    assert state["format"] == "nsrl.comm-teacher/1"
    assert (state["task"], state["baseline"], state["seed"]) == ("short-cross", "tf-full", 3)
    assert state["episodes_done"] == 16 and state["updates_done"] == 4 and state["complete"]
    assert [h[0] for h in state["history"]] == [4, 8, 12, 16]
    assert {p.name for p in out.iterdir()} == {"state.json", "model.eqx", "optimizer.eqx"}


def test_saved_model_is_the_trained_one(uninterrupted):
    model, out, _ = uninterrupted
    loaded, _ = load_model(out)
    assert_same(model, loaded)


def test_same_seed_same_parameters_and_another_seed_differs(uninterrupted):
    model, _, _ = uninterrupted
    assert_same(model, CommTeacher(TINY).fit(ENV, seed=3))
    other = CommTeacher(TINY).fit(ENV, seed=4)
    assert any(not np.array_equal(x, y) for x, y in zip(leaves(model), leaves(other)))


def test_resume_gives_the_parameters_of_an_uninterrupted_run(tmp_path, uninterrupted):
    model, _, seen = uninterrupted
    # An "interrupted" run stops after 8 episodes with its checkpoint written.
    CommTeacher(replace(TINY, episodes=8)).fit(ENV, seed=3, checkpoint_dir=tmp_path)
    assert read_state(tmp_path)["episodes_done"] == 8
    resumed_seen = []
    resumed = CommTeacher(TINY).fit(ENV, seed=3, checkpoint_dir=tmp_path, resume=True,
                                    callback=resumed_seen.append)
    assert [p.episodes_done for p in resumed_seen] == [12, 16]
    assert_same(model, resumed)
    assert [p.loss_per_step for p in resumed_seen] == [p.loss_per_step for p in seen[2:]]


def test_ctrl_c_keeps_the_last_finished_update(tmp_path, uninterrupted):
    def interrupt(progress):
        if progress.episodes_done == 8:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):  # no periodic checkpoint before the interruption
        CommTeacher(replace(TINY, checkpoint_every=1000)).fit(
            ENV, seed=3, checkpoint_dir=tmp_path, callback=interrupt)
    assert read_state(tmp_path)["episodes_done"] == 8
    resumed = CommTeacher(TINY).fit(ENV, seed=3, checkpoint_dir=tmp_path, resume=True)
    assert_same(uninterrupted[0], resumed)


def test_refuses_to_overwrite_or_to_resume_something_else(tmp_path, uninterrupted):
    _, out, _ = uninterrupted
    with pytest.raises(UserInputError, match="already holds a checkpoint"):
        CommTeacher(TINY).fit(ENV, seed=3, checkpoint_dir=out)
    with pytest.raises(UserInputError, match="seed"):
        CommTeacher(TINY).fit(ENV, seed=5, checkpoint_dir=out, resume=True)
    with pytest.raises(UserInputError, match="baseline"):
        CommTeacher(replace(TINY, baseline="dist")).fit(ENV, seed=3, checkpoint_dir=out, resume=True)
    with pytest.raises(UserInputError, match="nothing to resume"):
        CommTeacher(TINY).fit(ENV, seed=3, checkpoint_dir=tmp_path / "empty", resume=True)


@pytest.mark.parametrize("change,match", [({"baseline": "hard-attn"}, "eval-comm"),
                                          ({"baseline": "gcn"}, "cannot train"),
                                          ({"batch_size": 0}, "batch_size"),
                                          ({"episodes": 0}, "episodes"),
                                          ({"dropout": 1.0}, "dropout")])
def test_bad_settings_are_user_errors(change, match):
    with pytest.raises(UserInputError, match=match):
        CommTeacher(replace(TINY, **change))


def test_default_budget_is_the_papers_and_rounds_to_whole_batches():
    from nsrl.envs.multiagent import make

    assert CommTeacher().total_episodes(make("random-cross")) == 10_000
    assert CommTeacher(CommTeacherConfig(baseline="dist")).total_episodes(make("random-grid")) == 5000
    assert CommTeacher(replace(TINY, episodes=10)).total_episodes(ENV) == 12


@pytest.mark.parametrize("threads", [1, 3])
def test_threaded_gradients_give_the_same_model(uninterrupted, threads):
    # The uninterrupted run used the default thread count; any other count computes the same
    # per-episode gradients and averages them in episode order, so the model is bit-identical.
    model, _, _ = uninterrupted
    other = CommTeacher(replace(TINY, parallel_episodes=threads)).fit(ENV, seed=3)
    for x, y in zip(leaves(model), leaves(other), strict=True):
        np.testing.assert_array_equal(x, y)


def test_parallel_episodes_must_be_positive():
    with pytest.raises(UserInputError, match="parallel_episodes"):
        CommTeacher(replace(TINY, parallel_episodes=0))


def test_training_refuses_a_task_where_every_link_fails():
    with pytest.raises(UserInputError, match="every communication link fails"):
        CommTeacher(TINY).fit(ShortCross(name="dead-links", link_failure=1.0), seed=0)
