"""Rollout plots: the car scene, actions against time, the generic fallback, saving."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from matplotlib.colors import to_hex
from matplotlib.patches import Polygon, Rectangle

from nsrl.envs import make
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import StateMachine
from nsrl.rollout import record_rollout
from nsrl.viz import scene
from nsrl.viz.actions import plot_actions
from nsrl.viz.car import plot_car_scene
from nsrl.viz.data import RolloutData, mode_runs
from nsrl.viz.figures import PlotWriteError, mode_color, save_figure
from nsrl.viz.timeseries import plot_timeseries

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "policies"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
D = 11.2


@pytest.fixture(scope="module")
def car_rollout() -> RolloutData:
    car = make("car")
    machine = StateMachine.load(EXAMPLES / "car_authors.json")
    params = {"d": jnp.asarray(D)}
    init = car.init(jax.random.PRNGKey(0), params)
    trajectory = record_rollout(car, compile_machine(machine), params, init, car.caps, 600)
    return RolloutData.from_trajectory(trajectory, machine, car.dt)


def test_rollout_data_is_trimmed_to_the_steps_taken(car_rollout):
    steps = car_rollout.steps
    assert 100 < steps < 600  # the goal is reached well before the recording ends
    assert car_rollout.states.shape == (steps + 1, 3)
    assert car_rollout.actions.shape == (steps, 2) and np.isfinite(car_rollout.actions).all()
    assert set(np.unique(car_rollout.modes)) == {0, 1, 2}
    assert car_rollout.times[-1] == pytest.approx(steps * 0.02)


def test_mode_runs():
    assert mode_runs(np.array([0, 0, 2, 2, 2, 0])) == [(0, 0, 2), (2, 2, 5), (0, 5, 6)]
    assert mode_runs(np.array([], int)) == []


def test_car_scene(car_rollout, tmp_path):
    fig = plot_car_scene(car_rollout, {"d": D}, every=25)
    (ax,) = fig.axes
    parked = [p for p in ax.patches if isinstance(p, Rectangle) and p.get_facecolor()[:3] == (0, 0, 0)]
    boxes = sorted((p.get_x(), p.get_y(), p.get_width(), p.get_height()) for p in parked)
    np.testing.assert_allclose(boxes, [(0.1, -2.5, 1.8, 5.0), (0.1, D - 2.5, 1.8, 5.0)])
    footprints = [p for p in ax.patches if isinstance(p, Polygon)]
    switch_steps = {first for _, first, _ in mode_runs(car_rollout.modes)}
    assert len(footprints) == len(set(range(0, car_rollout.steps + 1, 25)) | switch_steps | {car_rollout.steps})
    # the last footprint is the final pose, in the colour of the last mode (m1)
    np.testing.assert_allclose(footprints[-1].get_xy()[:4].mean(axis=0), car_rollout.states[-1, :2], atol=1e-5)
    assert to_hex(footprints[-1].get_edgecolor()) == mode_color(1)
    assert [t.get_text() for t in ax.get_legend().get_texts()][:3] == ["m0", "m1", "m2"]
    assert [line.get_xdata()[0] for line in ax.lines[:2]] == [-5.0, 2.5]  # road limits
    path = save_figure(fig, tmp_path / "scene.png")
    assert path.read_bytes()[:8] == PNG_MAGIC


def test_car_scene_rejects_a_zero_stride(car_rollout):
    with pytest.raises(ValueError, match="every"):
        plot_car_scene(car_rollout, {"d": D}, every=0)


def test_actions_plot(car_rollout, tmp_path):
    fig = plot_actions(car_rollout, ("v", "w"), title="car")
    assert [ax.get_ylabel() for ax in fig.axes] == ["v", "w"]
    v_axis = fig.axes[0]
    coloured = [line for line in v_axis.lines if line.get_color() != "0.8"]
    assert len(coloured) == len(mode_runs(car_rollout.modes))
    first_mode = int(car_rollout.modes[0])
    assert coloured[0].get_color() == mode_color(first_mode)
    np.testing.assert_allclose(coloured[0].get_ydata()[0], car_rollout.actions[0, 0])
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["m0", "m1", "m2"]
    assert save_figure(fig, tmp_path / "actions.png").read_bytes()[:8] == PNG_MAGIC


def test_timeseries_plot_for_any_dimensions(tmp_path):
    steps = 30
    modes = np.array([0] * 10 + [1] * 15 + [0] * 5)
    rollout = RolloutData(states=np.cumsum(np.ones((steps + 1, 4)), axis=0), modes=modes,
                          actions=np.where(modes[:, None] == 0, 1.0, -1.0), dt=0.1, mode_names=("up", "down"))
    fig = plot_timeseries(rollout, ("a", "b", "c", "d"), ("u",), title="toy")
    assert [ax.get_ylabel() for ax in fig.axes] == ["a", "b", "c", "d", "action u"]
    assert save_figure(fig, tmp_path / "toy.png").read_bytes()[:8] == PNG_MAGIC


def test_scene_dispatch(car_rollout, monkeypatch):
    car = make("car")
    assert len(scene.plot_scene(car, car_rollout, {"d": D}).axes) == 1
    monkeypatch.delitem(scene.SCENES, "car")
    assert len(scene.plot_scene(car, car_rollout, {"d": D}).axes) == 3 + 2


@pytest.mark.parametrize("name", ["missing/dir/plot.png", "plot.notaformat"])
def test_save_errors_are_user_errors(car_rollout, tmp_path, name):
    fig = plot_actions(car_rollout, ("v", "w"))
    with pytest.raises(PlotWriteError, match="cannot write plot") as info:
        save_figure(fig, tmp_path / name)
    assert "\n" not in str(info.value)
