"""Where quad policies fail on the test split: inside the tunnel, at its end, or by the caps.

Usage: python benchmarks/quad_failure_sites.py POLICY.json [POLICY.json ...]

Runs each policy on the 1000 test episodes of ``nsrl eval --seed 1`` (the draw of
``eval.json``), records every rollout and sorts the failures by the x of their first unsafe
step: inside the tunnel (x < 80), in its last three segments (80 ≤ x < 83), past its end
(x ≥ 83; the test asks for (N + 3)/2 s, which carries the copter 1.3–4.7 units beyond the
80-segment tunnel). Failures that were never unsafe ran into the test caps (50 switches).
"""

from __future__ import annotations

import sys

import jax
import numpy as np

from nsrl.envs import make
from nsrl.evaluation import sample_episodes
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import record_rollout

TUNNEL_END = 83.0  # x_offset 3 + 80 segments
LAST_SEGMENTS = 80.0


def main(paths: list[str]) -> None:
    env = make("quad")
    params, inits = sample_episodes(env, jax.random.PRNGKey(1), "test", 1000)
    steps = int(np.ceil(float(params["segments"][0] + 3) / 2 / env.dt)) + 10
    for path in paths:
        arrays = compile_machine(StateMachine.load(path))
        record = jax.jit(jax.vmap(lambda p, x: record_rollout(env, arrays, p, x, env.caps, steps)))
        traj = record(params, inits)
        safety = np.asarray(jax.vmap(jax.vmap(env.safety_error, in_axes=(0, None)))(traj.states, params))
        success = np.asarray(traj.outcome.success)
        xs = np.asarray(traj.states[..., 0])
        failed = np.where(~success)[0]
        unsafe = [i for i in failed if (safety[i] > 0).any()]
        first_x = np.array([xs[i, np.argmax(safety[i] > 0)] for i in unsafe])
        print(f"{path}: success {success.mean():.3f}; {len(failed)} failures: "
              f"inside the tunnel {(first_x < LAST_SEGMENTS).sum()}, "
              f"last 3 segments {((first_x >= LAST_SEGMENTS) & (first_x < TUNNEL_END)).sum()}, "
              f"past the end {(first_x >= TUNNEL_END).sum()}, never unsafe (caps) {len(failed) - len(unsafe)}")


if __name__ == "__main__":
    main(sys.argv[1:])
