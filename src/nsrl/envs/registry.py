"""Environments by name: ``make("car")``. A new benchmark is one module plus one entry here."""

from __future__ import annotations

import importlib
from collections.abc import Callable

from nsrl.envs.base import Env, EnvError

# name -> "module:Class"; imported lazily so that importing nsrl stays cheap.
_REGISTRY: dict[str, str] = {
    "car": "nsrl.envs.car:Car",
    "quad": "nsrl.envs.quad:Quad",
    "quad_po": "nsrl.envs.quad_po:QuadPO",
    "pendulum": "nsrl.envs.pendulum:Pendulum",
    "cartpole": "nsrl.envs.cartpole:Cartpole",
    "acrobot": "nsrl.envs.acrobot:Acrobot",
    "mountain_car": "nsrl.envs.mountain_car:MountainCar",
    "swimmer": "nsrl.envs.swimmer:Swimmer",
}
_INSTANCES: dict[str, Env] = {}


def register(name: str, target: str | Callable[[], Env]) -> None:
    """Register an environment under ``name`` (a ``"module:Class"`` path or a factory)."""
    if callable(target):
        _INSTANCES.pop(name, None)
        _FACTORIES[name] = target
    else:
        _REGISTRY[name] = target


_FACTORIES: dict[str, Callable[[], Env]] = {}


def names() -> list[str]:
    """Names of all registered environments."""
    return sorted(set(_REGISTRY) | set(_FACTORIES))


def target(name: str) -> str | Callable[[], Env]:
    """What ``name`` is registered as (a ``"module:Class"`` path or a factory), not imported."""
    if name in _FACTORIES:
        return _FACTORIES[name]
    if name in _REGISTRY:
        return _REGISTRY[name]
    raise EnvError(f"unknown environment {name!r}; known: {', '.join(names())}")


def make(name: str) -> Env:
    """The (shared, stateless) environment registered under ``name``."""
    if name in _INSTANCES:
        return _INSTANCES[name]
    if name in _FACTORIES:
        env = _FACTORIES[name]()
    elif name in _REGISTRY:
        module, cls = _REGISTRY[name].split(":")
        env = getattr(importlib.import_module(module), cls)()
    else:
        raise EnvError(f"unknown environment {name!r}; known: {', '.join(names())}")
    _INSTANCES[name] = env
    return env
