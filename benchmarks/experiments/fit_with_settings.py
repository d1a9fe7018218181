"""Adaptive teaching with some of the benchmark's default settings replaced.

Usage: python benchmarks/experiments/fit_with_settings.py ENV SEED OUT_POLICY [FIELD=VALUE ...]
FIELD is an :class:`nsrl.learn.adaptive.AdaptiveConfig` field, or GROUP.FIELD of its
``student`` or ``teacher`` settings: e.g. ``guard_atoms=1`` for the authors' depth-1 guards
on the mountain car, ``student.refit_thresholds=True`` for refitted guard thresholds (BENCHMARKS.md, issue 4, session 11). Prints train
and test success over 1000 rollouts each.
"""

from __future__ import annotations

import ast
import sys
import time
from dataclasses import replace

from nsrl.envs import make
from nsrl.evaluation import evaluate
from nsrl.learn.adaptive import AdaptiveConfig, AdaptiveTeaching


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
    for name, value in nested.items():  # e.g. student.refit_thresholds=True
        group, _, field_name = name.partition(".")
        config = replace(config, **{group: replace(getattr(config, group), **{field_name: value})})
    start = time.perf_counter()
    result = AdaptiveTeaching(config).fit(env, seed=int(seed))
    seconds = time.perf_counter() - start
    result.machine.save(out)
    train = evaluate(env, result.machine, "train", 1000)
    test = evaluate(env, result.machine, "test", 1000)
    print(f"{env_name} seed {seed} {overrides}: train {train.success:.3f}, test {test.success:.3f} "
          f"(mode entries {test.mean_switches:.1f}); learned in {seconds:.1f} s, "
          f"{len(result.history)} iterations; wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
