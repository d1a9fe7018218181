"""Greedy removal of guard atoms from a learned machine, kept while training success holds.

Usage: python benchmarks/experiments/guard_atom_removal.py ENV POLICY [EPISODES]

Each round tries every removal of one atom from a two-or-more-atom mode-to-mode guard, scores
each candidate on EPISODES (default 1000) training episodes (success, and the task loss with
the benchmark's time weight) and on the 1000 test episodes of ``nsrl eval --seed 1``, and
keeps the removal with the highest training success if that success does not fall. The
thresholds stay as learned (BENCHMARKS.md, issue 4, session 18: not kept).
"""

from __future__ import annotations

import sys
from collections.abc import Iterator

import jax
import numpy as np

from nsrl.envs import Env, make
from nsrl.evaluation import evaluate, sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import END, START, And, Or, StateMachine, to_text
from nsrl.rollout import task_losses


def removals(machine: StateMachine) -> Iterator[tuple[str, StateMachine]]:
    """Every machine with one atom fewer in one compound mode-to-mode guard."""
    for t in machine.transitions:
        guard = t.guard
        if t.source == START or t.target == END or not isinstance(guard, (And, Or)):
            continue
        for i in range(len(guard.children)):
            rest = guard.children[:i] + guard.children[i + 1:]
            smaller = rest[0] if len(rest) == 1 else type(guard)(rest)
            yield f"{t.source} -> {t.target} without atom {i}", machine.replace_guard(t.source, t.target, smaller)


def main(env_name: str, path: str, episodes: int = 1000) -> None:
    env: Env = make(env_name)
    machine = StateMachine.load(path)
    params, inits = sample_episodes(env, jax.random.PRNGKey(424242), env.resolve_split("train", {}), episodes)

    def train_score(m: StateMachine) -> tuple[float, float]:
        outcome, loss = task_losses(env, compile_machine(m), params, inits, env.caps, env.learn_defaults.time_weight)
        return float(np.asarray(outcome.success).mean()), float(np.nanmean(np.asarray(loss)))

    def test_success(m: StateMachine) -> float:
        return evaluate(env, m, "test", 1000, seed=1).success

    current, score = machine, train_score(machine)
    print(f"learned: train success {score[0]:.3f}, loss {score[1]:.4f}, test {test_success(machine):.3f}")
    while True:
        trials = [(train_score(m), label, m) for label, m in removals(current)]
        for (success, loss), label, m in trials:
            print(f"  {label}: train success {success:.3f}, loss {loss:.4f}, test {test_success(m):.3f}")
        kept = [t for t in trials if t[0][0] >= score[0]]
        if not kept:
            break
        score, label, current = max(kept, key=lambda t: (t[0][0], -t[0][1]))
        print(f"removed: {label}")
    print(to_text(current))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], *(int(a) for a in sys.argv[3:4]))
