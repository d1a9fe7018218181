"""Speed of the batched JAX evaluation of a trained PPO policy against per-step ``predict``.

python benchmarks/rl_eval_speed.py MODEL.zip ENV [ALGO] [STEPS]

Both paths run 1000 episodes of the test split, each until every episode has ended or the
horizon; the ``predict`` path is cut after STEPS steps (0, the default: not cut) and its time
per step is reported. The first batched call includes compilation.
"""

from __future__ import annotations

import sys
import time

from nsrl.baselines import jax_policy, ppo, rl_envs

model_path, env_name = sys.argv[1], sys.argv[2]
algo = sys.argv[3] if len(sys.argv) > 3 else "ppo"
steps = int(sys.argv[4]) if len(sys.argv) > 4 else 0
model = ppo.load(algo, model_path)
horizon = rl_envs.task(env_name).horizon("test")
weights = jax_policy.export_policy(model)
carry = jax_policy.initial_carry(weights, 1000)
for label in ("first call (compiles)", "second call"):
    t0 = time.perf_counter()
    r = rl_envs.evaluate_jax_policy(env_name, jax_policy.apply, weights, carry, "test", 1000, seed=1)
    print(f"batched JAX, {label}: {time.perf_counter() - t0:.1f} s for the {horizon}-step horizon; "
          f"success {r.success:.3f}, mean time to goal {r.mean_time_to_goal:.1f} s")
t0 = time.perf_counter()
calls = [0]
policy = ppo.policy_fn(model, algo)


def counted(obs, start):
    calls[0] += 1
    return policy(obs, start)


r = rl_envs.evaluate_policy(env_name, counted, "test", 1000, seed=1, horizon=steps or None)
dt = time.perf_counter() - t0
print(f"per-step predict: {dt:.1f} s for {calls[0]} steps = {1e3 * dt / calls[0]:.2f} ms/step; "
      f"success {r.success:.3f}")
