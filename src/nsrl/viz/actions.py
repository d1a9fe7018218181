"""Action versus time, one subplot per action, coloured by mode (thesis Figure 6-13).

A state-machine policy shows up as piecewise-constant (or piecewise-affine) curves whose
pieces repeat with the mode loop; the raw policy outputs in ``[−5, 5]`` are plotted, before
the environment's clipping and scaling.
"""

from __future__ import annotations

from collections.abc import Sequence

from matplotlib.figure import Figure

from nsrl.viz.data import RolloutData
from nsrl.viz.figures import draw_by_mode, finish_time_figure, new_figure


def plot_actions(rollout: RolloutData, action_names: Sequence[str], title: str | None = None) -> Figure:
    """One subplot per action component against time."""
    count = len(action_names)
    fig = new_figure(7.0, 1.2 + 1.6 * count)
    axes = fig.subplots(count, 1, sharex=True, squeeze=False)[:, 0]
    times = rollout.times
    for j, (ax, name) in enumerate(zip(axes, action_names)):
        draw_by_mode(ax, times, rollout.actions[:, j], rollout.modes, per_step=True)
        ax.set_ylabel(name)
    return finish_time_figure(fig, axes, rollout.mode_names, title)
