"""The adaptive-teaching loop on the car with a tiny budget: determinism and resume."""

from dataclasses import replace

import pytest

from nsrl.envs import make
from nsrl.learn.adaptive import AdaptiveConfig, AdaptiveTeaching
from nsrl.learn.teacher import TeacherConfig

TINY = AdaptiveConfig(
    num_teachers=3, max_iterations=2, reference_samples=6, rho=3, validation_rollouts=8,
    teacher=TeacherConfig(restarts=6, screen=2, iterations=8),
)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    return AdaptiveTeaching(TINY).fit(make("car"), seed=3, checkpoint_dir=out)


def test_runs_both_iterations_and_writes_a_machine(uninterrupted):
    assert len(uninterrupted.history) == 2
    machine = uninterrupted.machine
    assert machine.env == "car" and 1 <= machine.num_modes <= 3
    assert all(r.seconds_teacher > 0 for r in uninterrupted.history)
    assert uninterrupted.seconds_before_resume == 0.0


def test_resume_ends_with_the_same_policy(tmp_path, uninterrupted):
    env = make("car")
    # An "interrupted" run: it stops after one iteration with its checkpoint written.
    first = AdaptiveTeaching(replace(TINY, max_iterations=1)).fit(env, seed=3, checkpoint_dir=tmp_path)
    resumed = AdaptiveTeaching(TINY).fit(env, seed=3, checkpoint_dir=tmp_path, resume=True)
    assert resumed.machine.to_dict() == uninterrupted.machine.to_dict()
    # The interrupted process's iteration still counts toward the run's learning time.
    assert resumed.seconds_before_resume == pytest.approx(first.history[0].seconds)
    assert resumed.seconds_before_resume > 0
    assert [r.validation_cost for r in resumed.history] == pytest.approx(
        [r.validation_cost for r in uninterrupted.history])


def test_resume_with_another_seed_is_refused(tmp_path):
    from nsrl.errors import UserInputError

    AdaptiveTeaching(replace(TINY, max_iterations=1)).fit(make("car"), seed=3, checkpoint_dir=tmp_path)
    with pytest.raises(UserInputError, match=r"another seed.*seed \(checkpoint 3, now 4\)"):
        AdaptiveTeaching(TINY).fit(make("car"), seed=4, checkpoint_dir=tmp_path, resume=True)


def test_resume_without_checkpoint_is_a_clear_error(tmp_path):
    from nsrl.errors import UserInputError

    with pytest.raises(UserInputError, match="no checkpoint"):
        AdaptiveTeaching(TINY).fit(make("car"), seed=3, checkpoint_dir=tmp_path, resume=True)


def test_a_checkpoint_from_before_teacher_methods_resumes_as_a_gradient_run(tmp_path, uninterrupted):
    import json
    import shutil

    from nsrl.errors import UserInputError

    env = make("car")
    AdaptiveTeaching(replace(TINY, max_iterations=1)).fit(env, seed=3, checkpoint_dir=tmp_path)
    path = tmp_path / "checkpoint.json"
    state = json.loads(path.read_text())
    for key in ("method", "cem_population", "cem_elites", "cem_sigma"):
        del state["config"]["teacher"][key]
    path.write_text(json.dumps(state))
    cem = tmp_path / "cem"
    shutil.copytree(tmp_path, cem, ignore=shutil.ignore_patterns("cem"))
    resumed = AdaptiveTeaching(TINY).fit(env, seed=3, checkpoint_dir=tmp_path, resume=True)
    assert resumed.machine.to_dict() == uninterrupted.machine.to_dict()
    with pytest.raises(UserInputError, match="configuration"):  # it was not a CEM run
        AdaptiveTeaching(replace(TINY, teacher=replace(TINY.teacher, method="cem"))).fit(
            env, seed=3, checkpoint_dir=cem, resume=True)


def _checkpoint_without(folder, key):
    """A one-iteration checkpoint in ``folder`` as written before setting ``key`` existed;
    returns the value it had."""
    import json

    AdaptiveTeaching(replace(TINY, max_iterations=1)).fit(make("car"), seed=3, checkpoint_dir=folder)
    path = folder / "checkpoint.json"
    state = json.loads(path.read_text())
    value = state["config"].pop(key)
    path.write_text(json.dumps(state))
    return value


def test_a_checkpoint_from_before_objective_weights_resumes_with_the_whole_objective(tmp_path, uninterrupted):
    import json

    from nsrl.errors import UserInputError

    env = make("car")
    assert _checkpoint_without(tmp_path, "objective_weight") == 1.0
    with pytest.raises(UserInputError, match="configuration"):  # it ran with the whole objective
        AdaptiveTeaching(replace(TINY, objective_weight=0.0)).fit(env, seed=3, checkpoint_dir=tmp_path, resume=True)
    resumed = AdaptiveTeaching(TINY).fit(env, seed=3, checkpoint_dir=tmp_path, resume=True)
    assert resumed.machine.to_dict() == uninterrupted.machine.to_dict()


def test_a_checkpoint_from_before_restart_costs_resumes_under_the_reference_rule(tmp_path, uninterrupted):
    import json

    from nsrl.errors import UserInputError

    env = make("car")
    assert _checkpoint_without(tmp_path, "restart_cost") == 1.0
    # the refusal names the setting that differs, with both values
    with pytest.raises(UserInputError, match=r"restart_cost \(checkpoint 1\.0, now None\)"):
        AdaptiveTeaching(replace(TINY, restart_cost=None)).fit(env, seed=3, checkpoint_dir=tmp_path, resume=True)
    resumed = AdaptiveTeaching(TINY).fit(env, seed=3, checkpoint_dir=tmp_path, resume=True)
    assert resumed.machine.to_dict() == uninterrupted.machine.to_dict()


def test_a_finished_run_resumes_under_another_clearance_margin(tmp_path):
    # Tightening runs after the loop: a finished checkpoint re-tightens without learning again.
    env = make("car")
    one = replace(TINY, max_iterations=1)
    first = AdaptiveTeaching(one).fit(env, seed=3, checkpoint_dir=tmp_path)
    untightened = AdaptiveTeaching(replace(one, clearance_margin=None)).fit(
        env, seed=3, checkpoint_dir=tmp_path, resume=True)
    assert untightened.tightened == () and untightened.seconds["tightening"] == 0.0
    assert [r.validation_cost for r in untightened.history] == [r.validation_cost for r in first.history]
    assert untightened.seconds_before_resume == pytest.approx(first.history[0].seconds)
