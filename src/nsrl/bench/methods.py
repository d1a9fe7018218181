"""The registry of policy-learning methods that ``nsrl bench control`` compares.

A method takes an environment name, a seed, a run directory and a budget name, learns a
policy (or loads it from the run directory when it is already there, so that re-running a
table does not retrain) and returns a :class:`MethodOutcome` with its evaluation on the
train and test splits under the same success rule as ``nsrl eval``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Protocol


@dataclass
class MethodOutcome:
    """What one (method, environment, seed) run produced."""

    method: str
    env: str
    seed: int
    train_success: float
    test_success: float
    wall_s: float  # learning time; 0.0 when loaded from cache
    cached: bool = False
    extra: dict[str, Any] = field(default_factory=dict)  # e.g. goal error G, time to goal T_G, budget

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class Method(Protocol):
    def __call__(self, env_name: str, seed: int, run_dir: Path, budget: str, episodes: int) -> MethodOutcome:
        """Learn (or load from ``run_dir``) and evaluate over ``episodes`` rollouts per split."""


METHODS: dict[str, Method] = {}


def cached_record(run_dir: Path, budget: str) -> dict[str, Any] | None:
    """The ``learn.json`` of a finished run with this budget in ``run_dir``, if any."""
    try:
        record = json.loads((run_dir / "learn.json").read_text())
    except (OSError, ValueError):
        return None
    if record.get("budget") != budget or not (run_dir / "policy.json").exists():
        return None
    return record


def register_method(name: str) -> Callable[[Method], Method]:
    """Decorator: make ``name`` available to ``nsrl bench control --methods``."""

    def wrap(fn: Method) -> Method:
        METHODS[name] = fn
        return fn

    return wrap
