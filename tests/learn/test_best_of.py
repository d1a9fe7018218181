"""Independent learning runs (``AdaptiveConfig.best_of``): the one that does best on fresh
training episodes is kept."""

from dataclasses import replace

import pytest

from nsrl.envs import make
from nsrl.errors import UserInputError
from nsrl.learn.adaptive import RUN_SEED_STRIDE, AdaptiveConfig, AdaptiveTeaching
from nsrl.learn.teacher import TeacherConfig

# One iteration of teachers with two optimizer steps each, depth-1 guards: seeds 0 and 1 of
# the mountain car learn different machines (the guard-fallback test shows that seed 1's do
# not fit), so the two runs score differently.
TINY = AdaptiveConfig(
    num_teachers=3, max_iterations=1, reference_samples=6, rho=3, validation_rollouts=8,
    guard_atoms=1, clearance_margin=None, teacher=TeacherConfig(restarts=6, screen=2, iterations=2),
)


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("best_of")
    return out, AdaptiveTeaching(replace(TINY, best_of=2)).fit(make("mountain_car"), seed=0, checkpoint_dir=out)


def test_the_run_with_the_lowest_selection_loss_is_kept(two_runs):
    _, result = two_runs
    assert [r.seed for r in result.runs] == [0, RUN_SEED_STRIDE]
    assert [r.kept for r in result.runs].count(True) == 1
    kept = next(r for r in result.runs if r.kept)
    assert kept.selection_loss == min(r.selection_loss for r in result.runs)
    assert result.runs[0].selection_loss != result.runs[1].selection_loss
    # The kept machine is what that run's seed learns alone.
    alone = AdaptiveTeaching(TINY).fit(make("mountain_car"), seed=kept.seed)
    assert alone.machine.to_dict() == result.machine.to_dict()
    assert result.summary()["runs"][kept.run]["kept"] is True


def test_every_run_counts_in_the_time(two_runs):
    _, result = two_runs
    assert result.seconds["teacher"] == pytest.approx(sum(r.seconds["teacher"] for r in result.runs))
    assert result.seconds["teacher"] > result.own_seconds["teacher"]
    assert result.seconds["selection"] > 0


def test_each_run_has_its_checkpoint_and_resume_ends_the_same(two_runs):
    out, result = two_runs
    assert (out / "checkpoint.json").exists() and (out / "checkpoint_run1.json").exists()
    resumed = AdaptiveTeaching(replace(TINY, best_of=2)).fit(make("mountain_car"), seed=0, checkpoint_dir=out,
                                                             resume=True)
    assert resumed.machine.to_dict() == result.machine.to_dict()
    assert [r.selection_loss for r in resumed.runs] == pytest.approx([r.selection_loss for r in result.runs])


def test_a_fresh_run_removes_the_checkpoints_of_earlier_runs(tmp_path):
    (tmp_path / "checkpoint_run3.json").write_text("{}")
    AdaptiveTeaching(TINY).fit(make("mountain_car"), seed=0, checkpoint_dir=tmp_path)
    assert not (tmp_path / "checkpoint_run3.json").exists()


def test_a_single_run_records_no_runs():
    result = AdaptiveTeaching(TINY).fit(make("mountain_car"), seed=0)
    assert result.runs == () and "selection" not in result.seconds


def test_no_runs_is_refused():
    with pytest.raises(UserInputError, match="learning runs must be positive"):
        replace(TINY, best_of=0).resolved(make("mountain_car"))
