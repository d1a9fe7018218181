"""Grouped bar charts of success per benchmark and method (thesis Figures 6-3 and 6-4)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from nsrl.viz.figures import new_figure

#: Display names of the methods (others are shown as they are registered).
METHOD_LABELS = {"adaptive": "adaptive teaching (ours)", "ppo": "PPO (MLP)", "ppo-lstm": "PPO (LSTM)",
                 "direct-opt": "direct-opt"}


def success_by_cell(outcomes: Sequence[Any], split: str) -> dict[tuple[str, str], list[float]]:
    """``(env, method) → [success of each seed]`` on ``split`` (``"train"`` or ``"test"``)."""
    cells: dict[tuple[str, str], list[float]] = {}
    for o in outcomes:
        cells.setdefault((o.env, o.method), []).append(float(getattr(o, f"{split}_success")))
    return cells


def plot_success_bars(outcomes: Sequence[Any], split: str, envs: Sequence[str], methods: Sequence[str],
                      title: str | None = None) -> Figure:
    """One group of bars per benchmark, one bar per method: the mean success over seeds on
    ``split``, with the range over seeds as an error bar when there are several. A method
    with no run on a benchmark is marked "n/r" (not run) so that it is not read as 0.
    """
    cells = success_by_cell(outcomes, split)
    fig = new_figure(max(6.0, 1.1 * len(envs) + 2.5), 3.6)
    ax = fig.add_subplot()
    width = 0.8 / max(1, len(methods))
    x = np.arange(len(envs))
    for k, method in enumerate(methods):
        offset = (k - (len(methods) - 1) / 2) * width
        for i, env in enumerate(envs):
            values = cells.get((env, method))
            if not values:
                ax.text(x[i] + offset, 0.02, "n/r", ha="center", va="bottom", fontsize=6, rotation=90, color="0.4")
                continue
            mean = float(np.mean(values))
            err = None
            if len(values) > 1:
                err = [[mean - min(values)], [max(values) - mean]]
            ax.bar(x[i] + offset, mean, width, yerr=err, color=f"C{k}", capsize=2)
            if mean < 0.005:  # an empty bar: show the 0 explicitly
                ax.text(x[i] + offset, 0.01, "0", ha="center", va="bottom", fontsize=6, color=f"C{k}")
    ax.legend([Patch(color=f"C{k}") for k in range(len(methods))], [METHOD_LABELS.get(m, m) for m in methods],
              fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    ax.set_xticks(x, [e.replace("_", " ") for e in envs], fontsize=8)
    ax.set_ylim(0.0, 1.05)
    ax.set_ylabel(f"{split} success (fraction of rollouts)")
    ax.grid(axis="y", alpha=0.3)
    if title:
        ax.set_title(title, fontsize=9)
    return fig


__all__ = ["plot_success_bars", "success_by_cell", "METHOD_LABELS"]
