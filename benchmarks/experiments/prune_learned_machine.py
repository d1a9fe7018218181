"""Edge pruning applied after the fact to a learned machine, on its run's validation episodes
(``nsrl.learn.adaptive._Run._pruned``), then train and test success. Used on the swimmer,
whose default budget does not prune (BENCHMARKS.md, issue 4, session 10).

Usage: python benchmarks/experiments/prune_learned_machine.py POLICY SEED OUT.json ROLLOUTS
"""
import sys
import time
from dataclasses import dataclass

from nsrl.envs import make
from nsrl.evaluation import evaluate
from nsrl.learn.adaptive import AdaptiveConfig, _Run
from nsrl.programs.statemachine import StateMachine, to_text


@dataclass
class Learned:
    """What ``_Run._pruned`` reads of a student: its machine."""
    machine: StateMachine


machine = StateMachine.load(sys.argv[1])
env = make(machine.env)
run = _Run(env, AdaptiveConfig.for_env(env).resolved(env), int(sys.argv[2]))
print("validation cost before pruning", run._validation_cost(machine, run.trial_caps()), flush=True)
t = time.perf_counter()
pruned = run._pruned(Learned(machine)).machine
print(f"pruning took {time.perf_counter() - t:.1f} s; transitions {len(machine.transitions)} -> "
      f"{len(pruned.transitions)}; validation cost {run._validation_cost(pruned, run.trial_caps())}")
print(to_text(pruned))
pruned.save(sys.argv[3])
for split in ("train", "test"):
    print(split, evaluate(env, pruned, split, int(sys.argv[4]), seed=1))
