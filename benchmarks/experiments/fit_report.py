"""Shared by the experiment scripts: learn one run, save it, print its 1000-rollout success."""

from __future__ import annotations

import time

from nsrl.bench.adaptive_method import EVAL_SEED
from nsrl.envs import make
from nsrl.evaluation import evaluate
from nsrl.learn.adaptive import AdaptiveConfig, AdaptiveTeaching


def fit_and_report(env_name: str, seed: int, out: str, config: AdaptiveConfig | None = None,
                   label: str = "") -> None:
    """Adaptive teaching on ``env_name`` (its default configuration unless ``config``), the
    machine saved to ``out``, train and test success over 1000 rollouts printed."""
    env = make(env_name)
    start = time.perf_counter()
    result = AdaptiveTeaching(config or AdaptiveConfig.for_env(env)).fit(env, seed=seed)
    seconds = time.perf_counter() - start
    result.machine.save(out)
    # the evaluation draw of `nsrl train` and `nsrl bench control`, so the numbers compare
    train = evaluate(env, result.machine, "train", 1000, seed=EVAL_SEED)
    test = evaluate(env, result.machine, "test", 1000, seed=EVAL_SEED)
    print(f"{env_name} seed {seed}{' ' + label if label else ''}: train {train.success:.3f}, "
          f"test {test.success:.3f} (mode entries {test.mean_switches:.1f}); learned in {seconds:.1f} s, "
          f"{len(result.history)} iterations; wrote {out}")
