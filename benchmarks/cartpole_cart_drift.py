"""How far and how fast the cart runs on the cartpole's test split (BENCHMARKS.md, issue 4,
session 16). The benchmark limits only the pole's angle, so a machine may keep the pole up
while the cart speeds away; this prints, for each policy, test success and the median final
|x| and |v| over 200 test episodes (evaluation draw 1).

Usage: python benchmarks/cartpole_cart_drift.py POLICY [POLICY ...]
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from nsrl.envs import make
from nsrl.evaluation import sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import evaluate_batch


def main(paths: list[str]) -> None:
    env = make("cartpole")
    params, inits = sample_episodes(env, jax.random.PRNGKey(1), "test", 200)
    for path in paths:
        outcome = evaluate_batch(env, compile_machine(StateMachine.load(path)), params, inits, env.caps)
        final = np.asarray(outcome.final_state)
        print(f"{path}: test success {float(np.asarray(outcome.success).mean()):.3f}, "
              f"median final |x| {np.median(np.abs(final[:, 0])):.0f} m, "
              f"median final |v| {np.median(np.abs(final[:, 1])):.1f} m/s, "
              f"median time {np.median(final[:, 4]):.1f} s")


if __name__ == "__main__":
    main(sys.argv[1:])
