"""Guard-depth fallback: a run whose students do not fit starts over with larger guards."""

from dataclasses import replace

import pytest

from nsrl.envs import make
from nsrl.errors import UserInputError
from nsrl.learn.adaptive import AdaptiveConfig, AdaptiveTeaching
from nsrl.learn.teacher import TeacherConfig
from nsrl.programs.statemachine import guard_atoms

# One iteration of teachers with two optimizer steps each: on seed 1 no depth-1 student
# solves every validation episode, so the run falls back to depth 2; on seed 0 one does.
TINY = AdaptiveConfig(
    num_teachers=3, max_iterations=1, reference_samples=6, rho=3, validation_rollouts=8,
    guard_atoms=1, fallback_guard_atoms=2, clearance_margin=None,
    teacher=TeacherConfig(restarts=6, screen=2, iterations=2),
)


def test_resolved_keeps_only_a_larger_fallback():
    env = make("mountain_car")
    assert TINY.resolved(env).fallback_guard_atoms == 2
    assert replace(TINY, fallback_guard_atoms=1).resolved(env).fallback_guard_atoms is None
    stages = TINY.resolved(env).attempts()
    assert [s.guard_atoms for s in stages] == [1, 2]
    assert [s.student.guard_atoms for s in stages] == [1, 2]
    assert stages[1].fallback_guard_atoms is None
    with pytest.raises(UserInputError, match="fallback guard depth"):
        replace(TINY, fallback_guard_atoms=0).resolved(env)


def test_the_mountain_car_default_is_depth_1_then_2():
    env = make("mountain_car")
    cfg = AdaptiveConfig.for_env(env).resolved(env)
    assert (cfg.guard_atoms, cfg.fallback_guard_atoms) == (1, 2)
    assert AdaptiveConfig.for_env(make("acrobot")).resolved(make("acrobot")).fallback_guard_atoms is None


@pytest.fixture(scope="module")
def fallen_back(tmp_path_factory):
    out = tmp_path_factory.mktemp("fallback")
    return out, AdaptiveTeaching(TINY).fit(make("mountain_car"), seed=1, checkpoint_dir=out)


def test_an_unfitted_first_attempt_falls_back_to_deeper_guards(fallen_back):
    out, result = fallen_back
    assert len(result.attempts) == 1
    first = result.attempts[0]
    assert first.guard_atoms == 1 and first.best_validation_success < 1.0 and len(first.history) == 1
    assert result.guard_atoms == 2 and len(result.history) == 1
    assert all(len(guard_atoms(t.guard)) <= 2 for t in result.machine.transitions)
    summary = result.summary()
    assert summary["guard_atoms"] == 2
    assert summary["earlier_attempts"][0]["guard_atoms"] == 1
    assert summary["earlier_attempts"][0]["iterations"] == 1
    # The given-up attempt's time counts in the run's.
    assert result.seconds["teacher"] == pytest.approx(
        first.history[0].seconds_teacher + result.history[0].seconds_teacher)
    assert (out / "checkpoint.json").exists() and (out / "checkpoint_guard2.json").exists()


def test_a_first_attempt_that_fits_is_kept(tmp_path):
    result = AdaptiveTeaching(TINY).fit(make("mountain_car"), seed=0, checkpoint_dir=tmp_path)
    assert result.attempts == () and result.guard_atoms == 1
    assert result.history[-1].validation_success == 1.0
    assert all(len(guard_atoms(t.guard)) == 1 for t in result.machine.transitions)
    assert not (tmp_path / "checkpoint_guard2.json").exists()


def test_resume_goes_through_both_attempts_to_the_same_machine(fallen_back):
    out, result = fallen_back
    resumed = AdaptiveTeaching(TINY).fit(make("mountain_car"), seed=1, checkpoint_dir=out, resume=True)
    assert resumed.machine.to_dict() == result.machine.to_dict()
    assert resumed.guard_atoms == 2 and len(resumed.attempts) == 1
    assert resumed.seconds_before_resume == pytest.approx(
        result.attempts[0].history[0].seconds + result.history[0].seconds)


def test_resume_after_the_first_attempt_runs_the_fallback(tmp_path, fallen_back):
    import shutil

    out, result = fallen_back
    # Interrupted before the fallback's first checkpoint: only the first attempt's exists.
    shutil.copytree(out, tmp_path, dirs_exist_ok=True)
    for path in tmp_path.glob("checkpoint_guard2*"):
        path.unlink()
    resumed = AdaptiveTeaching(TINY).fit(make("mountain_car"), seed=1, checkpoint_dir=tmp_path, resume=True)
    assert resumed.machine.to_dict() == result.machine.to_dict()
    assert resumed.seconds_before_resume == pytest.approx(result.attempts[0].history[0].seconds)
    assert (tmp_path / "checkpoint_guard2.json").exists()


def test_a_fresh_run_removes_a_stale_fallback_checkpoint(tmp_path):
    stale = tmp_path / "checkpoint_guard2.json"
    stale.write_text("{}")
    cfg = replace(TINY, fallback_guard_atoms=None)
    AdaptiveTeaching(cfg).fit(make("mountain_car"), seed=0, checkpoint_dir=tmp_path)
    assert not stale.exists()
