"""``nsrl train`` flags reach the learner's configuration."""

from __future__ import annotations

from nsrl.cli import build_parser
from nsrl.cli.train_cmd import config_from_args
from nsrl.envs import make
from nsrl.learn.adaptive import DEFAULT_REFINE_GENERATIONS


def _config(*argv: str):
    args = build_parser().parse_args(["train", *argv])
    env = make(args.env)
    return config_from_args(args, env).resolved(env)


def test_policy_class_flags_replace_the_benchmark_defaults():
    default = _config("mountain_car", "--out", "unused")
    assert (default.num_modes, default.guard_atoms, default.segments, default.steps_per_segment,
            default.time_weight, default.fallback_guard_atoms) == (2, 1, 6, 50, 0.001, 2)
    cfg = _config("mountain_car", "--out", "unused", "--modes", "3", "--guard-depth", "2", "--segments", "4",
                  "--steps-per-segment", "25", "--time-weight", "0")
    assert (cfg.num_modes, cfg.guard_atoms, cfg.segments, cfg.steps_per_segment, cfg.time_weight) == (3, 2, 4, 25, 0.0)
    # the student fits what the run was configured with; a fallback no larger than the depth is dropped
    assert (cfg.student.num_modes, cfg.student.guard_atoms) == (3, 2)
    assert cfg.fallback_guard_atoms is None


def test_fallback_guard_depth_flag():
    assert _config("mountain_car", "--out", "unused", "--fallback-guard-depth", "off").fallback_guard_atoms is None
    assert _config("mountain_car", "--out", "unused", "--fallback-guard-depth", "3").fallback_guard_atoms == 3
    assert _config("acrobot", "--out", "unused").fallback_guard_atoms is None
    assert _config("acrobot", "--out", "unused", "--guard-depth", "1",
                   "--fallback-guard-depth", "2").fallback_guard_atoms == 2


def test_objective_weight_flag_and_benchmark_defaults():
    # the swimmer leaves its shaping objective out of the task loss; the others keep it whole
    assert _config("swimmer", "--out", "unused").objective_weight == 0.0
    assert _config("quad", "--out", "unused").objective_weight == 1.0
    assert _config("swimmer", "--out", "unused", "--objective-weight", "0.5").objective_weight == 0.5
    import pytest

    from nsrl.errors import UserInputError
    from nsrl.learn.adaptive import AdaptiveConfig
    with pytest.raises(UserInputError, match="objective weight"):
        AdaptiveConfig(objective_weight=float("nan")).resolved(make("quad"))


def test_restart_cost_flag_and_the_swimmer_default():
    assert _config("swimmer", "--out", "unused").restart_cost is None
    assert _config("pendulum", "--out", "unused").restart_cost == 1.0
    assert _config("swimmer", "--out", "unused", "--restart-cost", "2.5").restart_cost == 2.5
    assert _config("pendulum", "--out", "unused", "--restart-cost", "off").restart_cost is None


def test_the_swimmer_learns_toward_20_units_and_stops_once_solved_and_stalled():
    """Session 30: the loop aims past the training split's goal of 8, keeps the student that
    swims farthest, and stops one iteration after it last improved once it solves the split."""
    cfg = _config("swimmer", "--out", "unused")
    assert cfg.learn_params == (("distance", 20.0),) and cfg.solved_patience == 1 and cfg.max_iterations == 8
    assert _config("swimmer", "--out", "unused", "--learn-param", "none").learn_params == ()
    assert _config("swimmer", "--out", "unused", "--solved-patience", "off").solved_patience is None
    assert _config("pendulum", "--out", "unused").solved_patience is None
    assert _config("pendulum", "--out", "unused", "--solved-patience", "2").solved_patience == 2
    assert _config("pendulum", "--out", "unused").learn_params == ()


def test_refine_generations_flag_sets_the_refinement():
    assert _config("acrobot", "--out", "unused").refine.generations == DEFAULT_REFINE_GENERATIONS == 40
    assert _config("acrobot", "--out", "unused", "--refine-generations", "0").refine.generations == 0
    assert _config("swimmer", "--out", "unused", "--refine-generations", "3").refine.generations == 3


def test_a_refined_run_reports_the_refinement(tmp_path):
    """One refinement generation after a one-iteration run: eval.json and the policy's
    provenance say what it did, and it was kept exactly when it did better on the
    acceptance episodes."""
    import json

    from nsrl.cli import main
    from nsrl.programs.statemachine import StateMachine

    tiny = ["--max-iterations", "1", "--teachers", "2", "--teacher-restarts", "4", "--teacher-steps", "2",
            "--reference-samples", "4", "--rho", "2", "--validation-rollouts", "8", "--eval-rollouts", "4",
            "--no-plots", "--quiet"]
    assert main(["train", "mountain_car", "--out", str(tmp_path), *tiny, "--refine-generations", "1",
                 "--guard-search", "0"]) == 0
    report = json.loads((tmp_path / "eval.json").read_text())["refinement"]
    assert report["generations"] == 1 and report["accepted"] in (True, False)
    assert report["accepted"] == (report["loss_after"] < report["loss_before"]
                                  and report["success_after"] >= report["success_before"])
    provenance = StateMachine.load(tmp_path / "policy.json").provenance
    assert provenance["refinement"] == report
    assert provenance["config"]["refine"]["generations"] == 1


def test_loop_split_flag_and_the_quad_po_default():
    """--loop-split sets the rounds (1 for the quad_po, elsewhere 0); the quad_po's post-processing
    keeps a clearance of 0.75 to its tunnel, its teaching loop and its test none."""
    import pytest

    from nsrl.errors import UserInputError

    assert _config("quad_po", "--out", "unused").refine.loop_split_rounds == 1
    assert _config("quad_po", "--out", "unused").refine.learn_params == (("clearance", 0.75),)
    assert _config("quad_po", "--out", "unused").learn_params == ()
    assert _config("quad", "--out", "unused").refine.loop_split_rounds == 0
    assert _config("quad_po", "--out", "unused", "--loop-split", "0").refine.loop_split_rounds == 0
    assert _config("pendulum", "--out", "unused", "--loop-split", "3").refine.loop_split_rounds == 3
    with pytest.raises(UserInputError, match="--loop-split"):
        _config("quad_po", "--out", "unused", "--loop-split", "-1")


def test_guard_search_flag_and_its_report(tmp_path):
    """--guard-search sets the rounds (4 for the quad, 2 for the mountain car, elsewhere 0); a tiny run with
    it reports what the search did in eval.json and in the policy's provenance."""
    import json

    import pytest

    from nsrl.cli import main
    from nsrl.errors import UserInputError
    from nsrl.programs.statemachine import StateMachine

    assert _config("quad", "--out", "unused").refine.guard_search_rounds == 4
    assert _config("mountain_car", "--out", "unused").refine.guard_search_rounds == 2
    assert _config("pendulum", "--out", "unused").refine.guard_search_rounds == 0
    assert _config("quad", "--out", "unused", "--guard-search", "0").refine.guard_search_rounds == 0
    with pytest.raises(UserInputError, match="--guard-search"):
        _config("quad", "--out", "unused", "--guard-search", "-1")
    assert _config("quad", "--out", "unused").refine.max_switches == 24
    assert _config("quad", "--out", "unused", "--refine-switches", "off").refine.max_switches is None
    assert _config("acrobot", "--out", "unused", "--refine-switches", "30").refine.max_switches == 30
    # the quad's new atoms read its four sensors, not its position
    assert _config("quad", "--out", "unused").refine.guard_search_features == (
        "5dy_floor", "5dy_ceiling", "dx_ceiling", "dx_floor")
    assert _config("quad", "--out", "unused", "--guard-search-features", "all").refine.guard_search_features is None
    # and so do the loop's guards
    assert _config("quad", "--out", "unused").student.guard_features == (1, 2, 3, 4)
    with pytest.raises(UserInputError, match="unknown guard feature 'y'"):
        _config("quad", "--out", "unused", "--guard-search-features", "y")
    tiny = ["--max-iterations", "1", "--teachers", "2", "--teacher-restarts", "4", "--teacher-steps", "2",
            "--reference-samples", "4", "--rho", "2", "--validation-rollouts", "8", "--eval-rollouts", "4",
            "--no-plots", "--quiet"]
    assert main(["train", "mountain_car", "--out", str(tmp_path), *tiny, "--refine-generations", "0",
                 "--guard-search", "1"]) == 0
    report = json.loads((tmp_path / "eval.json").read_text())
    assert report["refinement"] is None
    search = report["guard_search"]
    assert search["candidates_scored"] > 0 and len(search["rewrites"]) <= 1
    if search["accepted"]:
        assert search["rewrites"] and search["accept_loss_after"] < search["accept_loss_before"]
    if not search["rewrites"]:
        assert not search["accepted"] and search["accept_loss_before"] is None
    assert StateMachine.load(tmp_path / "policy.json").provenance["guard_search"] == search


def test_guard_features_and_validation_switch_flags():
    # the cartpole's guards read the pole and its validation episodes allow 166 switches
    default = _config("cartpole", "--out", "unused")
    assert default.guard_features == ("10theta", "5omega") and default.student.guard_features == (2, 3)
    assert default.validation_switches == 166
    cfg = _config("cartpole", "--out", "unused", "--guard-features", "all", "--validation-switches", "off")
    assert cfg.guard_features is None and cfg.student.guard_features is None and cfg.validation_switches is None
    cfg = _config("car", "--out", "unused", "--guard-features", "d1,5theta", "--validation-switches", "30")
    assert cfg.student.guard_features == (2, 3) and cfg.validation_switches == 30
    assert _config("car", "--out", "unused").student.guard_features is None
    assert _config("cartpole", "--out", "unused").learn_params == (("angle_limit", 0.13),)
    assert _config("cartpole", "--out", "unused", "--learn-param", "none").learn_params == ()
    # the cartpole's post-processing scores its episodes at a tighter angle limit, with two guard rewrites
    cfg = _config("cartpole", "--out", "unused")
    assert cfg.refine.learn_params == (("angle_limit", 0.08),) and cfg.refine.guard_search_rounds == 2
    assert _config("cartpole", "--out", "unused", "--learn-param", "angle_limit=0.18",
                   "--learn-param", "length=0.4:0.6").learn_params == (("angle_limit", 0.18), ("length", (0.4, 0.6)))
    # post-processing episodes only: the loop's learn_params stay
    cfg = _config("quad", "--out", "unused")
    assert cfg.refine.learn_params == (("infinite", 1.0), ("segments", (30.0, 40.0)))  # the quad's default
    assert cfg.learn_params == ()
    assert _config("quad", "--out", "unused", "--refine-param", "segments=30").refine.learn_params == (
        ("segments", 30.0),)
    assert _config("quad", "--out", "unused", "--refine-param", "none").refine.learn_params == ()


def test_best_of_flag_and_its_report(tmp_path):
    """``--best-of 2`` learns twice; eval.json and the provenance list both runs, one kept."""
    import json

    import pytest

    from nsrl.cli import main
    from nsrl.errors import UserInputError
    from nsrl.programs.statemachine import StateMachine

    assert _config("mountain_car", "--out", "unused").best_of == 1
    assert _config("mountain_car", "--out", "unused", "--best-of", "3").best_of == 3
    with pytest.raises(UserInputError, match="--best-of must be positive"):
        _config("mountain_car", "--out", "unused", "--best-of", "0")
    tiny = ["--max-iterations", "1", "--teachers", "2", "--teacher-restarts", "4", "--teacher-steps", "2",
            "--reference-samples", "4", "--rho", "2", "--validation-rollouts", "8", "--eval-rollouts", "4",
            "--refine-generations", "0", "--guard-search", "0", "--no-plots", "--quiet"]
    assert main(["train", "mountain_car", "--out", str(tmp_path), *tiny, "--best-of", "2"]) == 0
    report = json.loads((tmp_path / "eval.json").read_text())
    assert [r["run"] for r in report["runs"]] == [0, 1]
    assert [r["kept"] for r in report["runs"]].count(True) == 1
    assert "selection" in report["seconds"]
    assert StateMachine.load(tmp_path / "policy.json").provenance["runs"] == report["runs"]



def test_the_acrobot_keeps_the_best_of_four_runs_of_velocity_guards():
    cfg = _config("acrobot", "--out", "unused")
    assert cfg.guard_features == ("theta1_dot", "theta2_dot") and cfg.student.guard_features == (3, 4)
    assert cfg.best_of == 4
    assert _config("acrobot", "--out", "unused", "--best-of", "1", "--guard-features", "all").best_of == 1
    assert _config("pendulum", "--out", "unused").best_of == 1


def test_the_clearance_rewrite_is_on_by_default_and_its_flag_turns_it_off():
    default = _config("car", "--out", "unused")
    assert default.clearance_rewrite and default.clearance_margin == 0.1
    off = _config("car", "--out", "unused", "--no-clearance-rewrite")
    assert not off.clearance_rewrite and off.clearance_margin == 0.1 and off.stroke_end_rewrite


def test_the_stroke_end_rewrite_is_on_by_default_and_its_flag_turns_it_off():
    assert _config("car", "--out", "unused").stroke_end_rewrite
    off = _config("car", "--out", "unused", "--no-stroke-end-rewrite")
    assert not off.stroke_end_rewrite and off.clearance_rewrite and off.clearance_margin == 0.1


def test_guard_centering_is_off_by_default_and_its_flag_turns_it_on():
    for name in ("swimmer", "car"):
        assert not _config(name, "--out", "unused").center_guards
        assert _config(name, "--out", "unused", "--center-guards", "on").center_guards
        assert not _config(name, "--out", "unused", "--center-guards", "off").center_guards


def test_the_single_start_flag_overrides_the_benchmark_default():
    assert _config("car", "--out", "unused").single_start
    assert not _config("car", "--out", "unused", "--single-start", "off").single_start
    assert not _config("pendulum", "--out", "unused").single_start
    assert _config("pendulum", "--out", "unused", "--single-start", "on").single_start
