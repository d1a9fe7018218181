"""What keeping the lowest training loss among K learned runs would give, from single runs.

Usage: python benchmarks/experiments/best_of_simulation.py RUN_DIR [RUN_DIR ...]

Each RUN_DIR is the output of one ``nsrl train`` run (``policy.json``, ``eval.json``). Every
machine is scored on 2000 training episodes (final goal error + time weight × time, the
benchmark's time weight); then, over every K-subset of the runs, the run with the lowest
score is "kept", and the fraction of subsets whose kept machine meets the test target
(≥ 0.99 in its ``eval.json``) is printed for K = 1 to 5, with the kept machines' mean and
worst test success (BENCHMARKS.md, issue 4, session 18: acrobot velocity-guard runs).
"""

from __future__ import annotations

import itertools
import json
import sys
from pathlib import Path

from nsrl.envs import make
from nsrl.evaluation import evaluate
from nsrl.programs.statemachine import StateMachine

TARGET = 0.99


def main(run_dirs: list[str]) -> None:
    runs = {}
    for d in map(Path, run_dirs):
        machine = StateMachine.load(d / "policy.json")
        env = make(machine.env)
        train = evaluate(env, machine, "train", 2000, seed=7)
        score = train.mean_final_goal_error + env.learn_defaults.time_weight * train.mean_time
        test = json.loads((d / "eval.json").read_text())["test"]["success"]
        runs[str(d)] = (score, test)
        print(f"{d}: train success {train.success:.3f}, score {score:.4f}, test {test:.3f}", flush=True)
    for k in range(1, min(5, len(runs)) + 1):
        kept = [runs[min(subset, key=lambda r: runs[r][0])][1] for subset in itertools.combinations(runs, k)]
        print(f"K = {k}: target met {sum(t >= TARGET for t in kept) / len(kept):.2f}, "
              f"mean test {sum(kept) / len(kept):.3f}, worst {min(kept):.3f}")


if __name__ == "__main__":
    main(sys.argv[1:])
