"""What the swimmer's shaping objective charges a swimming machine (BENCHMARKS.md, issue 4,
session 14; the reason the swimmer's default objective weight is 0).

    python benchmarks/swimmer_objective.py POLICY [--seed S]

Runs POLICY on one training episode (the draw of ``--seed``) and prints the distance covered,
the time taken, and the objective summed over the steps, split into its backward term
0.1·max(0, −vx) and its off-lane term 0.1·max(0, |y| − 1). The goal error of standing still
is the training distance, 8.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from nsrl.envs import make
from nsrl.envs.swimmer import BACKWARD_WEIGHT, LANE_HALF_WIDTH, VX, X, Y
from nsrl.evaluation import sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import record_rollout


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    env = make("swimmer")
    params, inits = sample_episodes(env, jax.random.PRNGKey(args.seed), "train", 1)
    p = jax.tree_util.tree_map(lambda a: a[0], params)
    trajectory = record_rollout(env, compile_machine(StateMachine.load(args.policy)), p, inits[0], env.caps,
                                env.caps.max_steps)
    n = int(trajectory.length)
    states = np.asarray(trajectory.states[1:n + 1], dtype=np.float64)
    backward = BACKWARD_WEIGHT * np.maximum(-states[:, VX], 0.0).sum()
    off_lane = BACKWARD_WEIGHT * np.maximum(np.abs(states[:, Y]) - LANE_HALF_WIDTH, 0.0).sum()
    print(f"{args.policy}: x = {states[-1, X]:.2f} after {n * env.dt:.2f} s; objective {backward + off_lane:.2f} "
          f"(backward {backward:.2f}, off-lane {off_lane:.2f}); goal error of staying still "
          f"{float(p['distance']):.0f}")


if __name__ == "__main__":
    main()
