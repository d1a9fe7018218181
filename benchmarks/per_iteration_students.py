"""Score every iteration's student of one adaptive-teaching run on the train and test splits.

Usage: python benchmarks/per_iteration_students.py ENV SEED OUT.json [ITERATIONS] [FIELD=VALUE ...]

Runs the learner of ``nsrl train ENV --seed SEED`` (its default configuration, with
``max_iterations=ITERATIONS`` and any ``AdaptiveConfig`` field overridden, e.g.
``guard_atoms=2``) and, after each iteration, evaluates the student fitted in it on 1000
train and 1000 test rollouts (``evaluate`` seed 1, as ``eval.json``). Prints one line per
iteration (iteration, validation cost, validation success, train success, test success,
restarted) and writes the rows with each machine to OUT.json. This shows how far validation
on training episodes predicts test success, and whether a longer budget would have found a
better student (BENCHMARKS.md, issue-4 section).
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace

from nsrl.envs import make
from nsrl.evaluation import evaluate
from nsrl.learn.adaptive import AdaptiveConfig, _Run


def _value(text: str) -> int | float:
    return int(text) if text.lstrip("-").isdigit() else float(text)


def main(argv: list[str]) -> None:
    env_name, seed, out = argv[0], int(argv[1]), argv[2]
    iterations = int(argv[3]) if len(argv) > 3 else 20
    overrides = {k: _value(v) for k, v in (kv.split("=", 1) for kv in argv[4:])}
    env = make(env_name)
    cfg = replace(AdaptiveConfig.for_env(env), max_iterations=iterations, **overrides).resolved(env)
    run = _Run(env, cfg, seed)
    fitted = []
    stopping_rules = run._stopping_rules

    def keep_student(record):  # a restart drops the student; keep it for scoring first
        fitted.append(run.student)
        stopping_rules(record)

    run._stopping_rules = keep_student
    rows = []
    while not run.finished:
        record = run.iterate()
        machine = fitted[-1].machine
        train = evaluate(env, machine, "train", 1000, seed=1).success
        test = evaluate(env, machine, "test", 1000, seed=1).success
        rows.append(dict(iteration=record.iteration, validation_cost=record.validation_cost,
                         validation_success=record.validation_success, restarted=record.restarted,
                         train=train, test=test, machine=machine.to_dict()))
        print(record.iteration, round(record.validation_cost, 3), record.validation_success, train, test,
              record.restarted, flush=True)
    print("best iteration", run.best_iteration)
    with open(out, "w") as f:
        json.dump(rows, f)


if __name__ == "__main__":
    main(sys.argv[1:])
