"""Attention maps (thesis Figs. 7-5/7-6) and the line plots of the §7.7.4 studies (Figs. 7-7 to 7-9).

* :func:`plot_attention_maps`: one panel per method; the receiver is a star, every other
  agent a dot coloured by the weight the receiver puts on its message (soft attention,
  ``tf-full``) — or, for methods that select senders (hard attention, ``dist``, programs),
  the selected senders coloured by their weight and ringed, the others grey;
* :func:`plot_attention_matrices`: the receiver × sender weight matrix of every round and
  method (Fig. 7-5's view; one column per round for multi-round tasks, Fig. 7-6);
* :func:`plot_study_lines`: metrics against the varied quantity, one line per method with
  ± std error bars.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nsrl.models.masks import EDGE_THRESHOLD
from nsrl.viz.figures import new_figure, save_figure

#: readable names of the study metrics
METRIC_LABELS = {"loss": "loss", "loss_per_agent": "loss per agent", "max_in_degree": "max in-degree",
                 "max_out_degree": "max out-degree"}


@dataclass
class AttentionPanel:
    """One method's attention at one step: ``attention[r, i, j]`` is i's weight on j in round r."""

    label: str
    positions: np.ndarray  # (N, 2)
    attention: np.ndarray  # (R, N, N)
    agent_mask: np.ndarray  # (N,) bool
    group: np.ndarray  # (N,) int
    goals: np.ndarray  # (N, 2)
    soft: bool = False


def plot_attention_maps(panels: Sequence[AttentionPanel], receiver: int, path: str | Path,
                        round_index: int = 0, title: str = "") -> Path:
    """Agents in space coloured by the weight ``receiver`` puts on them, one panel per method."""
    import matplotlib

    fig = new_figure(3.6 * len(panels) + 0.8, 3.8)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    cmap = matplotlib.colormaps["viridis"]
    norm = matplotlib.colors.Normalize(0.0, 1.0)
    for ax, panel in zip(axes, panels):
        real = panel.agent_mask.astype(bool)
        weights = panel.attention[round_index, receiver]
        chosen = real & (weights > EDGE_THRESHOLD)
        others = real.copy()
        others[receiver] = False
        xy = panel.positions
        ax.scatter(panel.goals[receiver, 0], panel.goals[receiver, 1], marker="x", s=40, color="C3",
                   label="receiver's goal")
        if panel.soft:
            shown = others
            ax.scatter(xy[shown, 0], xy[shown, 1], c=weights[shown], cmap=cmap, norm=norm, s=22)
        else:
            grey = others & ~chosen
            ax.scatter(xy[grey, 0], xy[grey, 1], color="0.8", s=14, label="not selected")
            ax.scatter(xy[chosen, 0], xy[chosen, 1], c=weights[chosen], cmap=cmap, norm=norm, s=40,
                       edgecolors="k", linewidths=1.0, label="selected")
            for j in np.flatnonzero(chosen):
                ax.plot([xy[receiver, 0], xy[j, 0]], [xy[receiver, 1], xy[j, 1]], color="k", lw=0.6)
        ax.scatter(xy[receiver, 0], xy[receiver, 1], marker="*", s=160, color="C3", edgecolors="k",
                   label=f"receiver {receiver}")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(f"{panel.label}: {int(chosen.sum())} senders", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, loc="best")
    mappable = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(mappable, ax=list(axes), fraction=0.03, label="attention weight")
    if title:
        fig.suptitle(title, fontsize=9)
    return save_figure(fig, path)


def plot_attention_matrices(panels: Sequence[AttentionPanel], path: str | Path, title: str = "") -> Path:
    """Receiver (y) × sender (x) attention weights of the real agents, per method and round."""
    rounds = max(p.attention.shape[0] for p in panels)
    if rounds == 1:  # one row of methods
        fig = new_figure(3.2 * len(panels) + 0.8, 3.2)
        axes = fig.subplots(1, len(panels), squeeze=False).T
    else:  # one row per method, one column per round (Fig. 7-6)
        fig = new_figure(3.2 * rounds + 0.8, 3.0 * len(panels))
        axes = fig.subplots(len(panels), rounds, squeeze=False)
    image = None
    for row, panel in zip(axes, panels):
        real = np.flatnonzero(panel.agent_mask)
        for r, ax in enumerate(row):
            if r >= panel.attention.shape[0]:
                ax.set_axis_off()
                continue
            weights = panel.attention[r][np.ix_(real, real)]
            image = ax.imshow(weights, vmin=0.0, vmax=1.0, cmap="viridis", interpolation="nearest")
            ax.set_title(panel.label + (f", round {r + 1}" if rounds > 1 else ""), fontsize=8)
            ax.set_xlabel("sender", fontsize=7)
            ax.set_ylabel("receiver", fontsize=7)
            ax.tick_params(labelsize=6)
    if image is not None:
        fig.colorbar(image, ax=axes.ravel().tolist(), fraction=0.03, label="attention weight")
    if title:
        fig.suptitle(title, fontsize=9)
    return save_figure(fig, path)


def plot_study_lines(lines: Mapping[str, Mapping[str, Sequence[tuple[float, Any]]]], xlabel: str,
                     path: str | Path, title: str = "") -> Path:
    """One panel per metric; ``lines[metric][method]`` is a list of ``(x, summary)`` with mean/std."""
    metrics = list(lines)
    fig = new_figure(3.4 * len(metrics), 3.2)
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    for ax, metric in zip(axes, metrics):
        for k, (method, points) in enumerate(lines[metric].items()):
            points = sorted(points, key=lambda item: item[0])
            x = [v for v, _ in points]
            ax.errorbar(x, [s.mean for _, s in points], yerr=[s.std for _, s in points], marker="o", ms=3,
                        capsize=2, lw=1.2, color=f"C{k % 10}", label=method)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_ylabel(METRIC_LABELS.get(metric, metric), fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    return save_figure(fig, path)
