"""``nsrl train`` flags reach the learner's configuration."""

from __future__ import annotations

from nsrl.cli import build_parser
from nsrl.cli.train_cmd import config_from_args
from nsrl.envs import make


def _config(*argv: str):
    args = build_parser().parse_args(["train", *argv])
    env = make(args.env)
    return config_from_args(args, env).resolved(env)


def test_policy_class_flags_replace_the_benchmark_defaults():
    default = _config("mountain_car", "--out", "unused")
    assert (default.num_modes, default.guard_atoms, default.segments, default.steps_per_segment,
            default.time_weight) == (2, 2, 6, 50, 0.001)
    cfg = _config("mountain_car", "--out", "unused", "--modes", "3", "--guard-depth", "1", "--segments", "4",
                  "--steps-per-segment", "25", "--time-weight", "0")
    assert (cfg.num_modes, cfg.guard_atoms, cfg.segments, cfg.steps_per_segment, cfg.time_weight) == (3, 1, 4, 25, 0.0)
    # the student fits what the run was configured with
    assert (cfg.student.num_modes, cfg.student.guard_atoms) == (3, 1)
