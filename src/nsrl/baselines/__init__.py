"""Baselines of thesis §6.2: PPO (MLP), PPO-LSTM and direct optimization of a state machine.

Importing this package registers the methods ``"ppo"``, ``"ppo-lstm"`` and ``"direct-opt"``
with :data:`nsrl.bench.methods.METHODS` for ``nsrl bench control``. The PPO methods need the
``baselines`` extra (``pip install -e ".[baselines]" torch==2.13.0``); torch and
stable-baselines3 are imported only when a PPO method runs, so direct-opt works without it.
"""

from __future__ import annotations

import time
from pathlib import Path

from nsrl.bench.methods import MethodOutcome, register_method

__all__ = ["ppo_method", "ppo_lstm_method", "direct_opt_method"]


def _rl_outcome(algo: str, env_name: str, seed: int, run_dir: Path, budget: str, episodes: int) -> MethodOutcome:
    from nsrl.baselines import ppo
    from nsrl.envs import make

    t0 = time.perf_counter()
    result = ppo.run(algo, env_name, seed, Path(run_dir), budget, episodes)
    test = result["test"]
    extra = {
        "learn_seconds": result["learn_seconds"],
        "eval_seconds": time.perf_counter() - t0 - (0.0 if result["cached"] else result["learn_seconds"]),
        "budget": budget,
        "budget_plan": result["budget_plan"],
        "best_config": result["best"]["config"],
        "model": result["best"]["model"],
        "train": result["train"],
        "test": test,
    }
    if not make(env_name).infinite:
        for split in ("train", "test"):
            r = result[split]
            extra[f"{split}_goal"] = {"G": r["mean_final_goal_error"], "T_G": r["mean_time_to_goal"],
                                      "reached": r["goal_reached"]}
    return MethodOutcome(method=algo, env=env_name, seed=seed, train_success=result["train"]["success"],
                         test_success=test["success"], wall_s=0.0 if result["cached"] else result["learn_seconds"],
                         cached=result["cached"], extra=extra)


@register_method("ppo")
def ppo_method(env_name: str, seed: int, run_dir: Path, budget: str, episodes: int) -> MethodOutcome:
    """PPO with a 2×64 tanh MLP policy (thesis §6.2.1)."""
    return _rl_outcome("ppo", env_name, seed, run_dir, budget, episodes)


@register_method("ppo-lstm")
def ppo_lstm_method(env_name: str, seed: int, run_dir: Path, budget: str, episodes: int) -> MethodOutcome:
    """Recurrent PPO with a 128-unit LSTM policy (thesis §6.2.1)."""
    return _rl_outcome("ppo-lstm", env_name, seed, run_dir, budget, episodes)


@register_method("direct-opt")
def direct_opt_method(env_name: str, seed: int, run_dir: Path, budget: str, episodes: int) -> MethodOutcome:
    """All state-machine parameters at once by gradient on the batched loss (thesis §6.2.2)."""
    from nsrl.baselines.direct_opt import method_outcome

    return method_outcome(env_name, seed, Path(run_dir), budget, episodes)
