"""Verification models by environment name: ``model_for("car")``.

A model restates one environment over a generic number type (see
:mod:`nsrl.verify.models.base`). A new environment becomes verifiable with one module here
plus one entry in ``_MODELS``.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable

from nsrl.errors import UserInputError
from nsrl.verify.models.base import VerificationModel

_MODELS: dict[str, "str | Callable[[], VerificationModel]"] = {
    "car": "nsrl.verify.models.car:CarModel",
    "pendulum": "nsrl.verify.models.pendulum:PendulumModel",
    "mountain_car": "nsrl.verify.models.mountain_car:MountainCarModel",
    "cartpole": "nsrl.verify.models.cartpole:CartpoleModel",
}
_CACHE: dict[str, VerificationModel] = {}


class NoVerificationModel(UserInputError):
    """The environment has no verification model."""


def model_names() -> list[str]:
    return sorted(_MODELS)


def register_model(env_name: str, target: "str | Callable[[], VerificationModel]") -> None:
    """Register a ``"module:Class"`` path or a factory as the verification model of ``env_name``.

    Worker processes of a parallel run import models by path, so a factory registered at
    run time is only seen by ``jobs=1`` runs.
    """
    _MODELS[env_name] = target
    _CACHE.pop(env_name, None)


def model_for(env_name: str) -> VerificationModel:
    """The (stateless, shared) verification model of environment ``env_name``."""
    if env_name in _CACHE:
        return _CACHE[env_name]
    if env_name not in _MODELS:
        raise NoVerificationModel(
            f"no verification model for env {env_name!r}; verifiable: {', '.join(model_names())}"
        )
    target = _MODELS[env_name]
    if callable(target):
        model = target()
    else:
        module, cls = target.split(":")
        model = getattr(importlib.import_module(module), cls)()
    _CACHE[env_name] = model
    return model


__all__ = ["VerificationModel", "NoVerificationModel", "model_for", "model_names", "register_model"]
