"""The car scene of thesis Figure 1-1: parked cars, road limits, and the car's footprints.

The two parked cars are black boxes ``x ∈ [0.1, 1.9]`` at ``y ∈ [−2.5, 2.5]`` (behind) and
``y ∈ [d − 2.5, d + 2.5]`` (in front); the road ends at ``x = 2.5`` and ``x = −5``
(reference §3.1). The moving car's rectangle is drawn every ``every`` steps, coloured by the
mode that brought it there, and at every mode switch, so the back-and-forth repetitions of
the learned loop show up as alternating colours.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon, Rectangle
from numpy.typing import ArrayLike

from nsrl.envs import car
from nsrl.viz.data import RolloutData, mode_runs
from nsrl.viz.figures import mode_color, mode_legend_handles, new_figure

_PARKED = dict(facecolor="black", edgecolor="black")
_MARGIN = 1.0
_corners = jax.jit(jax.vmap(car.vertices))


def footprints(states: np.ndarray) -> np.ndarray:
    """Corners of the car at each state, shape ``(n, 4, 2)`` (the env's own geometry)."""
    return np.asarray(_corners(states[:, 0], states[:, 1], states[:, 2]))


def plot_car_scene(rollout: RolloutData, params: Mapping[str, ArrayLike], every: int = 25,
                   title: str | None = None) -> Figure:
    """Draw one car rollout; ``params["d"]`` is the front car's centre ``y``.

    Footprints are drawn every ``every`` steps, at every mode switch and at the end.
    """
    if every < 1:
        raise ValueError(f"every must be at least 1, got {every}")
    d = float(params["d"])
    switches = {first for _, first, _ in mode_runs(rollout.modes)}
    shown = sorted(set(range(0, rollout.steps + 1, every)) | switches | {rollout.steps})
    corners = footprints(rollout.states[shown])
    fig = new_figure(4.8, 8.0)
    ax = fig.add_subplot()

    for centre_y in (0.0, d):
        ax.add_patch(Rectangle((car.LANE_INNER_X, centre_y - car.HALF_LENGTH), car.CAR_WIDTH,
                               car.CAR_LENGTH, **_PARKED))
    for x in (car.ROAD_LEFT, car.ROAD_RIGHT):
        ax.axvline(x, color="0.3", linewidth=2.0)
    ax.axvline(car.GOAL_X, color="0.5", linewidth=1.0, linestyle=":")

    ax.plot(rollout.states[:, 0], rollout.states[:, 1], color="0.6", linewidth=0.8, zorder=1)
    for index, box in zip(shown, corners):
        # The state after step i was reached in mode modes[i-1]; the initial state takes
        # the colour of the first mode.
        mode = int(rollout.modes[max(index - 1, 0)]) if rollout.steps else 0
        last = index == rollout.steps
        ax.add_patch(Polygon(box, closed=True, facecolor=mode_color(mode), alpha=0.6 if last else 0.15,
                             edgecolor=mode_color(mode), linewidth=1.6 if last else 0.8, zorder=2))

    ax.set_xlim(car.ROAD_LEFT - _MARGIN, car.ROAD_RIGHT + _MARGIN)
    ax.set_ylim(min(-car.HALF_LENGTH, float(np.min(corners[..., 1]))) - _MARGIN,
                max(d + car.HALF_LENGTH, float(np.max(corners[..., 1]))) + _MARGIN)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    handles = mode_legend_handles(rollout.mode_names) + [
        Line2D([], [], color="0.5", linestyle=":", label="goal x ≤ −0.8"),
    ]
    ax.legend(handles=handles, loc="lower left", fontsize=8, framealpha=0.9)
    ax.set_title(title if title is not None else f"car, d = {d:.2f}", fontsize=10)
    return fig
