"""Forward speed of the MJX swimmer on this CPU: one control step (4 RK4 physics steps) per
episode, for batches of episodes under ``vmap``, 100 steps per timed call.

    python benchmarks/swimmer_step_speed.py [--batch 64 256]

Prints the compile-plus-run and the run time of each batch size and the microseconds per
control step per episode (the cost unit of the swimmer's teacher and evaluation budgets).
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from nsrl.envs import make


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args()
    env = make("swimmer")
    key = jax.random.PRNGKey(0)
    for batch in args.batch:
        params = jax.vmap(lambda k: env.sample_params(k, "train"))(jax.random.split(key, batch))
        states = jax.vmap(env.init)(jax.random.split(key, batch), params)
        actions = jnp.zeros((batch, env.action_dim))

        @jax.jit
        def rollout(x, p):
            def body(x, _):
                return jax.vmap(env.step)(x, actions, p), None

            return jax.lax.scan(body, x, None, length=args.steps)[0]

        t = time.perf_counter()
        jax.block_until_ready(rollout(states, params))
        first = time.perf_counter() - t
        t = time.perf_counter()
        jax.block_until_ready(rollout(states, params))
        run = time.perf_counter() - t
        print(f"batch {batch}: compile+run {first:.1f} s, run {run:.3f} s, "
              f"{run / (args.steps * batch) * 1e6:.1f} µs per control step per episode", flush=True)


if __name__ == "__main__":
    main()
