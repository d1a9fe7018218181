"""Forward speed of the swimmer's control step on this CPU, CPU MuJoCo (the environment's step)
against MJX (the model its gradient uses), in one process.

    python benchmarks/swimmer_step_speed.py [--batch 64 256] [--steps 100]

One control step is 4 RK4 physics steps per episode. Each batch of episodes under ``vmap`` runs
``--steps`` control steps with a random action and a random ``dt`` in [0.01, 0.08] s per
episode and step (the teacher's variable segment steps), half the episodes with links 1.0 and
half with 0.75. Prints the compile-plus-run and the run time of each, the microseconds per
control step per episode (the cost unit of the swimmer's teacher and evaluation budgets), and
the ratio MJX / CPU. Pin with ``taskset`` to time one core.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from nsrl.envs import make
from nsrl.envs.swimmer import _simulate, simulate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args()
    env = make("swimmer")
    key = jax.random.PRNGKey(0)
    for batch in args.batch:
        lengths = jnp.where(jnp.arange(batch) % 2 == 0, 1.0, 0.75)
        params = {"link_length": lengths, "distance": jnp.full(batch, 8.0)}
        states = jax.vmap(env.init)(jax.random.split(key, batch), params)
        actions = jax.random.uniform(key, (args.steps, batch, env.action_dim), minval=-5.0, maxval=5.0)
        dts = jax.random.uniform(jax.random.fold_in(key, 1), (args.steps, batch), minval=0.01, maxval=0.08)
        per_step = {}
        for name, step in (("cpu mujoco", simulate), ("mjx", _simulate)):
            @jax.jit
            def rollout(x, step=step):
                def body(x, inputs):
                    a, dt = inputs
                    return jax.vmap(step)(x, jax.vmap(env.controls)(x, a), lengths, dt), None

                return jax.lax.scan(body, x, (actions, dts))[0]

            t = time.perf_counter()
            jax.block_until_ready(rollout(states))
            first = time.perf_counter() - t
            t = time.perf_counter()
            jax.block_until_ready(rollout(states))
            run = time.perf_counter() - t
            per_step[name] = run / (args.steps * batch) * 1e6
            print(f"batch {batch}, {name}: compile+run {first:.1f} s, run {run:.3f} s, "
                  f"{per_step[name]:.1f} µs per control step per episode", flush=True)
        print(f"batch {batch}: mjx / cpu mujoco = {per_step['mjx'] / per_step['cpu mujoco']:.1f}", flush=True)


if __name__ == "__main__":
    main()
