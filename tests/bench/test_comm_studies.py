"""``nsrl bench comm-study``: generalization, noisy communication, attention maps, input errors.

A 12-step random-grid with one test setting and an untrained (randomly initialised)
transformer: the tests check the studies' plumbing, not what a trained model does.
Compilation dominates the time, so the study results are module fixtures.
"""

from __future__ import annotations

import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsrl.bench.comm import BudgetSpec
from nsrl.bench.comm_methods import COMM_METHODS, CommRow, register_comm_method
from nsrl.bench.comm_studies import (
    StudyModel,
    attention_snapshot,
    check_link_failure,
    generalization_study,
    load_models,
    noise_study,
    parse_group_sizes,
    run_studies,
    variant,
    write_attention_maps,
    write_study,
)
from nsrl.cli import main
from nsrl.envs.multiagent.random_grid import RandomGrid
from nsrl.errors import UserInputError
from nsrl.learn.comm_baselines import BaselineMask
from nsrl.learn.comm_eval import CommEvaluation, evaluate_comm
from nsrl.models.masks import AttentionMask
from nsrl.models.transformer import CommTransformer, TransformerConfig


class TinyGrid(RandomGrid):
    """random-grid with a 12-step horizon and one test setting."""

    horizon = 12
    test_settings = ("rlu",)
    test_episodes = 2


class LinksMask(eqx.Module):
    """Every usable link (tf-full's mask), or none when ``silent`` (no-comm's).

    The flag is an array, so both behaviours run through one compiled evaluation.
    """

    silent: jax.Array

    def __call__(self, key, state, obs, params, links):
        return AttentionMask(links & ~self.silent)


ENV = TinyGrid(name="tiny-grid")
MODEL = CommTransformer(TransformerConfig(2, 2, 2, model_dim=8, ff_dim=8), key=jax.random.PRNGKey(3))
TF_FULL = StudyModel("tf-full", 0, MODEL, LinksMask(jnp.array(False)), 2, "")


@pytest.fixture(scope="module")
def generalization():
    # unequal groups (2, 3, 2) padded to 3 slots each, and the task's own 10 per group
    return generalization_study(ENV, [TF_FULL], ["2,3,2", 10], episodes=2, log=lambda s: None)


@pytest.fixture(scope="module")
def noise():
    # p = 0 is the same environment as 10 per group above: its compiled evaluation is reused
    return noise_study(ENV, [TF_FULL], [0.0, 1.0], episodes=2, log=lambda s: None)


def test_other_group_sizes_give_finite_results_with_the_right_agents(generalization):
    uneven, full = generalization.points
    assert (uneven.value, uneven.active_agents) == ([2, 3, 2], 7)
    assert (full.value, full.active_agents) == ([10, 10, 10], 30)
    for point in generalization.points:
        assert all(math.isfinite(m.mean) and math.isfinite(m.std) for m in point.metrics.values())
        # tf-full listens to every other real agent: padded slots are never partners
        assert point.metrics["max_in_degree"].mean == pytest.approx(point.active_agents - 1)
        assert point.metrics["max_out_degree"].mean == pytest.approx(point.active_agents - 1)
        loss = point.metrics["loss"].mean
        assert loss > 0
        assert point.metrics["loss_per_agent"].mean == pytest.approx(loss / point.active_agents)


def test_every_link_failing_is_the_same_model_without_communication(noise):
    # the same model and episodes with no messages at all (the no-comm mask), on the p = 0 variant
    reference = evaluate_comm(variant(ENV, link_failure=0.0), MODEL, "no-comm", 2, episodes=2, seed=0,
                              mask_fn=LinksMask(jnp.array(True))).summary
    working, broken = noise.points
    assert [working.value, broken.value] == [0.0, 1.0]
    assert broken.metrics["loss"].mean == pytest.approx(reference["loss"].mean, rel=1e-6)
    assert broken.metrics["max_in_degree"].mean == 0 and broken.metrics["max_out_degree"].mean == 0
    # with working links the messages change the actions, so the check above can fail
    assert working.metrics["max_in_degree"].mean == pytest.approx(29)
    assert abs(working.metrics["loss"].mean - reference["loss"].mean) > 1e-3


def test_studies_write_json_markdown_and_plots(generalization, noise, tmp_path):
    for result in (generalization, noise):
        paths = write_study(result, tmp_path)
        assert [p.name for p in paths] == [f"{result.study}.{ext}" for ext in ("json", "md", "png")]
        data = json.loads(paths[0].read_text())
        assert [p["value"] for p in data["points"]] == [p.value for p in result.points]
        table = paths[1].read_text()
        assert table.count("| tf-full | 0 |") == len(result.points)
        assert paths[2].stat().st_size > 1000


def test_attention_maps_are_drawn_from_the_evaluated_episode(tmp_path):
    # the selection (hard-attn) branch of the drawing is covered in tests/viz
    paths = write_attention_maps(ENV, [TF_FULL], tmp_path, receiver=4, step=3)
    assert [p.name for p in paths] == ["attention_map.png", "attention_matrix.png"]
    assert all(p.stat().st_size > 1000 for p in paths)
    snapshot = attention_snapshot(ENV, TF_FULL, step=3)
    soft = snapshot["attention"][0, 4]
    assert soft[4] == 0 and np.count_nonzero(soft) == 29 and soft.sum() == pytest.approx(1.0, rel=1e-5)
    with pytest.raises(UserInputError, match="attention step"):
        attention_snapshot(ENV, TF_FULL, step=ENV.horizon)


def test_models_come_from_the_registry_and_are_never_trained(tmp_path):
    def probe(ctx, episodes):
        evaluation = CommEvaluation(ctx.env.name, "tf-full", 2, [], {})
        return CommRow("study-probe", ctx.env.name, episodes, evaluation, "nowhere", 0.0, True,
                       model=MODEL, mask_fn=BaselineMask("tf-full", 2))

    register_comm_method("study-probe")(probe)
    try:
        (loaded,) = load_models(ENV, ["study-probe"], tmp_path, BudgetSpec(["3"]), log=lambda s: None)
    finally:
        del COMM_METHODS["study-probe"]
    assert (loaded.method, loaded.train_episodes, loaded.degree_bound) == ("study-probe", 3, 2)
    assert loaded.model is MODEL
    with pytest.raises(UserInputError, match="no finished tf-full model"):
        load_models(ENV, ["tf-full"], tmp_path, BudgetSpec(["3"]), log=lambda s: None)
    assert not (tmp_path / "models").exists()


@pytest.mark.parametrize("entry", [0, "0", "1,2", "a", "2,0,2", -3])
def test_bad_group_sizes_are_user_errors(entry):
    with pytest.raises(UserInputError):
        parse_group_sizes(entry)


@pytest.mark.parametrize("p", [-0.1, 1.5, float("nan"), "x"])
def test_link_failure_outside_the_unit_interval_is_a_user_error(p):
    with pytest.raises(UserInputError):
        check_link_failure(p)
    with pytest.raises(UserInputError):
        noise_study(ENV, [TF_FULL], [0.5, p])


def test_studies_check_their_input_before_loading_anything(tmp_path):
    with pytest.raises(UserInputError, match="agents per group"):
        generalization_study(ENV, [TF_FULL], [4, 0])
    with pytest.raises(UserInputError, match="needs random-grid"):
        run_studies("random-cross", ["tf-full"], tmp_path, ["generalization"])
    with pytest.raises(UserInputError, match="unknown study"):
        run_studies("random-grid", ["tf-full"], tmp_path, ["nope"])
    assert parse_group_sizes("2,10,20") == (2, 10, 20) and parse_group_sizes(5) == (5, 5, 5)


@pytest.mark.parametrize("argv, message", [
    (["--agents", "0"], "agents per group"),
    (["--link-failure", "1.5"], "[0, 1]"),
    (["--link-failure", "half"], "expected numbers"),
    (["--studies", "noise", "--methods", "nope"], "unknown method"),
])
def test_cli_bad_input_is_one_line_and_exit_2(argv, message, tmp_path, capsys):
    assert main(["bench", "comm-study", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
