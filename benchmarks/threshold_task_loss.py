"""What the training split says about one guard threshold: success, task loss and time.

For each value of the threshold of the single-atom guard FROM → TO it prints, on ROLLOUTS
training episodes, the success rate, the mean task loss L = safety + final goal error, the mean
episode time and L + time_weight·time (the teacher's objective without the student term,
thesis eq. 5.9), and the success rate on ROLLOUTS test episodes beside it. It asks whether a
rule reading only the training split (fewest failures, lowest loss, shortest episodes) could
pick the threshold that generalizes.

Usage: python benchmarks/threshold_task_loss.py POLICY FROM:TO ROLLOUTS VALUE [VALUE ...]
  e.g. python benchmarks/threshold_task_loss.py runs/car/seed0/policy.json m2:m0 1000 0.2 0.3 0.57 1.0
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from nsrl.envs import make
from nsrl.evaluation import evaluate_outcomes
from nsrl.programs.statemachine import StateMachine, Threshold


def main(argv: list[str]) -> None:
    policy, edge, rollouts, *values = argv
    machine = StateMachine.load(policy)
    env = make(machine.env)
    source, _, target = edge.partition(":")
    guard = machine.guard(source, target)
    if not isinstance(guard, Threshold):
        raise SystemExit(f"{edge}: not a single-threshold guard")
    weight = env.learn_defaults.time_weight
    print(f"| {edge} threshold | train success | train L | train time s | L + {weight:g}·time | test success |")
    print("|---|---|---|---|---|---|")
    for text in values:
        edited = machine.replace_guard(source, target, Threshold(guard.feature, guard.op, float(text)))
        train = jax.tree_util.tree_map(np.asarray, evaluate_outcomes(env, edited, "train", int(rollouts), seed=0))
        test = jax.tree_util.tree_map(np.asarray, evaluate_outcomes(env, edited, "test", int(rollouts), seed=0))
        loss = float((train.safety + train.goal).mean())
        seconds = float(train.steps.mean() * env.dt)
        print(f"| {text} | {train.success.mean():.3f} | {loss:.4f} | {seconds:.3f} | {loss + weight * seconds:.4f} "
              f"| {test.success.mean():.3f} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
