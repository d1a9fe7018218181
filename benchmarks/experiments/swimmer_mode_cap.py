"""Does a swimmer machine lean on the executor's per-mode time cap on its training split?

Usage: python benchmarks/experiments/swimmer_mode_cap.py POLICY [POLICY ...]

For each machine: on the first training and test episode of the evaluation draw (the one
of ``nsrl eval --seed 1``), how many mode switches the 40-step cap forced (dwell of 40 steps)
and the cycle of modes; then success and mean time on 20 other training episodes with the
per-mode cap raised from 40 steps (1.6 s, the benchmark's) to 60, 100 and 10000.
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from nsrl.envs import make
from nsrl.envs.base import EvalCaps
from nsrl.evaluation import sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import evaluate_batch, record_rollout


def forced_switches(env, arrays, split: str) -> str:
    params, inits = sample_episodes(env, jax.random.PRNGKey(1), split, 1)
    first = jax.tree_util.tree_map(lambda a: a[0], params)
    trace = record_rollout(env, arrays, first, inits[0], env.caps, env.caps.max_steps)
    length = int(trace.length)
    modes = np.asarray(trace.modes[:length])
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(modes)) + 1, [length]])
    dwell = np.diff(bounds)
    x = float(np.asarray(trace.states)[length - 1][0])
    cycle = "".join(map(str, modes[bounds[:-1]][:12]))
    return (f"{split}: x {x:.2f} in {length * env.dt:.1f} s, {len(dwell)} mode entries, "
            f"{int((dwell >= env.caps.steps_per_mode).sum())} ended by the cap, modes {cycle}…")


def main(paths: list[str]) -> None:
    env = make("swimmer")
    params, inits = sample_episodes(env, jax.random.PRNGKey(7), "train", 20)
    for path in paths:
        arrays = compile_machine(StateMachine.load(path))
        print(path)
        for split in ("train", "test"):
            print("  " + forced_switches(env, arrays, split))
        cells = []
        for steps in (env.caps.steps_per_mode, 60, 100, 10_000):
            caps = EvalCaps(env.caps.max_switches, steps, env.caps.max_steps)
            o = evaluate_batch(env, arrays, params, inits, caps)
            cells.append(f"cap {steps}: {float(np.mean(o.success)):.2f} ({float(np.mean(o.steps)) * env.dt:.1f} s)")
        print("  train success with a longer mode cap: " + ", ".join(cells), flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
