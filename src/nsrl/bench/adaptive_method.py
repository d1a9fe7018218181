"""The ``adaptive`` method of ``nsrl bench control``: adaptive teaching (thesis ch. 5).

It learns a state machine with :class:`nsrl.learn.adaptive.AdaptiveTeaching` under the
environment's default learning configuration (``Env.learn_defaults``, reference §3.9),
writes ``policy.json`` and ``learn.json`` into the run directory and evaluates the policy
on the train and test splits with the executor of ``nsrl eval`` (reference §2.8: the
environment's test-time caps, goal-reached termination, success = summed safety ≤ 0.05
and final goal error < 0.1). A run directory that already holds a ``policy.json`` learned
with the same budget is reused: nothing is retrained, only re-evaluated. An interrupted
run (a checkpoint but no policy yet) is resumed; its ``learn_seconds`` then add the wall
time of the iterations the interrupted process finished (``learn_seconds_before_resume``).

Budgets: ``"default"`` is the full configuration of ``nsrl train``; ``"smoke"`` is a
deliberately tiny one (two teachers, one iteration, a few Adam steps) that only checks the
pipeline runs end to end.
"""

from __future__ import annotations

import datetime
import json
import platform
import time
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import jax
import numpy as np

from nsrl import __version__
from nsrl.bench.methods import MethodOutcome, cached_record, register_method
from nsrl.envs import Env, make
from nsrl.errors import UserInputError
from nsrl.evaluation import evaluate, evaluate_outcomes
from nsrl.learn.adaptive import AdaptiveConfig, AdaptiveTeaching
from nsrl.learn.teacher import TeacherConfig
from nsrl.programs.statemachine import StateMachine

#: Learning budgets by name; ``"default"`` is replaced by each benchmark's
#: ``AdaptiveConfig.for_env`` (the entry keeps the name known).
BUDGETS: dict[str, AdaptiveConfig] = {
    "default": AdaptiveConfig(),
    "smoke": AdaptiveConfig(num_teachers=2, max_iterations=1, reference_samples=4, rho=2,
                            validation_rollouts=8,
                            teacher=TeacherConfig(restarts=4, screen=2, iterations=3)),
}
#: Seed of the evaluation episodes (the same as ``nsrl train``'s eval.json).
EVAL_SEED = 1


def budget_config(budget: str, env: Env) -> AdaptiveConfig:
    """The :class:`AdaptiveConfig` of a named budget (``"default"``: ``env``'s own)."""
    if budget == "default":
        return AdaptiveConfig.for_env(env)
    try:
        return BUDGETS[budget]
    except KeyError:
        raise UserInputError(f"unknown budget {budget!r}; known: {', '.join(BUDGETS)}") from None


def goal_statistics(env: Env, machine: StateMachine, split: str, episodes: int, seed: int = EVAL_SEED) -> dict[str, float]:
    """Goal error G and time to goal T_G of thesis Figure 6-5 on ``episodes`` rollouts.

    G is the mean final goal error over all rollouts; T_G the mean time (s) of the rollouts
    that reached the goal (goal error < 0.1 at the end), NaN when none did.
    """
    o = jax.tree_util.tree_map(np.asarray, evaluate_outcomes(env, machine, split, episodes, seed))
    reached = o.finite & (o.goal < 0.1)
    goal = np.where(o.finite, o.goal, np.nan)
    return {
        "G": float(np.nanmean(goal)) if o.finite.any() else float("nan"),
        "T_G": float((o.steps[reached] * env.dt).mean()) if reached.any() else float("nan"),
        "reached": float(reached.mean()),
    }


def learn(env: Env, seed: int, run_dir: Path, cfg: AdaptiveConfig, budget: str) -> dict[str, Any]:
    """Learn a policy into ``run_dir`` (``policy.json``, ``learn.json``, checkpoint)."""
    run_dir.mkdir(parents=True, exist_ok=True)
    started, cpu_started = time.perf_counter(), time.process_time()
    learner = AdaptiveTeaching(cfg)
    # An interrupted run (checkpoint, no policy yet) continues where it stopped.
    resumed = (run_dir / "checkpoint.json").exists()
    try:
        result = learner.fit(env, seed, checkpoint_dir=run_dir, resume=resumed)
    except UserInputError:  # a checkpoint of another configuration: start afresh
        resumed = False
        result = learner.fit(env, seed, checkpoint_dir=run_dir)
    seconds = result.seconds_before_resume + time.perf_counter() - started
    # CPU time of this process (all threads; not the interrupted one of a resumed run): on a
    # shared machine wall time overstates the cost.
    cpu_seconds = time.process_time() - cpu_started
    provenance = {
        "produced_by": f"nsrl bench control --envs {env.name} --seeds {seed} --methods adaptive"
                       + ("" if budget == "default" else f" --budget {budget}"),
        "nsrl_version": __version__,
        "date": datetime.date.today().isoformat(),
        "machine": f"{platform.machine()}, {platform.python_implementation()} {platform.python_version()}",
        "seed": seed,
        "config": json.loads(json.dumps(cfg.resolved(env).to_dict())),
        **result.summary(),
    }
    m = result.machine
    machine = StateMachine(m.modes, m.transitions, m.feature_names, m.action_names, env.name, provenance)
    machine.save(run_dir / "policy.json")
    record = {"env": env.name, "seed": seed, "budget": budget, "learn_seconds": seconds,
              "learn_cpu_seconds": cpu_seconds, "resumed": resumed,
              "learn_seconds_before_resume": result.seconds_before_resume,
              **result.summary(), "seconds": result.seconds, "history": [asdict(r) for r in result.history]}
    (run_dir / "learn.json").write_text(json.dumps(record, indent=2) + "\n")
    return record


@register_method("adaptive")
def adaptive(env_name: str, seed: int, run_dir: Path, budget: str, episodes: int) -> MethodOutcome:
    """Adaptive teaching with the environment's default configuration."""
    env = make(env_name)
    cfg = budget_config(budget, env)
    run_dir = Path(run_dir)
    record = cached_record(run_dir, budget)
    cached = record is not None
    if record is None:
        record = learn(env, seed, run_dir, replace(cfg), budget)
    machine = StateMachine.load(run_dir / "policy.json")
    t0 = time.perf_counter()
    summaries = {split: evaluate(env, machine, split, episodes, seed=EVAL_SEED) for split in ("train", "test")}
    # G and T_G (Fig. 6-5) mean something only for goal-reaching (finite) systems.
    goals = {split: None if env.infinite else goal_statistics(env, machine, split, episodes)
             for split in ("train", "test")}
    extra = {
        "learn_seconds": record["learn_seconds"],
        "learn_cpu_seconds": record.get("learn_cpu_seconds"),
        "iterations": record["iterations"],
        "seconds": record["seconds"],
        "eval_seconds": time.perf_counter() - t0,
        "train": summaries["train"].to_dict(),
        "test": summaries["test"].to_dict(),
        "train_goal": goals["train"],
        "test_goal": goals["test"],
        "budget": budget,
        "policy": str(run_dir / "policy.json"),
    }
    return MethodOutcome(method="adaptive", env=env_name, seed=seed,
                         train_success=summaries["train"].success, test_success=summaries["test"].success,
                         wall_s=0.0 if cached else record["learn_seconds"], cached=cached, extra=extra)
