"""Multi-agent benchmarks of thesis chapter 7 as functional JAX simulators.

``make(name)`` returns ``random-cross``, ``random-grid``, ``random-grid-noisy`` (50 % link
failure, thesis §7.7.4) or ``unlabeled-goals``; :mod:`nsrl.envs.multiagent.base` describes
the contract and :class:`nsrl.envs.multiagent.pettingzoo_env.ParallelAdapter` wraps any of
them in PettingZoo's parallel API.
"""

from nsrl.envs.multiagent.base import CommDefaults, MultiAgentEnv, Observation
from nsrl.envs.multiagent.registry import make, names

__all__ = ["CommDefaults", "MultiAgentEnv", "Observation", "make", "names"]
