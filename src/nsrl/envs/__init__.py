"""Functional, differentiable JAX simulators (see :mod:`nsrl.envs.base` for the contract)."""

from nsrl.envs.base import Env, EnvError, EvalCaps, LearnDefaults
from nsrl.envs.gym_adapter import register_gym_envs
from nsrl.envs.registry import make, names, register

# Gymnasium ids ("nsrl/Car-v0", ...) for every env class that declares one; cheap: nothing
# is constructed and env modules are not imported.
register_gym_envs()

__all__ = ["Env", "EnvError", "EvalCaps", "LearnDefaults", "make", "names", "register",
           "register_gym_envs"]
