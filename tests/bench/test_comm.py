"""``nsrl bench comm``: budgets, the method registry, a smoke table, caching, plots, CLI errors.

The smoke table runs on a 12-step random-cross with one group present in training (one
compiled gradient per baseline), so the test checks the pipeline, not learning quality.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from nsrl.bench.comm import BudgetSpec, plotted_episode, record_positions, run_comm
from nsrl.bench.comm_methods import COMM_METHODS, register_comm_method
from nsrl.cli import main
from nsrl.envs.multiagent import make
from nsrl.errors import UserInputError
from nsrl.learn.comm_teacher import CommTeacher

from tiny_comm import TinyCross


ENV = TinyCross(name="tiny-cross")
METHODS = ["tf-full", "hard-attn"]  # one trained model; the masks of dist and no-comm are tested in tests/learn


def test_budget_rules_pick_the_most_specific_entry():
    spec = BudgetSpec(["random-cross=1000", "random-cross/tf-full=1000,4000", "300"])
    cross, grid = make("random-cross"), make("random-grid")
    assert spec.episodes(cross, "tf-full") == [1000, 4000]
    assert spec.episodes(cross, "hard-attn") == [1000, 4000]  # follows the model it uses
    assert spec.episodes(cross, "dist") == [1000]
    assert spec.episodes(grid, "dist") == [300]
    assert BudgetSpec().episodes(grid, "dist") == [5000]  # the original's dist budget
    assert BudgetSpec().episodes(grid, "no-comm") == [10_000]
    assert BudgetSpec(budget="smoke").episodes(grid, "tf-full") == [4]
    assert BudgetSpec(budget="smoke").eval_episodes(grid, None) == 2
    assert BudgetSpec().eval_episodes(make("unlabeled-goals"), None) == 100


@pytest.mark.parametrize("entry", ["x", "random-cross=", "random-cross=0", "=5,a"])
def test_bad_budget_entries_are_user_errors(entry):
    with pytest.raises(UserInputError):
        BudgetSpec([entry])


def test_budget_rules_must_name_tasks_and_methods_of_the_table():
    with pytest.raises(UserInputError, match="not in this table"):
        BudgetSpec(["random-grid=5"]).check(["random-cross"], METHODS)
    with pytest.raises(UserInputError, match="unknown method"):
        BudgetSpec(["random-cross/nope=5"]).check(["random-cross"], METHODS)


def test_the_four_baselines_are_registered_and_hard_attn_uses_the_teacher():
    assert {"tf-full", "hard-attn", "dist", "no-comm"} <= set(COMM_METHODS)
    assert COMM_METHODS["hard-attn"].uses == "tf-full"
    assert COMM_METHODS["dist"].uses == "dist"


def test_smoke_table_trains_evaluates_plots_and_reuses_its_models(tmp_path, monkeypatch):
    # One test, so that the table is built once even with several pytest workers.
    # One test episode per setting: the plotted episode is then the whole evaluation of its setting.
    out = tmp_path / "comm"
    rows = run_comm([ENV], METHODS, out, BudgetSpec(budget="smoke"), eval_episodes=1, log=lambda s: None)
    assert [r.method for r in rows] == METHODS
    assert all(r.train_episodes == 4 and not r.cached for r in rows)
    data = json.loads((out / "results.json").read_text())
    assert [r["method"] for r in data["results"]] == METHODS
    by = {r["method"]: r["evaluation"]["summary"] for r in data["results"]}
    # group 0 alone (10 agents) and groups 0 and 2 (20): tf-full hears all other agents
    assert by["tf-full"]["max_in_degree"]["mean"] == pytest.approx((9 + 19) / 2)
    assert by["hard-attn"]["max_in_degree"]["mean"] == pytest.approx(5.0)
    for r in data["results"]:
        assert [s["episodes"] for s in r["evaluation"]["settings"]] == [1, 1]
        assert np.isfinite(r["evaluation"]["summary"]["loss"]["mean"])
        assert (out / r["extra"]["plots"][0]).stat().st_size > 0
    # hard-attn is the tf-full model: one model directory, shared
    assert rows[0].model_dir == rows[1].model_dir
    assert sorted(p.name for p in (out / "tiny-cross" / "models").iterdir()) == ["tf-full-4ep-seed0"]
    assert (out / "results.md").read_text().count("| tiny-cross |") == 2
    assert (out / "comm_bars.png").stat().st_size > 0

    # the trajectory plot replays episode 0 of the last setting: its loss (the formation loss
    # depends on the states only) is the evaluation of that setting
    for row in rows:
        params, key = plotted_episode(ENV, 0)
        positions = record_positions(row.model, ENV, row.mask_fn, params, key)
        assert positions.shape == (ENV.horizon + 1, ENV.max_agents, 2)
        per_step = [ENV.loss(positions[t], None, positions[t + 1], params) for t in range(ENV.horizon)]
        assert float(np.mean(per_step)) == pytest.approx(row.evaluation.settings[-1].metrics["loss"].mean,
                                                         rel=1e-5)

    # a larger budget resumes a copy of the smaller run (one more update)
    shutil.copytree(out / "tiny-cross" / "models" / "tf-full-4ep-seed0",
                    out / "tiny-cross" / "models" / "tf-full-8ep-seed0")
    lines = []
    (longer,) = run_comm([ENV], ["tf-full"], out, BudgetSpec(["8"], "smoke"), eval_episodes=1, plots=False,
                         log=lines.append)
    assert any("resuming" in line for line in lines) and not longer.cached
    state = json.loads((out / "tiny-cross" / "models" / "tf-full-8ep-seed0" / "state.json").read_text())
    assert state["episodes_done"] == 8

    # a rerun trains nothing and reuses the saved evaluations
    def no_training(*args, **kwargs):
        raise AssertionError("a rerun of the table must not train")

    monkeypatch.setattr(CommTeacher, "fit", no_training)
    again = run_comm([ENV], METHODS, out, BudgetSpec(budget="smoke"), eval_episodes=1, plots=False,
                     log=lambda s: None)
    assert all(r.cached and r.eval_cached for r in again)
    for a, b in zip(rows, again, strict=True):
        assert a.evaluation.summary["loss"] == b.evaluation.summary["loss"]

    # a method added to the registry joins the table and gets the cached teacher
    @register_comm_method("test-tf-full-again", uses="tf-full")
    def tf_full_again(ctx, episodes):
        return COMM_METHODS["tf-full"].run(ctx, episodes)

    try:
        (extra,) = run_comm([ENV], ["test-tf-full-again"], out, BudgetSpec(budget="smoke"), eval_episodes=1,
                            plots=False, log=lambda s: None)
        assert extra.cached and extra.evaluation.summary["loss"] == rows[0].evaluation.summary["loss"]
    finally:
        del COMM_METHODS["test-tf-full-again"]


@pytest.mark.parametrize("argv, message", [
    (["--methods", "nope"], "unknown method"),
    (["--tasks", "nope"], "unknown multi-agent environment"),
    (["--episodes", "random-cross=x"], "--episodes"),
    (["--budget", "huge"], "unknown budget"),
    (["--tasks", "random-cross", "--episodes", "random-grid=5"], "not in this table"),
    (["--eval-episodes", "0"], "--eval-episodes"),
])
def test_cli_bad_input_is_one_line_and_exit_2(argv, message, tmp_path, capsys):
    assert main(["bench", "comm", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err

