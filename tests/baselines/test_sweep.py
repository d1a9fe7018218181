"""Figure 6-9 sweep: the car with a custom training split, the adaptive point, the plot."""

from __future__ import annotations

import json

from nsrl.baselines import sweep
from nsrl.envs import make


def test_car_with_train_range_leaves_the_registry_car_alone() -> None:
    env = sweep.car_with_train_range(11.5)
    assert env.resolve_split("train") == {"d": (11.5, 13.0)}
    assert env.resolve_split("test") == make("car").resolve_split("test")
    assert make("car").resolve_split("train") != env.resolve_split("train")


def test_adaptive_point_and_plot(tmp_path) -> None:
    argv = ["--methods", "adaptive", "--d-min", "12.5", "--budget", "adaptive:smoke", "--episodes", "8",
            "--out", str(tmp_path)]
    assert sweep.main(argv) == 0
    (point,) = json.loads((tmp_path / "sweep.json").read_text())
    assert point["method"] == "adaptive" and point["d_min"] == 12.5 and point["budget"] == "smoke"
    assert 0.0 <= point["train"] <= 1.0 and 0.0 <= point["test"] <= 1.0
    learned = json.loads((tmp_path / "adaptive" / "dmin12.5" / "learn.json").read_text())
    assert learned["budget"] == "smoke"
    assert (tmp_path / "fig6-9.png").stat().st_size > 5000
    assert sweep.main(argv) == 0  # the second time the policy is reused
    assert json.loads((tmp_path / "sweep.json").read_text())[0]["learn_seconds"] == point["learn_seconds"]


def test_bad_budget_is_refused(tmp_path, capsys) -> None:
    assert sweep.main(["--methods", "ppo", "--budget", "adaptive:smoke", "--out", str(tmp_path)]) == 2
    assert "which --methods does not run" in capsys.readouterr().out
