"""``nsrl bench control``: the table, the plots, the cache, G / T_G, bad input."""

from __future__ import annotations

import json

import pytest

from nsrl.bench import control
from nsrl.bench.methods import METHODS, MethodOutcome, register_method
from nsrl.cli import main


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    argv = ["bench", "control", "--envs", "mountain_car", "--seeds", "0", "--budget", "smoke",
            "--episodes", "20", "--out", str(out)]
    assert main(argv) == 0
    return out, argv


def test_writes_results_json_markdown_and_plots(smoke_run):
    out, _ = smoke_run
    data = json.loads((out / "results.json").read_text())
    (row,) = data["results"]
    assert (row["env"], row["method"], row["seed"], row["cached"]) == ("mountain_car", "adaptive", 0, False)
    assert row["extra"]["train"]["rollouts"] == 20 and row["extra"]["test"]["rollouts"] == 20
    assert row["train_success"] == row["extra"]["train"]["success"]
    assert row["wall_s"] > 0 and row["extra"]["iterations"] == 1
    goal = row["extra"]["test_goal"]
    assert goal["G"] >= 0.0 and 0.0 <= goal["reached"] <= 1.0
    assert data["meta"]["authors_seconds"]["mountain_car"] == 58
    md = (out / "results.md").read_text()
    assert "| mountain_car | adaptive | 0 |" in md and "T_G" in md
    run_dir = out / "mountain_car" / "adaptive" / "seed0"
    for name in ("rollout_train.png", "rollout_test.png", "actions_train.png", "actions_test.png"):
        assert (run_dir / name).stat().st_size > 1000
    assert (out / "success_train.png").exists() and (out / "success_test.png").exists()
    assert row["extra"]["train_goal"]["G"] >= 0.0
    assert sorted(row["extra"]["plots"]) == sorted(
        f"mountain_car/adaptive/seed0/{n}" for n in ("rollout_train.png", "actions_train.png",
                                                     "rollout_test.png", "actions_test.png"))


def test_a_second_run_reuses_the_policy(smoke_run):
    out, argv = smoke_run
    policy = (out / "mountain_car" / "adaptive" / "seed0" / "policy.json").read_text()
    first = json.loads((out / "results.json").read_text())["results"][0]
    assert main(argv + ["--no-plots"]) == 0
    (row,) = json.loads((out / "results.json").read_text())["results"]
    assert row["cached"] and row["wall_s"] == 0.0
    assert row["extra"]["learn_seconds"] == first["extra"]["learn_seconds"]
    assert row["test_success"] == first["test_success"]
    assert (out / "mountain_car" / "adaptive" / "seed0" / "policy.json").read_text() == policy


def test_methods_come_from_the_registry(tmp_path, monkeypatch):
    monkeypatch.setitem(METHODS, "fixed", None)
    calls = []

    @register_method("fixed")
    def fixed(env_name, seed, run_dir, budget, episodes):
        calls.append((env_name, seed, budget, episodes))
        return MethodOutcome("fixed", env_name, seed, 0.5, 0.25, 1.0, extra={"learn_seconds": 1.0})

    outcomes = control.run_control(["pendulum"], [3, 4], ["fixed"], tmp_path, episodes=7, budget="b",
                                   log=lambda _: None)
    assert calls == [("pendulum", 3, "b", 7), ("pendulum", 4, "b", 7)]
    assert [o.test_success for o in outcomes] == [0.25, 0.25]
    assert "| pendulum | fixed | 4 | `b` | 0.500 | 0.250 |" in (tmp_path / "results.md").read_text()


def _fake(name, calls, success=(0.5, 0.25)):
    @register_method(name)
    def fake(env_name, seed, run_dir, budget, episodes):
        calls.append((name, env_name, budget))
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "result.json").write_text(json.dumps({"budget": budget}))  # as the RL baselines
        goal = {"G": 0.5, "T_G": 12.0, "reached": 0.25}
        return MethodOutcome(name, env_name, seed, *success, 1.0,
                             extra={"learn_seconds": 1.0, "train_goal": goal, "test_goal": goal})
    return fake


def test_per_method_budgets_cached_runs_and_charts(tmp_path, monkeypatch):
    for name in ("fa", "fb"):
        monkeypatch.setitem(METHODS, name, None)
    calls = []
    _fake("fa", calls, (1.0, 0.0))
    _fake("fb", calls)
    quiet = {"log": lambda _: None, "plots": True}
    # fb's run exists on acrobot only; "fb:cached" reuses it there and skips pendulum
    control.run_control(["acrobot"], [0], ["fb"], tmp_path, budget="fb:b1", **quiet)
    calls.clear()
    logs = []
    outcomes = control.run_control(["pendulum", "acrobot"], [0], ["fa", "fb"], tmp_path,
                                   budget="fa:x=1,y=2 fb:cached", log=logs.append)
    assert calls == [("fa", "pendulum", "x=1,y=2"), ("fa", "acrobot", "x=1,y=2"), ("fb", "acrobot", "b1")]
    assert [(o.env, o.method) for o in outcomes] == [("pendulum", "fa"), ("acrobot", "fa"), ("acrobot", "fb")]
    assert any("pendulum fb seed 0: no finished run" in line for line in logs)
    md = (tmp_path / "results.md").read_text()
    assert "| acrobot | fb | 0 | `b1` |" in md and "fa `x=1,y=2`; fb `cached`" in md
    assert "| acrobot | fa | 0 | 0.5000 | 12.0 | 0.250 | 0.5000 | 12.0 | 0.250 |" in md  # train and test G, T_G
    for split in ("train", "test"):
        assert (tmp_path / f"success_{split}.png").stat().st_size > 5000
    assert json.loads((tmp_path / "results.json").read_text())["meta"]["budgets"] == {"fa": "x=1,y=2",
                                                                                      "fb": "cached"}


def test_parse_budgets():
    assert control.parse_budgets("default", ["a", "b"]) == {"a": "default", "b": "default"}
    assert control.parse_budgets("a:t=1,c=2 smoke", ["a", "b"]) == {"a": "t=1,c=2", "b": "smoke"}
    assert control.parse_budgets({"b": "x"}, ["a", "b"]) == {"a": "default", "b": "x"}
    for bad, message in (("a:1 a:2", "two budgets for 'a'"), ("s1 s2", "two budgets"),
                         ("c:1", "which --methods does not run"), ("a:", "expected METHOD:SPEC")):
        with pytest.raises(control.UserInputError, match=message):
            control.parse_budgets(bad, ["a", "b"])


def test_bar_chart_marks_missing_runs():
    from nsrl.viz.bench_bars import plot_success_bars, success_by_cell

    rows = [MethodOutcome("m1", "car", s, 0.2 * s, 0.1, 1.0) for s in (1, 2)]
    assert success_by_cell(rows, "train") == {("car", "m1"): [0.2, 0.4]}
    fig = plot_success_bars(rows, "train", ["car", "quad"], ["m1", "m2"])
    ax = fig.axes[0]
    assert [round(p.get_height(), 6) for p in ax.patches] == [0.3]  # mean over the two seeds
    assert sum(t.get_text() == "n/r" for t in ax.texts) == 3  # m1 on quad, m2 on both


@pytest.mark.parametrize("argv, message", [
    (["--methods", "nope"], "unknown method 'nope'"),
    (["--envs", "nope"], "unknown environment 'nope'"),
    (["--seeds", "x"], "--seeds: expected integers"),
    (["--episodes", "0"], "--episodes must be positive"),
    (["--budget", "ppo:smoke"], "which --methods does not run"),
    (["--jobs", "0"], "--jobs must be a positive integer"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    assert main(["bench", "control", "--out", str(tmp_path), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_an_interrupted_run_is_resumed_from_its_checkpoint(smoke_run, tmp_path):
    from nsrl.bench.adaptive_method import BUDGETS, adaptive
    from nsrl.envs import make
    from nsrl.learn.adaptive import AdaptiveTeaching

    # A run that wrote its checkpoint but was stopped before policy.json / learn.json.
    AdaptiveTeaching(BUDGETS["smoke"]).fit(make("mountain_car"), seed=0, checkpoint_dir=tmp_path)
    outcome = adaptive("mountain_car", 0, tmp_path, "smoke", 20)
    record = json.loads((tmp_path / "learn.json").read_text())
    assert record["resumed"] and record["iterations"] == 1 and not outcome.cached
    # Same seed and budget as the uninterrupted smoke run: the same policy.
    out, _ = smoke_run
    first = json.loads((out / "mountain_car" / "adaptive" / "seed0" / "policy.json").read_text())
    assert json.loads((tmp_path / "policy.json").read_text())["modes"] == first["modes"]


def test_parallel_jobs_learn_the_sequential_policies_in_request_order(smoke_run, tmp_path):
    # Two worker processes: the mountain car takes longer here (LEARN_SECONDS) and starts
    # first, but the table keeps the requested order, and the mountain-car policy is the one
    # the sequential smoke run learned.
    assert control.LEARN_SECONDS["mountain_car"] > control.LEARN_SECONDS["pendulum"]
    argv = ["bench", "control", "--envs", "pendulum", "mountain_car", "--seeds", "0", "--budget", "smoke",
            "--episodes", "20", "--out", str(tmp_path), "--jobs", "2", "--no-plots"]
    assert main(argv) == 0
    rows = json.loads((tmp_path / "results.json").read_text())["results"]
    assert [(r["env"], r["cached"]) for r in rows] == [("pendulum", False), ("mountain_car", False)]
    out, _ = smoke_run
    sequential = json.loads((out / "mountain_car" / "adaptive" / "seed0" / "policy.json").read_text())
    parallel = json.loads((tmp_path / "mountain_car" / "adaptive" / "seed0" / "policy.json").read_text())
    assert parallel["modes"] == sequential["modes"] and parallel["transitions"] == sequential["transitions"]
    assert rows[1]["test_success"] == json.loads((out / "results.json").read_text())["results"][0]["test_success"]
    md = (tmp_path / "results.md").read_text()
    assert md.index("| pendulum |") < md.index("| mountain_car |")


def test_parallel_jobs_need_methods_registered_on_import(tmp_path, monkeypatch, capsys):
    # A method registered at run time exists in this process only; the workers say so.
    monkeypatch.setitem(METHODS, "runtime-only", lambda *args: None)
    argv = ["bench", "control", "--envs", "mountain_car", "pendulum", "--methods", "runtime-only",
            "--out", str(tmp_path), "--jobs", "2"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "not registered in this worker process" in err and err.count("\n") == 1
