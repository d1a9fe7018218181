"""Evaluate a state-machine policy on a split: success fraction and error statistics.

Success rule (reference §2.6): summed safety error ≤ 0.05 and final goal error < 0.1.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import jax
import numpy as np

from nsrl.envs.base import Array, Env, EnvError, EvalCaps, Params, SplitSpec
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import RolloutOutcome, evaluate_batch, record_rollout


@dataclass(frozen=True)
class EvalSummary:
    """Aggregate results of ``rollouts`` closed-loop rollouts."""

    env: str
    split: str
    rollouts: int
    success: float
    mean_safety_error: float
    mean_final_goal_error: float
    mean_time: float
    mean_switches: float
    non_finite: int
    seconds: float

    def to_dict(self) -> dict:
        return asdict(self)

    def to_text(self) -> str:
        return (
            f"{self.env} [{self.split}] {self.rollouts} rollouts: success {self.success:.3f}, "
            f"mean safety error {self.mean_safety_error:.4f}, mean final goal error "
            f"{self.mean_final_goal_error:.4f}, mean time {self.mean_time:.2f} s, "
            f"mean mode entries {self.mean_switches:.1f}"
            + (f", {self.non_finite} non-finite (simulator NaN)" if self.non_finite else "")
        )


def check_compatible(env: Env, machine: StateMachine) -> None:
    """Raise :class:`EnvError` if ``machine`` cannot run in ``env``."""
    if machine.env is not None and machine.env != env.name:
        raise EnvError(f"the policy is for env {machine.env!r}, not {env.name!r}")
    if len(machine.feature_names) != env.feature_dim:
        raise EnvError(
            f"the policy reads {len(machine.feature_names)} features but env {env.name!r} has "
            f"{env.feature_dim} ({', '.join(env.feature_names)})"
        )
    if len(machine.action_names) != env.action_dim:
        raise EnvError(
            f"the policy outputs {len(machine.action_names)} actions but env {env.name!r} takes "
            f"{env.action_dim} ({', '.join(env.action_names)})"
        )


def sample_episodes(env: Env, key: jax.Array, split: SplitSpec, n: int) -> tuple[dict, jax.Array]:
    """``n`` parameter draws and matching initial states."""
    if n <= 0:
        raise EnvError(f"the number of rollouts must be positive, got {n}")
    kp, ki = jax.random.split(key)
    params = env.sample_params_batch(kp, split, n)
    inits = jax.vmap(env.init)(jax.random.split(ki, n), params)
    return params, inits


def evaluate_outcomes(env: Env, machine: StateMachine, split: SplitSpec = "test", rollouts: int = 1000,
                      seed: int = 0, caps: EvalCaps | None = None) -> RolloutOutcome:
    """Per-rollout outcomes of ``machine`` on ``rollouts`` episodes of ``split``."""
    check_compatible(env, machine)
    params, inits = sample_episodes(env, jax.random.PRNGKey(seed), split, rollouts)
    return evaluate_batch(env, compile_machine(machine), params, inits, caps or env.caps)


def evaluate(env: Env, machine: StateMachine, split: SplitSpec = "test", rollouts: int = 1000,
             seed: int = 0, caps: EvalCaps | None = None) -> EvalSummary:
    """Evaluate ``machine`` on ``rollouts`` episodes drawn from ``split``."""
    start = time.perf_counter()
    out = evaluate_outcomes(env, machine, split, rollouts, seed, caps)
    jax.block_until_ready(out)
    seconds = time.perf_counter() - start
    o = jax.tree_util.tree_map(np.asarray, out)
    return EvalSummary(
        env=env.name,
        split=split if isinstance(split, str) else _split_label(split),
        rollouts=rollouts,
        success=float(o.success.mean()),
        mean_safety_error=float(np.nanmean(np.where(o.finite, o.safety, np.nan))) if o.finite.any() else float("nan"),
        mean_final_goal_error=float(np.nanmean(np.where(o.finite, o.goal, np.nan))) if o.finite.any() else float("nan"),
        mean_time=float(o.steps.mean() * env.dt),
        mean_switches=float(o.switches.mean()),
        non_finite=int((~o.finite).sum()),
        seconds=seconds,
    )


def _split_label(split) -> str:
    parts = []
    for k, v in split.items():
        parts.append(f"{k}={v}" if isinstance(v, (int, float)) else f"{k}={v[0]}:{v[1]}")
    return ",".join(parts)


def success_rate(env: Env, machine: StateMachine, params: Params, inits: Array, caps: EvalCaps) -> float:
    """The fraction of the episodes ``(params, inits)`` that ``machine`` solves under ``caps``."""
    return float(np.asarray(evaluate_batch(env, compile_machine(machine), params, inits, caps).success).mean())


@dataclass(frozen=True)
class RecordedEpisodes:
    """The first ``record_steps`` steps of a batch of episodes under one machine."""

    features: np.ndarray  #: (n, T + 1, F), the features of every recorded state
    modes: np.ndarray  #: (n, T), the mode active at each step
    taken: np.ndarray  #: (n, T), whether the episode was still running at that step

    def in_mode(self, mode: int) -> np.ndarray:
        """Where ``mode`` is active, (n, T)."""
        return (self.modes == mode) & self.taken

    def switches(self, source: int, target: int) -> np.ndarray:
        """The features of every state at which the machine switched from ``source`` to ``target``."""
        fired = (self.modes[:, :-1] == source) & (self.modes[:, 1:] == target) & self.taken[:, 1:]
        return self.features[:, 1:-1][fired]

    def states_taken(self) -> np.ndarray:
        """(n, T + 1): whether each recorded state was reached (the initial one always)."""
        return np.concatenate([np.ones_like(self.taken[:, :1]), self.taken], axis=1)


def record_episodes(env: Env, machine: StateMachine, params: Params, inits: Array, caps: EvalCaps,
                    record_steps: int) -> RecordedEpisodes:
    """Record the episodes ``(params, inits)`` of ``machine`` for at most ``record_steps`` steps."""
    arrays = compile_machine(machine)
    runs = jax.vmap(lambda p, x: record_rollout(env, arrays, p, x, caps, record_steps))(params, inits)
    features = jax.vmap(jax.vmap(env.features, in_axes=(0, None)))(runs.states, params)
    steps = np.arange(runs.modes.shape[1])[None, :]
    return RecordedEpisodes(np.asarray(features), np.asarray(runs.modes), steps < np.asarray(runs.length)[:, None])
