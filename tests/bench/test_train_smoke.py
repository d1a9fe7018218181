"""``nsrl train <benchmark>`` with a tiny budget runs end to end on every control benchmark.

The budget flags shrink the run to one iteration of two teachers with a few Adam steps, so
this checks the pipeline (default configuration of reference §3.9, teacher, student,
evaluation, policy and report files), not the learning quality; most of the time is JIT
compilation.
"""

from __future__ import annotations

import json

import pytest

from nsrl.bench.control import BENCHMARKS
from nsrl.cli import main
from nsrl.envs import make
from nsrl.learn.adaptive import AdaptiveConfig
from nsrl.programs.statemachine import Guard, StateMachine, Threshold

TINY = ["--max-iterations", "1", "--teachers", "2", "--teacher-restarts", "4", "--teacher-steps", "2",
        "--reference-samples", "4", "--rho", "2", "--validation-rollouts", "4", "--eval-rollouts", "4",
        "--refine-generations", "0", "--guard-search", "0", "--loop-split", "0", "--no-plots", "--quiet"]
# refinement, the guard search and loop splitting: tests/cli/test_train_cmd.py, tests/learn/test_guard_search.py,
# tests/learn/test_loop_split.py


def _features_read(guard: Guard) -> set[int]:
    if isinstance(guard, Threshold):
        return {guard.feature}
    return set().union(*(_features_read(child) for child in getattr(guard, "children", ())))


# Each run is dominated by compiling the teacher for that benchmark. Measured one at a time on
# the 2-core machine (2026-12-17): 12–21 s for each of the seven JAX benchmarks; the swimmer,
# whose steps are CPU MuJoCo's through a host callback, 50 s on one core (215 s when they were
# MJX's, which had kept it out of the default suite).


@pytest.mark.parametrize("name", BENCHMARKS)
def test_tiny_train_run_writes_a_policy_for_the_benchmark(name, tmp_path, capsys):
    env = make(name)
    assert main(["train", name, "--seed", "0", "--out", str(tmp_path), *TINY]) == 0
    machine = StateMachine.load(tmp_path / "policy.json")
    assert machine.env == name
    assert machine.feature_names == env.feature_names and machine.action_names == env.action_names
    assert 1 <= machine.num_modes <= env.learn_defaults.num_modes
    report = json.loads((tmp_path / "eval.json").read_text())
    # the depth of the attempt that was kept: the benchmark's, or its fallback's
    assert report["guard_atoms"] == (env.learn_defaults.guard_depth if not report["earlier_attempts"]
                                     else AdaptiveConfig.for_env(env).fallback_guard_atoms)
    assert machine.max_guard_depth() <= report["guard_atoms"]
    assert machine.provenance["guard_atoms"] == report["guard_atoms"]
    config = machine.provenance["config"]
    assert config["segments"] == env.learn_defaults.num_segments
    assert config["steps_per_segment"] == env.learn_defaults.steps_per_segment
    assert config["teacher"]["method"] == AdaptiveConfig.for_env(env).teacher.method
    assert report["iterations"] == 1
    allowed = AdaptiveConfig.for_env(env).resolved(env).student.guard_features  # the cartpole's: the pole
    if allowed is not None:
        assert set().union(*(_features_read(t.guard) for t in machine.transitions)) <= set(allowed)
    for split in ("train", "test"):
        assert report[split]["rollouts"] == 4 and 0.0 <= report[split]["success"] <= 1.0
    assert "success" in capsys.readouterr().out


def test_budget_flags_are_validated(tmp_path, capsys):
    assert main(["train", "pendulum", "--out", str(tmp_path), "--teacher-restarts", "3", "--rho", "2"]) == 2
    assert "must exceed rho + 1" in capsys.readouterr().err
    assert main(["train", "pendulum", "--out", str(tmp_path), "--teacher-steps", "0"]) == 2
    assert "--teacher-steps must be positive" in capsys.readouterr().err


def test_the_derivative_free_teacher_runs_from_the_command_line(tmp_path):
    assert main(["train", "pendulum", "--seed", "0", "--out", str(tmp_path), *TINY, "--teacher-method", "cem"]) == 0
    machine = StateMachine.load(tmp_path / "policy.json")
    assert machine.provenance["config"]["teacher"]["method"] == "cem"
    assert json.loads((tmp_path / "eval.json").read_text())["iterations"] == 1
