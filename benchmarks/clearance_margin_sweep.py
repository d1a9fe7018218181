"""How much the car's test success depends on the clearance margin.

For each learned policy (``policy.json`` of ``nsrl train``), undo its clearance tightening
(the provenance records EM's thresholds), tighten again with each margin on the run's own
validation episodes (``nsrl.learn.adaptive.tighten_clearances``), and evaluate on ROLLOUTS
train and test episodes (seed 1, as ``eval.json``). Margin ``off`` keeps EM's thresholds.

Usage: python benchmarks/clearance_margin_sweep.py ROLLOUTS POLICY [POLICY ...] --margins M [M ...]
  e.g. python benchmarks/clearance_margin_sweep.py 1000 runs/car0/policy.json --margins off 0.05 0.1 0.2
"""

from __future__ import annotations

import sys

from nsrl.envs import make
from nsrl.evaluation import evaluate
from nsrl.learn.adaptive import tighten_clearances
from nsrl.programs.statemachine import StateMachine, Threshold


def untightened(machine: StateMachine) -> StateMachine:
    """The machine with EM's guards back where tightening moved or the rewrite replaced them."""
    for guard in machine.provenance.get("tightened_guards", []):
        old = machine.guard(guard["source"], guard["target"])
        assert isinstance(old, Threshold)
        machine = machine.replace_guard(guard["source"], guard["target"],
                                        Threshold(old.feature, old.op, guard["learned"]))
    for guard in reversed(machine.provenance.get("rewritten_guards", [])):
        feature = machine.feature_names.index(guard["feature"])
        op = guard.get("op", ">=")  # written before the stroke-end rewrite: always a receding guard
        machine = machine.replace_guard(guard["source"], guard["target"], Threshold(feature, op, guard["learned"]))
    return machine


def main(argv: list[str]) -> None:
    split_at = argv.index("--margins")
    rollouts, policies, margins = int(argv[0]), argv[1:split_at], argv[split_at + 1:]
    print("| policy | margin | thresholds | train success | test success |")
    print("|---|---|---|---|---|")
    for path in policies:
        learned = StateMachine.load(path)
        env = make(learned.env)
        original = untightened(learned)
        for margin in margins:
            if margin == "off":
                machine, changes = original, []
            else:
                machine, _, changes = tighten_clearances(env, original, learned.provenance["seed"], float(margin))
            moved = ", ".join(f"{c.feature} {c.learned:.3f}→{c.tightened:.3f}" for c in changes) or "EM's"
            train = evaluate(env, machine, "train", rollouts, seed=1).success
            test = evaluate(env, machine, "test", rollouts, seed=1).success
            print(f"| {path} | {margin} | {moved} | {train:.3f} | {test:.3f} |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
