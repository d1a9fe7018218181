"""Generic rollout plot for any environment: every state component and action against time."""

from __future__ import annotations

from collections.abc import Sequence

from matplotlib.figure import Figure

from nsrl.viz.data import RolloutData
from nsrl.viz.figures import draw_by_mode, finish_time_figure, new_figure


def plot_timeseries(rollout: RolloutData, state_names: Sequence[str], action_names: Sequence[str],
                    title: str | None = None) -> Figure:
    """State components, then actions, one subplot each, coloured by the active mode."""
    rows = len(state_names) + len(action_names)
    fig = new_figure(7.0, 1.0 + 1.3 * rows)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    times = rollout.times
    for k, name in enumerate(state_names):
        draw_by_mode(axes[k], times, rollout.states[:, k], rollout.modes, per_step=False)
        axes[k].set_ylabel(name)
    for j, name in enumerate(action_names):
        ax = axes[len(state_names) + j]
        draw_by_mode(ax, times, rollout.actions[:, j], rollout.modes, per_step=True)
        ax.set_ylabel(f"action {name}")
    return finish_time_figure(fig, axes, rollout.mode_names, title)
