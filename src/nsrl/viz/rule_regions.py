"""Rule-region plots of an attention program (thesis Figure 1-5).

For one receiver at one step, every rule of the program gets a panel drawn in the
receiver's frame (the receiver at the origin, red circle; its goal(s), red crosses): the
relative positions ``o`` whose features ``φ(x_i, o)`` pass the rule's filter are shaded —
orange for a ``random`` rule, which picks uniformly inside that region, and for an
``argmax`` rule a blue gradient of the map's score (darker = higher, the rule picks the
darkest agent). The other agents are grey dots and the agent the rule actually picked at
that step is ringed in green (the pick comes from the reference interpreter
:mod:`nsrl.programs.attention_interpreter`, with the step's seed).

Only the sender's relative position varies across a panel; the receiver's own
observation is that of the step, so a panel is a slice of the rule through the features.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure

from nsrl.programs.attention import AttentionProgram, LinearForm, Rule, round_seed
from nsrl.programs.attention_interpreter import apply_rule
from nsrl.viz.figures import new_figure


def _linear(form: LinearForm, phi: np.ndarray) -> np.ndarray:
    """``⟨θ, φ⟩ + θ₀`` for every row of ``phi (..., d)``."""
    return phi @ np.asarray(form.weights, dtype=float) + form.bias


def filter_region(rule: Rule, phi: np.ndarray) -> np.ndarray:
    """Where ``rule``'s filter holds, for every feature vector of ``phi (..., d)`` (cf. ``Filter.holds``)."""
    first = _linear(rule.filter.conditions[0], phi) >= 0
    if rule.filter.op == "single":
        return first
    second = _linear(rule.filter.conditions[1], phi) >= 0
    return first & second if rule.filter.op == "and" else first | second


def grid_features(program: AttentionProgram, node: Sequence[float], extent: float,
                  resolution: int) -> tuple[np.ndarray, np.ndarray]:
    """The grid of relative positions ``(res, res, 2)`` and their features ``(res, res, d)``."""
    axis = np.linspace(-extent, extent, resolution)
    points = np.stack(np.meshgrid(axis, axis), axis=-1)  # [row = y, column = x]
    node = [float(v) for v in node]
    phi = np.array([[program.features.python(node, p) for p in row] for row in points])
    return points, phi


def rule_region_figure(program: AttentionProgram, node: Sequence[float], edge_row: np.ndarray,
                       candidates: Sequence[bool], receiver: int, seed: int, title: str = "",
                       resolution: int = 121, extent: float | None = None) -> Figure:
    """One panel per rule (a row per round with rules); see the module docstring.

    ``node`` is the receiver's own observation, ``edge_row[j]`` its relative observation
    ``o_ij`` of slot ``j``, ``candidates[j]`` whether ``j`` is in its list ``ℓ``;
    ``receiver`` and ``seed`` (the step's ``uint32`` seed) decide the picks of ``random``
    rules exactly as the executors do.
    """
    fmap = program.features
    edge_row = np.asarray(edge_row, dtype=float)
    candidates = np.asarray(candidates, dtype=bool)
    others = edge_row[candidates]
    goals = np.array([[node[2 * k], node[2 * k + 1]] for k, name in enumerate(fmap.node_vectors)
                      if name.startswith("g")], dtype=float).reshape(-1, 2)
    if extent is None:
        reach = [1.0, *np.linalg.norm(others, axis=1), *np.linalg.norm(goals, axis=1)]
        extent = 1.15 * float(max(reach))
    _, phi = grid_features(program, node, extent, resolution)
    phi_row = [fmap.python(node, o) for o in edge_row]
    rounds = [(r, rules) for r, rules in enumerate(program.rounds) if rules is not None]
    cols = max([len(rules) for _, rules in rounds] + [1])
    fig = new_figure(3.0 * cols, 3.0 * max(len(rounds), 1) + 0.4)
    axes = fig.subplots(max(len(rounds), 1), cols, squeeze=False)
    box = (-extent, extent, -extent, extent)
    orange = ListedColormap(["#ffffff00", "#f5a142"])
    for ax in axes.ravel():
        ax.set_visible(False)
    for row, (r, rules) in enumerate(rounds):
        for k, rule in enumerate(rules):
            ax = axes[row, k]
            ax.set_visible(True)
            region = filter_region(rule, phi)
            if rule.kind == "random":
                ax.imshow(region.astype(float), extent=box, origin="lower", cmap=orange, vmin=0, vmax=1,
                          alpha=0.8, interpolation="nearest")
            else:
                assert rule.score is not None
                score = np.ma.masked_where(~region, _linear(rule.score, phi))
                image = ax.imshow(score, extent=box, origin="lower", cmap="Blues", alpha=0.9,
                                  interpolation="nearest")
                if region.any():
                    bar = fig.colorbar(image, ax=ax, shrink=0.7)
                    bar.set_label("map score", fontsize=7)
                    bar.ax.tick_params(labelsize=7)
            ax.scatter(others[:, 0], others[:, 1], s=9, color="0.35", zorder=3)
            ax.scatter([0.0], [0.0], s=40, color="red", zorder=4)
            if len(goals):
                ax.scatter(goals[:, 0], goals[:, 1], s=40, marker="x", color="red", zorder=4)
            pick = apply_rule(rule, k, receiver, phi_row, candidates.tolist(), round_seed(seed, r))
            if pick is not None:
                ax.scatter([edge_row[pick, 0]], [edge_row[pick, 1]], s=90, facecolors="none",
                           edgecolors="limegreen", linewidths=2, zorder=5)
            head = f"round {r + 1}, " if len(program.rounds) > 1 else ""
            kind = "random" if rule.kind == "random" else "argmax"
            share = float(region.mean())
            ax.set_title(f"{head}R{k + 1} ({kind}): filter passes {share:.0%} of the view", fontsize=8)
            ax.set_xlabel("sender x − receiver x", fontsize=7)
            ax.set_ylabel("sender y − receiver y", fontsize=7)
            ax.set_xlim(-extent, extent)
            ax.set_ylim(-extent, extent)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=7)
    if not rounds:
        axes[0, 0].set_visible(True)
        axes[0, 0].text(0.5, 0.5, "soft attention in every round", ha="center", va="center")
        axes[0, 0].set_axis_off()
    fig.suptitle(f"{title}: receiver (red) at the origin, its goal(s) ×, picks ringed green" if title
                 else "receiver (red) at the origin, its goal(s) ×, picks ringed green", fontsize=9)
    return fig
