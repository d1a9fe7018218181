"""Where quad policies fail on the test split: inside the tunnel, at its end, or by the caps.

Usage: python benchmarks/quad_failure_sites.py POLICY.json [POLICY.json ...]

Runs each policy on the 1000 test episodes of ``nsrl eval --seed 1`` (the draw of
``eval.json``), records every rollout and sorts the failures by the x of their first unsafe
step: inside the tunnel, in its last three segments, past its end (the test asks for
(N + 3)/2 s, which carries the copter 1.3–4.7 units beyond the N = 80 segments). Failures that were never unsafe ran into the test caps (50 switches).
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from nsrl.envs import make
from nsrl.envs.quad import SEGMENT_LENGTH, X_OFFSET
from nsrl.evaluation import sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import record_rollout


def main(paths: list[str]) -> None:
    env = make("quad")
    params, inits = sample_episodes(env, jax.random.PRNGKey(1), "test", 1000)
    segments = float(params["segments"][0])  # the test split has one tunnel length
    tunnel_end = X_OFFSET + segments * SEGMENT_LENGTH
    last_segments = tunnel_end - 3 * SEGMENT_LENGTH
    steps = int(np.ceil((segments + 3) / 2 / env.dt)) + 10
    record = jax.jit(jax.vmap(lambda arrays, p, x: record_rollout(env, arrays, p, x, env.caps, steps),
                              in_axes=(None, 0, 0)))
    unsafe_steps = jax.jit(jax.vmap(jax.vmap(env.safety_error, in_axes=(0, None))))
    for path in paths:
        traj = record(compile_machine(StateMachine.load(path)), params, inits)
        safety = np.asarray(unsafe_steps(traj.states, params))
        success = np.asarray(traj.outcome.success)
        xs = np.asarray(traj.states[..., 0])
        failed = np.where(~success)[0]
        unsafe = [i for i in failed if (safety[i] > 0).any()]
        first_x = np.array([xs[i, np.argmax(safety[i] > 0)] for i in unsafe])
        print(f"{path}: success {success.mean():.3f}; {len(failed)} failures: "
              f"inside the tunnel {(first_x < last_segments).sum()}, "
              f"last 3 segments {((first_x >= last_segments) & (first_x < tunnel_end)).sum()}, "
              f"past the end {(first_x >= tunnel_end).sum()}, never unsafe (caps) {len(failed) - len(unsafe)}")


if __name__ == "__main__":
    main(sys.argv[1:])
