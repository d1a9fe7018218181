"""The picture of one rollout for any registered environment.

:func:`plot_scene` uses the drawing registered for the env in ``SCENES`` (the car's scene of
thesis Figure 1-1) and otherwise falls back to
:func:`nsrl.viz.timeseries.plot_timeseries`, so every env can be plotted. A new scene is a
module in this package plus one entry in ``SCENES``.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping

from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from nsrl.envs.base import Env
from nsrl.viz.data import RolloutData
from nsrl.viz.timeseries import plot_timeseries

# env name -> "module:function"; the function takes (rollout, params, title=...) -> Figure.
SCENES: dict[str, str] = {
    "car": "nsrl.viz.car:plot_car_scene",
    "quad": "nsrl.viz.quad:plot_quad_scene",
    "quad_po": "nsrl.viz.quad:plot_quad_scene",
}


def plot_scene(env: Env, rollout: RolloutData, params: Mapping[str, ArrayLike],
               title: str | None = None) -> Figure:
    """The env's scene if it has one, else state components and actions against time."""
    target = SCENES.get(env.name)
    if target is None:
        return plot_timeseries(rollout, env.state_names, env.action_names, title=title)
    module, function = target.split(":")
    return getattr(importlib.import_module(module), function)(rollout, params, title=title)
