"""Edge pruning applied after the fact to a learned machine, on its run's validation episodes
(the loop of ``nsrl.learn.adaptive._Run._pruned``), then train and test success. Used on the
swimmer, whose default budget does not prune (BENCHMARKS.md, issue 4, session 10).

Usage: python benchmarks/experiments/prune_learned_machine.py POLICY SEED OUT.json ROLLOUTS
"""
import sys
import time
from dataclasses import replace

from nsrl.envs import make
from nsrl.evaluation import evaluate
from nsrl.learn.adaptive import AdaptiveConfig, _Run
from nsrl.programs.statemachine import END, START, StateMachine, to_text

machine = StateMachine.load(sys.argv[1])
env = make(machine.env)
run = _Run(env, AdaptiveConfig.for_env(env).resolved(env), int(sys.argv[2]))
caps = run.trial_caps()
t = time.perf_counter()
best = run._validation_cost(machine, caps)
print("validation cost before pruning", best, flush=True)
while True:
    trials = []
    for edge in machine.transitions:
        if edge.source == START or edge.target == END:
            continue
        candidate = replace(machine, transitions=tuple(u for u in machine.transitions if u is not edge))
        trials.append((run._validation_cost(candidate, caps), len(trials), candidate))
    if not trials:
        break
    cost, _, candidate = min(trials, key=lambda c: c[:2])
    if cost > best + 1e-9:
        break
    machine, best = candidate, cost
    print(f"removed an edge: validation cost {cost:.6f}, {len(machine.transitions)} transitions left", flush=True)
print(f"pruning took {time.perf_counter() - t:.1f} s")
print(to_text(machine))
machine.save(sys.argv[3])
for split in ("train", "test"):
    print(split, evaluate(env, machine, split, int(sys.argv[4]), seed=1))
