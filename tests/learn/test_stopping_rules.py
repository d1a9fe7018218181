"""The teaching loop's stopping and restart rules (reference §2.5), on a stand-in run."""

from types import SimpleNamespace

import pytest

from nsrl.envs import make
from nsrl.learn.adaptive import AdaptiveConfig, _Run
from nsrl.errors import UserInputError


def _after(cfg: AdaptiveConfig, costs: list[float], successes: list[float] | None = None) -> list[bool]:
    """Feed validation costs one iteration at a time; which iterations restarted (the loop ends
    at the first finished one)."""
    run = SimpleNamespace(cfg=cfg, iteration=0, best_iteration=-1, best_cost=float("inf"), best_success=0.0,
                          since_restart=0, finished=False, student="s", teacher_plans="p", worst="w")
    restarts = []
    for i, cost in enumerate(costs):
        run.iteration, run.since_restart = i + 1, run.since_restart + 1
        if cost < run.best_cost:
            run.best_cost, run.best_iteration = cost, i
            run.best_success = (successes or [0.0] * len(costs))[i]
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
