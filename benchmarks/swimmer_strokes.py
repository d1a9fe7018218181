"""How a swimmer policy's strokes differ between the training and the test links.

For each policy, record EPISODES episodes of each split (the evaluation draw of
``nsrl train``, seed 1) and print, per split: the success rate and mean final x; for each
mode, how many steps it lasts on average and the share of its visits that the 40-step mode
cap ends; and for each switch taken, how often, with the mean and spread of the joint
angles (and the other features) at that moment. Session 29 used it to find that seed 12
runs the same cycle on both splits with shorter, slower strokes at test, and that seed 10
dithers between two modes there (docs/benchmarks/swimmer.md).

Usage: python benchmarks/swimmer_strokes.py EPISODES POLICY [POLICY ...]
  e.g. python benchmarks/swimmer_strokes.py 20 runs/swim12/policy.json
"""

from __future__ import annotations

import sys
from collections import defaultdict

import jax
import numpy as np

from nsrl.envs import make
from nsrl.evaluation import sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import record_rollout


def visits(modes: np.ndarray) -> list[tuple[int, int, int]]:
    """(mode, first step, length) of each stay in one mode of an episode's mode sequence."""
    out, start = [], 0
    for t in range(1, len(modes) + 1):
        if t == len(modes) or modes[t] != modes[start]:
            out.append((int(modes[start]), start, t - start))
            start = t
    return out


def report(path: str, episodes: int) -> None:
    env = make("swimmer")
    machine = StateMachine.load(path)
    arrays = compile_machine(machine)
    cap = env.caps.steps_per_mode
    print(path)
    for split in ("train", "test"):
        params, inits = sample_episodes(env, jax.random.PRNGKey(1), split, episodes)
        runs = jax.vmap(lambda p, x: record_rollout(env, arrays, p, x, env.caps, env.caps.max_steps))(params, inits)
        modes, length = np.asarray(runs.modes), np.asarray(runs.length)
        features = np.asarray(jax.vmap(jax.vmap(env.features, in_axes=(0, None)))(runs.states, params))
        final_x = np.asarray(runs.states[np.arange(episodes), length, 0])
        print(f"  {split}: success {np.asarray(runs.outcome.success).mean():.2f}, mean final x {final_x.mean():.2f}, "
              f"mean steps {length.mean():.0f}")
        stays: dict[int, list[int]] = defaultdict(list)
        at_switch: dict[tuple[int, int], list[np.ndarray]] = defaultdict(list)
        for e in range(episodes):
            seq = visits(modes[e, :length[e]])
            for (mode, _, steps), nxt in zip(seq, seq[1:] + [None]):
                stays[mode].append(steps)
                if nxt is not None:
                    at_switch[(mode, nxt[0])].append(features[e, nxt[1]])
        for mode, steps in sorted(stays.items()):
            steps = np.asarray(steps)
            print(f"    {machine.mode_names[mode]}: {steps.mean():.1f} steps per visit, "
                  f"{np.mean(steps >= cap):.2f} of visits ended by the cap")
        for (a, b), rows in sorted(at_switch.items(), key=lambda kv: -len(kv[1])):
            rows = np.asarray(rows)
            values = " ".join(f"{name}={mu:+.2f}±{sd:.2f}"
                              for name, mu, sd in zip(env.feature_names, rows.mean(0), rows.std(0)))
            print(f"    {machine.mode_names[a]} → {machine.mode_names[b]} ×{len(rows)}: {values}")


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    for policy in sys.argv[2:]:
        report(policy, int(sys.argv[1]))
