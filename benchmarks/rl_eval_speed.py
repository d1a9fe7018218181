"""Speed of the batched JAX evaluation of a trained PPO policy against per-step ``predict``.

python benchmarks/rl_eval_speed.py MODEL.zip ENV [ALGO] [STEPS]

Both paths run 1000 episodes of the test split; the ``predict`` path is stopped after STEPS
steps (default 2000) and its time per step is reported beside the batched path's full-horizon
time. The batched time includes compilation (reported separately from a second call).
"""

from __future__ import annotations

import sys
import time

from nsrl.baselines import jax_policy, ppo, rl_envs

model_path, env_name = sys.argv[1], sys.argv[2]
algo = sys.argv[3] if len(sys.argv) > 3 else "ppo"
steps = int(sys.argv[4]) if len(sys.argv) > 4 else 2000
model = ppo.load(algo, model_path)
horizon = rl_envs.task(env_name).horizon("test")
weights = jax_policy.export_policy(model)
carry = jax_policy.initial_carry(weights, 1000)
for label in ("first call (compiles)", "second call"):
    t0 = time.perf_counter()
    r = rl_envs.evaluate_jax_policy(env_name, jax_policy.apply, weights, carry, "test", 1000, seed=1)
    print(f"batched JAX, {label}: {time.perf_counter() - t0:.1f} s for the {horizon}-step horizon; "
          f"success {r.success:.3f}")
t0 = time.perf_counter()
r = rl_envs.evaluate_policy(env_name, ppo.policy_fn(model, algo), "test", 1000, seed=1, horizon=steps)
dt = time.perf_counter() - t0
print(f"per-step predict: {dt:.1f} s for {steps} steps = {1e3 * dt / steps:.2f} ms/step "
      f"-> ≈ {dt / steps * horizon:.0f} s for the full horizon if no episode ends early")
