"""The teacher/student picture of thesis Figure 5-4.

One row per teacher (loop-free policy): its segments as boxes whose length is the segment's
duration; each box is split vertically by the mode probabilities p(μ = m) that EM gave it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from nsrl.learn.segments import SegmentData
from nsrl.viz.figures import mode_color, mode_legend_handles, new_figure


def plot_teaching(data: SegmentData, responsibilities: np.ndarray, dt: float, mode_names: Sequence[str],
                  title: str | None = None) -> Figure:
    """Each teacher's segments, coloured by the mode EM assigned them (Fig. 5-4 b/e)."""
    teachers = int(data.teacher.max()) + 1 if data.num_segments else 0
    fig = new_figure(9, 0.5 + 0.45 * max(teachers, 1))
    ax = fig.add_subplot(1, 1, 1)
    start = np.zeros(teachers)
    for n in np.argsort(data.teacher * 10_000 + data.position, kind="stable"):
        k = int(data.teacher[n])
        width = float(data.steps[n]) * dt
        bottom = k - 0.4
        for m, p in enumerate(responsibilities[n]):
            if p > 1e-3:
                ax.add_patch(Rectangle((start[k], bottom), width, 0.8 * p, facecolor=mode_color(m),
                                       edgecolor="none"))
                bottom += 0.8 * p
        ax.add_patch(Rectangle((start[k], k - 0.4), width, 0.8, fill=False, edgecolor="black", linewidth=0.6))
        start[k] += width
    ax.set_xlim(0, max(float(start.max(initial=0.0)), dt) * 1.02)
    ax.set_ylim(-0.6, teachers - 0.4)
    ax.set_yticks(range(teachers))
    ax.set_yticklabels([f"x{k} (L={c:.3f})" for k, c in enumerate(data.teacher_cost)])
    ax.invert_yaxis()
    ax.set_xlabel("time (s)")
    ax.set_title(title or "teacher segments coloured by p(mode)")
    ax.legend(handles=mode_legend_handles(mode_names), loc="upper right", fontsize=8)
    return fig
