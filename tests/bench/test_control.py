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
    assert "| pendulum | fixed | 4 | 0.500 | 0.250 |" in (tmp_path / "results.md").read_text()


@pytest.mark.parametrize("argv, message", [
    (["--methods", "nope"], "unknown method 'nope'"),
    (["--envs", "nope"], "unknown environment 'nope'"),
    (["--seeds", "x"], "--seeds: expected integers"),
    (["--episodes", "0"], "--episodes must be positive"),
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
