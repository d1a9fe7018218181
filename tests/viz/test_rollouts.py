"""Episode figures for ``nsrl train`` and ``nsrl bench control``: scalar parameters in the
title, array parameters (a quad's tunnel) handed to the scene."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import jax
import pytest

from nsrl.cli.train_cmd import write_plots
from nsrl.envs import make
from nsrl.programs.statemachine import StateMachine
from nsrl.viz.rollouts import episode_figures

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "policies"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("name", ["quad", "quad_po", "mountain_car", "car"])
def test_train_writes_the_rollout_plots_of_every_kind_of_parameter(name, tmp_path):
    """The quads' episodes carry their tunnel as array parameters (the plots used to fail on
    them after learning had finished); the mountain car's and the car's are scalars."""
    env = make(name)
    machine = StateMachine.load(EXAMPLES / f"{name}_authors.json")
    result = SimpleNamespace(last_segments=None, last_responsibilities=None)
    written = write_plots(env, machine, result, tmp_path)
    labels = ["d13", "d12", "d11.2"] if name == "car" else ["train", "test"]  # the car's fixed gaps
    assert [p.name for p in written] == [f"{kind}_{label}.png" for label in labels for kind in ("rollout", "actions")]
    assert all(p.read_bytes().startswith(PNG_MAGIC) for p in written)


def _titles(fig) -> list[str]:
    """Every title of a figure: its own and its axes'."""
    own = [fig._suptitle.get_text()] if fig._suptitle is not None else []
    return own + [t.get_text() for t in fig.texts] + [ax.get_title() for ax in fig.axes if ax.get_title()]


def test_the_title_lists_the_scalar_parameters_and_the_verdict():
    env = make("mountain_car")
    machine = StateMachine.load(EXAMPLES / "mountain_car_authors.json")
    scene, actions = episode_figures(env, machine, "test", {"power": 3.5e-4}, jax.random.PRNGKey(0), "mc")
    assert any(t.startswith("mc: power = 0.00035 (") and t.endswith(")") for t in _titles(scene))
    assert _titles(scene)[0] in _titles(actions)
    quad = make("quad")
    scene, _ = episode_figures(quad, StateMachine.load(EXAMPLES / "quad_authors.json"), "train", {},
                               jax.random.PRNGKey(0), "quad")
    (title,) = [t for t in _titles(scene) if t.startswith("quad: ")]
    assert title.startswith("quad: clearance = 0, infinite = 0, segments = 40 (")  # no tunnel arrays
