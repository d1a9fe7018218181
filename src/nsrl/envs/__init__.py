"""Functional, differentiable JAX simulators (see :mod:`nsrl.envs.base` for the contract)."""

from nsrl.envs.base import Env, EnvError, EvalCaps, LearnDefaults
from nsrl.envs.registry import make, names, register

__all__ = ["Env", "EnvError", "EvalCaps", "LearnDefaults", "make", "names", "register"]
