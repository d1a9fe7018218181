"""Retraining with a communication policy in place: checkpoints, Ctrl-C and resume give the
model of an uninterrupted run, and a checkpoint of another retraining is refused."""

import equinox as eqx
import jax
import numpy as np
import pytest

from nsrl.envs.multiagent.random_cross import RandomCross
from nsrl.errors import UserInputError
from nsrl.learn import attention_synth as synth
from nsrl.learn.attention_pipeline import Communication, mask_digest, retrain_communication
from nsrl.learn.comm_checkpoint import read_state
from nsrl.learn.comm_teacher import CommTeacher
from nsrl.models.neurosymbolic import ProgramMask
from nsrl.models.transformer import CommTransformer
from nsrl.programs.attention import AttentionProgram, feature_map_for


class ShortCross(RandomCross):
    """random-cross with an 8-step horizon, to keep the tests fast."""

    horizon = 8
    test_settings = ("0",)
    test_episodes = 1


ENV = ShortCross(name="short-cross")
EPISODES = 16  # four updates of four episodes; a checkpoint every update (16 // 10 → 4 episodes)


def program(seed: int) -> AttentionProgram:
    fmap = feature_map_for(ENV)
    relaxed = synth.random_relaxed(jax.random.PRNGKey(seed), 2, fmap.dim)
    return AttentionProgram(fmap, (synth.arrays_to_rules(synth.concrete_rules(jax.random.PRNGKey(seed + 1),
                                                                               relaxed, True)),))


def communication(seed: int = 0) -> Communication:
    p = program(seed)
    return Communication("prog", ProgramMask.from_program(p), p, {}, {})


TEACHER = CommTransformer(CommTeacher().transformer_config(ENV), key=jax.random.PRNGKey(1))
STATE = {"task": "random-cross", "seed": 1, "model": TEACHER.config.to_dict(), "teacher": {}, "degree_bound": 5}


def leaves(model):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_array))]


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    model, seconds = retrain_communication(ENV, TEACHER, communication(), EPISODES, out, STATE, progress=False)
    return model, out, seconds


def test_a_finished_retraining_is_saved_complete_and_loaded_again(uninterrupted):
    model, out, seconds = uninterrupted
    state = read_state(out)
    assert state["complete"] and state["episodes_done"] == EPISODES and state["baseline"] == "prog-retrained"
    assert state["mask_digest"] == mask_digest(communication().mask) != mask_digest(communication(5).mask)
    assert seconds > 0
    again, again_seconds = retrain_communication(ENV, TEACHER, communication(), EPISODES, out, STATE,
                                                 progress=False)
    assert again_seconds == pytest.approx(state["elapsed_seconds"])
    for a, b in zip(leaves(model), leaves(again), strict=True):
        np.testing.assert_array_equal(a, b)


def test_ctrl_c_then_resume_gives_the_uninterrupted_model(tmp_path, uninterrupted, monkeypatch):
    from nsrl.learn import attention_pipeline

    def interrupting_bar(total, desc, enabled):
        def update(p):
            if p.episodes_done == 8:
                raise KeyboardInterrupt

        return update

    monkeypatch.setattr(attention_pipeline, "_bar", interrupting_bar)
    with pytest.raises(KeyboardInterrupt):
        retrain_communication(ENV, TEACHER, communication(), EPISODES, tmp_path, STATE, progress=False)
    state = read_state(tmp_path)
    assert state["episodes_done"] == 8 and not state["complete"]
    monkeypatch.undo()
    resumed, _ = retrain_communication(ENV, TEACHER, communication(), EPISODES, tmp_path, STATE, progress=False)
    assert read_state(tmp_path)["complete"]
    for a, b in zip(leaves(uninterrupted[0]), leaves(resumed), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_checkpoint_of_another_retraining_is_refused(uninterrupted):
    _, out, _ = uninterrupted
    with pytest.raises(UserInputError, match="mask_digest"):
        retrain_communication(ENV, TEACHER, communication(5), EPISODES, out, STATE, progress=False)
    with pytest.raises(UserInputError, match="episodes_total"):
        retrain_communication(ENV, TEACHER, communication(), 2 * EPISODES, out, STATE, progress=False)
    with pytest.raises(UserInputError, match="retrain_seed"):
        retrain_communication(ENV, TEACHER, communication(), EPISODES, out, STATE, seed=3, progress=False)
