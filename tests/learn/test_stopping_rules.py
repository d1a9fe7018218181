"""The teaching loop's stopping and restart rules (reference §2.5), on a stand-in run."""

from types import SimpleNamespace

import pytest

from nsrl.envs import make
from nsrl.learn.adaptive import AdaptiveConfig, _Run
from nsrl.errors import UserInputError


def _after(cfg: AdaptiveConfig, costs: list[float], successes: list[float] | None = None,
           split_successes: list[float] | None = None) -> list[bool]:
    """Feed validation costs one iteration at a time; which iterations restarted (the loop ends
    at the first finished one). ``split_successes``: each student's success on the training
    split itself (for ``solved_patience``)."""
    run = SimpleNamespace(cfg=cfg, iteration=0, best_iteration=-1, best_cost=float("inf"), best_success=0.0,
                          best_split_success=0.0, since_restart=0, finished=False, student="s", teacher_plans="p",
                          worst="w")
    restarts = []
    for i, cost in enumerate(costs):
        run.iteration, run.since_restart = i + 1, run.since_restart + 1
        if cost < run.best_cost:
            run.best_cost, run.best_iteration = cost, i
            run.best_success = (successes or [0.0] * len(costs))[i]
            run.best_split_success = (split_successes or [0.0] * len(costs))[i]
        record = SimpleNamespace(restarted=False)
        _Run._stopping_rules(run, record)
        restarts.append(record.restarted)
        if record.restarted:
            assert run.student is None and run.teacher_plans is None and run.since_restart == 0
        if run.finished:
            break
    return restarts


def test_a_run_still_above_the_restart_cost_after_three_iterations_restarts():
    # the swimmer's seed 5 (session 22): improving, but above 1 at its third iteration
    assert _after(AdaptiveConfig(max_iterations=8), [5.5, 2.7, 1.79, 1.2]) == [False, False, True, False]


def test_without_a_restart_cost_only_a_stale_run_restarts():
    cfg = AdaptiveConfig(max_iterations=8, restart_cost=None)
    assert _after(cfg, [5.5, 2.7, 1.79, 1.2, 0.5]) == [False] * 5
    # two iterations after its best without improvement: restart
    assert _after(cfg, [5.5, 2.7, 3.0, 4.0, 1.0]) == [False, False, False, True, False]


def test_a_higher_restart_cost_spares_a_run_below_it():
    assert _after(AdaptiveConfig(max_iterations=8, restart_cost=2.0), [5.5, 2.7, 1.79, 1.2]) == [False] * 4


def test_the_loop_stops_below_the_stop_cost_and_at_the_iteration_limit():
    assert _after(AdaptiveConfig(max_iterations=8), [3.0, 0.005, 9.0]) == [False, False]
    assert _after(AdaptiveConfig(max_iterations=2, restart_cost=None), [3.0, 2.0, 1.0]) == [False, False]


def test_the_swimmer_restarts_only_when_stale_and_a_negative_restart_cost_is_refused():
    assert AdaptiveConfig.for_env(make("swimmer")).restart_cost is None
    assert AdaptiveConfig.for_env(make("car")).restart_cost == 1.0
    with pytest.raises(UserInputError, match="restart cost"):
        AdaptiveConfig(restart_cost=-1.0).resolved(make("car"))


def test_with_a_patience_a_run_whose_best_solves_the_training_split_stops_when_it_stalls():
    # the swimmer's seed 19 (session 30), learning toward 20 units: its third student swims
    # farthest and solves the 8-unit training split; the fourth does not beat it
    cfg = AdaptiveConfig(max_iterations=8, restart_cost=None, solved_patience=1)
    assert _after(cfg, [7.06, 4.99, 3.24, 3.41, 5.29], split_successes=[1.0] * 5) == [False] * 4
    # a best student that fails the training split keeps the run going (then it restarts when stale)
    assert _after(cfg, [14.9, 13.9, 14.3, 14.5, 13.0], split_successes=[0.0] * 5) == [False, False, False, True, False]
    # patience 2: one stalled iteration is not enough
    cfg2 = AdaptiveConfig(max_iterations=8, restart_cost=None, solved_patience=2)
    assert len(_after(cfg2, [7.06, 4.99, 3.24, 3.41, 5.29], split_successes=[1.0] * 5)) == 5
    # without it, the same costs run on (and restart when stale)
    assert _after(AdaptiveConfig(max_iterations=8, restart_cost=None), [7.06, 4.99, 3.24, 3.41, 5.29],
                  split_successes=[1.0] * 5) == [False, False, False, False, True]
    with pytest.raises(UserInputError, match="patience"):
        AdaptiveConfig(solved_patience=0).resolved(make("car"))


def test_a_rover_run_toward_an_unreachable_goal_scores_its_training_split_and_resumes_it(tmp_path):
    """End to end on the toy rover: learning toward D = 30 (no student gets there under the
    rover's 20 switches), each record carries the best student's success on the training
    split itself, the patience rule stops on it, and a checkpoint keeps it."""
    import sys
    from dataclasses import replace
    from pathlib import Path

    from nsrl.learn.teacher import TeacherConfig

    sys.path.insert(0, str(Path(__file__).parent))
    from toy_rover import Rover

    env = Rover()
    cfg = AdaptiveConfig(num_teachers=4, max_iterations=3, reference_samples=8, rho=3, validation_rollouts=8,
                         teacher=TeacherConfig(restarts=6, screen=3, iterations=20), learn_params=(("D", 30.0),),
                         solved_patience=1, restart_cost=None).resolved(env)
    run = _Run(env, cfg, seed=0)
    assert run.learn_split["D"] == (30.0, 30.0)
    while not run.finished:
        record = run.iterate()
        assert record.training_split_success is not None and 0.0 <= record.training_split_success <= 1.0
        assert record.validation_success == 0.0  # nobody drives 30 units
    assert record.training_split_success == run.best_split_success
    split_params, _ = run._split_episodes
    assert float(split_params["D"].max()) < 30.0  # the training split's own goals, not the learning goal
    if run.iteration < cfg.max_iterations:  # stopped by the patience rule
        assert run.best_split_success == 1.0 and run.best_iteration < run.iteration - 1
    path = tmp_path / "ckpt.json"
    run.save(path)
    again = _Run(env, cfg, seed=0)
    again.load(path)
    assert again.best_split_success == run.best_split_success and again.finished == run.finished
    # a checkpoint written before the rule: the best student is scored on loading
    import json
    state = json.loads(path.read_text())
    del state["best_split_success"]
    state["config"].pop("solved_patience")
    path.write_text(json.dumps(state))
    older = _Run(env, cfg, seed=0)
    older.load(path)
    assert older.best_split_success == run.best_split_success
    # without the rule the same configuration records nothing extra and draws no split episodes
    plain = _Run(env, replace(cfg, solved_patience=None, max_iterations=1), seed=0)
    assert plain.iterate().training_split_success is None
    assert plain.best_split_success is None and plain._split_episodes is None
    # resumed with the rule switched on, that checkpoint's best student is scored on loading
    plain.save(path)
    switched_on = _Run(env, replace(cfg, max_iterations=1), seed=0)
    switched_on.load(path)
    assert switched_on.best_split_success is not None and 0.0 <= switched_on.best_split_success <= 1.0
