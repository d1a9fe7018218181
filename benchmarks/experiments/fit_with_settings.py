"""Adaptive teaching with some of the benchmark's default settings replaced.

Usage: python benchmarks/experiments/fit_with_settings.py ENV SEED OUT_POLICY [FIELD=VALUE ...]
FIELD is an :class:`nsrl.learn.adaptive.AdaptiveConfig` field, or GROUP.FIELD of its
``student`` or ``teacher`` settings: e.g. ``guard_atoms=1`` for the authors' depth-1 guards
on the mountain car (BENCHMARKS.md, issue 4, session 11), or ``student.late_cost=2.0`` to
price late switches double. Prints train and test success over 1000 rollouts each.
"""

from __future__ import annotations

import ast
import sys
from dataclasses import replace

from fit_report import fit_and_report

from nsrl.envs import make
from nsrl.learn.adaptive import AdaptiveConfig


def main(argv: list[str]) -> None:
    env_name, seed, out, *settings = argv
    overrides = {}
    for item in settings:
        name, _, value = item.partition("=")
        overrides[name] = ast.literal_eval(value)
    env = make(env_name)
    config = AdaptiveConfig.for_env(env)
    nested = {k: v for k, v in overrides.items() if "." in k}
    config = replace(config, **{k: v for k, v in overrides.items() if "." not in k})
    for name, value in nested.items():  # e.g. student.late_cost=2.0
        group, _, field_name = name.partition(".")
        config = replace(config, **{group: replace(getattr(config, group), **{field_name: value})})
    fit_and_report(env_name, int(seed), out, config, str(overrides))


if __name__ == "__main__":
    main(sys.argv[1:])
