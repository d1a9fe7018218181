"""What every plot shares: mode colours, mode-coloured curves, figure creation, saving.

Figures are built as :class:`matplotlib.figure.Figure` objects on an explicit Agg canvas,
never through ``pyplot``, so plotting needs no display and touches no global state.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_hex
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from nsrl.errors import UserInputError
from nsrl.viz.data import mode_runs


class PlotWriteError(UserInputError):
    """A plot could not be written (missing directory, unknown image format, ...)."""


def mode_color(mode: int) -> str:
    """The colour of mode ``mode`` in every plot (matplotlib's tab10 cycle)."""
    return to_hex(f"C{mode % 10}")


def draw_by_mode(ax: Axes, times: np.ndarray, values: np.ndarray, modes: np.ndarray,
                 per_step: bool) -> None:
    """Plot ``values`` against ``times``, one coloured piece per run of equal modes.

    ``per_step`` values (actions) hold during a step and are drawn as steps; otherwise
    ``values`` has one more entry than ``modes`` (states) and is drawn as a polyline. A
    light grey copy of the whole curve underneath joins the pieces at mode switches.
    """
    if len(modes) == 0:
        return
    style = {"drawstyle": "steps-post"} if per_step else {}
    full = np.append(values, values[-1]) if per_step else values
    ax.plot(times[: len(full)], full, color="0.8", linewidth=0.8, zorder=1, **style)
    for mode, first, stop in mode_runs(modes):
        piece = np.append(values[first:stop], values[stop - 1]) if per_step else values[first:stop + 1]
        ax.plot(times[first:stop + 1], piece, color=mode_color(mode), zorder=2, **style)


def mode_legend_handles(mode_names: Sequence[str]) -> list[Patch]:
    """Legend entries, one per mode, in mode order."""
    return [Patch(color=mode_color(i), label=name) for i, name in enumerate(mode_names)]


def finish_time_figure(fig: Figure, axes: Sequence[Axes], mode_names: Sequence[str], title: str | None) -> Figure:
    """Grid every subplot of a stack against time, label the bottom one's time axis, add the
    mode legend below the stack and ``title`` above it; returns ``fig``."""
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    fig.legend(handles=mode_legend_handles(mode_names), loc="outside lower center", fontsize=8,
               ncols=min(len(mode_names), 8))
    if title is not None:
        fig.suptitle(title, fontsize=10)
    return fig


def new_figure(width: float, height: float) -> Figure:
    """A figure drawn by the Agg renderer (no display needed)."""
    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 120) -> Path:
    """Write ``fig`` to ``path`` (format from the extension); raises :class:`PlotWriteError`."""
    path = Path(path)
    try:
        fig.savefig(path, dpi=dpi)
    except (OSError, ValueError) as exc:
        raise PlotWriteError(f"cannot write plot {str(path)!r}: {exc}") from None
    return path
