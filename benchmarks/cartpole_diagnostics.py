"""Two diagnostics of cartpole machines (BENCHMARKS.md, issue 4, session 16).

* How far and how fast the cart has run at the end of the 300 s test episodes: the benchmark
  limits only the pole's angle, so a machine may keep the pole up while the cart speeds
  away. Test success and the median final |x| and |v| over 200 test episodes (draw 1).
* How close the pole comes to its 0.21 rad limit: the largest |θ| over 30 training episodes,
  and over the second half of 5 test episodes.

Usage: python benchmarks/cartpole_diagnostics.py POLICY [POLICY ...]
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from nsrl.envs import make
from nsrl.evaluation import sample_episodes
from nsrl.programs.executor import MachineArrays, compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import evaluate_batch, record_rollout

THETA = 2


def largest_angle(env, machine: MachineArrays, split: str, episodes: int, max_steps: int, second_half: bool) -> float:
    """The largest |θ| over ``episodes`` rollouts of ``split`` (draw 1), recorded in one batch."""
    params, inits = sample_episodes(env, jax.random.PRNGKey(1), split, episodes)
    record = jax.jit(jax.vmap(lambda p, x: record_rollout(env, machine, p, x, env.caps, max_steps)))
    trajectories = record(params, inits)
    theta = np.abs(np.asarray(trajectories.states[..., THETA]))  # (episodes, max_steps + 1)
    lengths = np.asarray(trajectories.length)
    return max(float(row[(length + 1) // 2 if second_half else 0: length + 1].max())
               for row, length in zip(theta, lengths))


def main(paths: list[str]) -> None:
    env = make("cartpole")
    params, inits = sample_episodes(env, jax.random.PRNGKey(1), "test", 200)
    for path in paths:
        machine = compile_machine(StateMachine.load(path))
        outcome = evaluate_batch(env, machine, params, inits, env.caps)
        final = np.asarray(outcome.final_state)
        train_theta = largest_angle(env, machine, "train", 30, 500, second_half=False)
        test_theta = largest_angle(env, machine, "test", 5, 30_000, second_half=True)
        print(f"{path}: test success {float(np.asarray(outcome.success).mean()):.3f}, "
              f"median final |x| {np.median(np.abs(final[:, 0])):.0f} m, "
              f"median final |v| {np.median(np.abs(final[:, 1])):.1f} m/s; "
              f"largest |theta| {train_theta:.3f} rad in training, {test_theta:.3f} in the second half at test")


if __name__ == "__main__":
    main(sys.argv[1:])
