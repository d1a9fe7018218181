"""Teacher training by backpropagation through the simulator: learning, determinism, resume."""

from dataclasses import replace

import equinox as eqx
import jax
import numpy as np
import pytest

from nsrl.envs.multiagent.random_cross import RandomCross
from nsrl.errors import UserInputError
from nsrl.learn.comm_checkpoint import load_model, read_state
from nsrl.learn.comm_eval import evaluate_comm
from nsrl.learn.comm_teacher import CommTeacher, CommTeacherConfig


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


def test_training_lowers_the_loss():
    config = CommTeacherConfig(episodes=40, batch_size=4, learning_rate=1e-2, dropout=0.0)
    teacher = CommTeacher(config)
    before = CommTeacher(replace(config, episodes=4)).fit(ENV, seed=0)
    after = teacher.fit(ENV, seed=0)
    loss_before = evaluate_comm(ENV, before, "tf-full").summary["loss"].mean
    loss_after = evaluate_comm(ENV, after, "tf-full").summary["loss"].mean
    assert loss_after < 0.9 * loss_before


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
