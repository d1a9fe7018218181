"""A recorded rollout as NumPy arrays, trimmed to the steps taken (no matplotlib here)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import Trajectory


@dataclass(frozen=True)
class RolloutData:
    """One recorded rollout, trimmed to the steps that were actually taken.

    ``states[i]`` is the state after ``i`` steps; ``modes[i]`` and ``actions[i]`` are the
    mode and raw action applied during step ``i`` (so ``states`` has one more row).
    """

    states: np.ndarray  # (T+1, state_dim)
    modes: np.ndarray  # (T,) mode indices
    actions: np.ndarray  # (T, action_dim)
    dt: float
    mode_names: tuple[str, ...]

    @classmethod
    def from_trajectory(cls, trajectory: Trajectory, machine: StateMachine, dt: float) -> "RolloutData":
        """Convert a :class:`nsrl.rollout.Trajectory` (JAX arrays) for plotting."""
        steps = int(trajectory.length)
        return cls(
            states=np.asarray(trajectory.states)[: steps + 1],
            modes=np.asarray(trajectory.modes)[:steps].astype(int),
            actions=np.asarray(trajectory.actions)[:steps],
            dt=float(dt),
            mode_names=machine.mode_names,
        )

    @property
    def steps(self) -> int:
        return len(self.modes)

    @property
    def times(self) -> np.ndarray:
        """Time of every row of ``states`` (``steps + 1`` values)."""
        return np.arange(self.steps + 1) * self.dt


def mode_runs(modes: np.ndarray) -> list[tuple[int, int, int]]:
    """Maximal runs of equal modes as ``(mode, first step, one past the last step)``."""
    if len(modes) == 0:
        return []
    breaks = np.flatnonzero(np.diff(modes)) + 1
    starts = np.concatenate([[0], breaks])
    stops = np.concatenate([breaks, [len(modes)]])
    return [(int(modes[a]), int(a), int(b)) for a, b in zip(starts, stops)]
