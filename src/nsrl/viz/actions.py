"""Action versus time, one subplot per action, coloured by mode (thesis Figure 6-13).

A state-machine policy shows up as piecewise-constant (or piecewise-affine) curves whose
pieces repeat with the mode loop; the raw policy outputs in ``[−5, 5]`` are plotted, before
the environment's clipping and scaling.
"""

from __future__ import annotations

from collections.abc import Sequence

from matplotlib.figure import Figure

from nsrl.viz.data import RolloutData
from nsrl.viz.figures import draw_by_mode, mode_legend_handles, new_figure


def plot_actions(rollout: RolloutData, action_names: Sequence[str], title: str | None = None) -> Figure:
    """One subplot per action component against time."""
    count = len(action_names)
    fig = new_figure(7.0, 1.2 + 1.6 * count)
    axes = fig.subplots(count, 1, sharex=True, squeeze=False)[:, 0]
    times = rollout.times
    for j, (ax, name) in enumerate(zip(axes, action_names)):
        draw_by_mode(ax, times, rollout.actions[:, j], rollout.modes, per_step=True)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    fig.legend(handles=mode_legend_handles(rollout.mode_names), loc="outside lower center", fontsize=8,
               ncols=min(len(rollout.mode_names), 8))
    if title is not None:
        fig.suptitle(title, fontsize=10)
    return fig
