"""Multi-agent environments by name: ``make("random-cross")``.

Kept apart from the single-agent registry (:mod:`nsrl.envs.registry`) because these
environments follow a different contract (:mod:`nsrl.envs.multiagent.base`).
"""

from __future__ import annotations

import importlib
from typing import Any

from nsrl.envs.base import EnvError
from nsrl.envs.multiagent.base import MultiAgentEnv

# name -> ("module:Class", constructor keyword arguments); imported lazily.
_REGISTRY: dict[str, tuple[str, dict[str, Any]]] = {
    "random-cross": ("nsrl.envs.multiagent.random_cross:RandomCross", {}),
    "random-grid": ("nsrl.envs.multiagent.random_grid:RandomGrid", {}),
    # thesis §7.7.4: every link fails with probability 0.5; the best program there had
    # K = 4 rules, so the degree bound of this variant is 4
    "random-grid-noisy": ("nsrl.envs.multiagent.random_grid:RandomGrid",
                          {"name": "random-grid-noisy", "link_failure": 0.5, "degree_bound": 4}),
    "unlabeled-goals": ("nsrl.envs.multiagent.unlabeled_goals:UnlabeledGoals", {}),
}
_INSTANCES: dict[str, MultiAgentEnv] = {}


def names() -> list[str]:
    """Names of all registered multi-agent environments."""
    return sorted(_REGISTRY)


def make(name: str) -> MultiAgentEnv:
    """The (shared, stateless) multi-agent environment registered under ``name``."""
    if name not in _INSTANCES:
        if name not in _REGISTRY:
            raise EnvError(f"unknown multi-agent environment {name!r}; known: {', '.join(names())}")
        target, kwargs = _REGISTRY[name]
        module, cls = target.split(":")
        _INSTANCES[name] = getattr(importlib.import_module(module), cls)(**kwargs)
    return _INSTANCES[name]
