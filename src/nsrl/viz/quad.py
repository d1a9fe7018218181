"""The quadcopter tunnel scene of thesis Figure 6-2: floor, ceiling and the flight path.

The tunnel's floor and ceiling segments (reference §3.2, §3.3) are filled grey up to the
world limits 0 and 12, and the copter's path ``(x, y)`` is drawn coloured by the active
mode, so the climb/descend loop of the learned machine shows up as alternating colours.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import ArrayLike

from nsrl.envs.quad import SEGMENT_LENGTH, WORLD_BOTTOM, WORLD_TOP, X, X_OFFSET, Y
from nsrl.viz.data import RolloutData
from nsrl.viz.figures import draw_by_mode, mode_legend_handles, new_figure


def plot_quad_scene(rollout: RolloutData, params: Mapping[str, ArrayLike], title: str | None = None) -> Figure:
    """Draw one Quad / QuadPO rollout in its tunnel (``params``: floor, ceiling, segments)."""
    count = int(np.asarray(params["segments"]))
    floor = np.asarray(params["floor"])[:count]
    ceiling = np.asarray(params["ceiling"])[:count]
    edges = X_OFFSET + SEGMENT_LENGTH * np.arange(count + 1)
    fig = new_figure(10.0, 3.6)
    ax = fig.subplots()
    ax.stairs(floor, edges, baseline=WORLD_BOTTOM, fill=True, color="0.55")
    ax.stairs(np.full(count, WORLD_TOP), edges, baseline=ceiling, fill=True, color="0.55")
    draw_by_mode(ax, rollout.states[:, X], rollout.states[:, Y], rollout.modes, per_step=False)
    ax.set_xlim(min(0.0, float(rollout.states[:, X].min())), max(edges[-1], float(rollout.states[:, X].max())) + 1)
    ax.set_ylim(WORLD_BOTTOM, WORLD_TOP)
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.legend(handles=mode_legend_handles(rollout.mode_names), loc="upper right", fontsize=8)
    if title is not None:
        ax.set_title(title, fontsize=10)
    return fig
