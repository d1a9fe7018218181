"""Attention-map and study line plots from hand-made arrays."""

import numpy as np
import pytest

from nsrl.learn.comm_eval import MetricSummary
from nsrl.viz.attention_maps import AttentionPanel, plot_attention_maps, plot_attention_matrices, plot_study_lines


def _panel(rounds: int, soft: bool) -> AttentionPanel:
    rng = np.random.default_rng(0)
    n = 6
    attention = np.zeros((rounds, n, n))
    for r in range(rounds):
        for i in range(5):  # slot 5 is padding
            senders = [j for j in range(5) if j != i][: (4 if soft else 2)]
            attention[r, i, senders] = rng.dirichlet(np.ones(len(senders)))
    mask = np.array([True] * 5 + [False])
    return AttentionPanel("soft" if soft else "hard", rng.normal(size=(n, 2)), attention, mask,
                          np.array([0, 0, 1, 1, 2, 2]), rng.normal(size=(n, 2)), soft=soft)


@pytest.mark.parametrize("rounds", [1, 2])
def test_attention_plots_are_written(tmp_path, rounds):
    panels = [_panel(rounds, True), _panel(rounds, False)]
    spatial = plot_attention_maps(panels, receiver=1, path=tmp_path / "map.png", title="t")
    matrix = plot_attention_matrices(panels, tmp_path / "matrix.png")
    assert spatial.stat().st_size > 1000 and matrix.stat().st_size > 1000


def test_study_lines_are_written(tmp_path):
    lines = {"loss": {"a": [(4.0, MetricSummary(2.0, 0.5)), (2.0, MetricSummary(1.0, 0.1))]},
             "max_in_degree": {"a": [(2.0, MetricSummary(2.0, 0.0)), (4.0, MetricSummary(2.0, 0.0))]}}
    path = plot_study_lines(lines, "agents per group", tmp_path / "lines.png")
    assert path.stat().st_size > 1000
