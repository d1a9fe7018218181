"""``nsrl show`` and ``nsrl rollout`` on the authors' car policy (smoke tests with PNGs)."""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from nsrl.cli import main
from nsrl.cli.rollout_cmd import params_text
from nsrl.viz import scene

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "policies"
CAR_POLICY = str(EXAMPLES / "car_authors.json")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path: Path) -> bool:
    return path.is_file() and path.read_bytes()[:8] == PNG_MAGIC


def test_show_prints_the_text_form(capsys):
    assert main(["show", CAR_POLICY]) == 0
    out = capsys.readouterr().out
    assert out.startswith("state machine for car: 3 modes")
    assert "  m0 → m2  if  d1 ≤ 0.31" in out


def test_show_dot(capsys):
    assert main(["show", CAR_POLICY, "--dot"]) == 0
    out = capsys.readouterr().out
    assert out.startswith('digraph "policy" {') and out.count(" -> ") == 12


@pytest.mark.skipif(shutil.which("dot") is None, reason="Graphviz 'dot' is not installed")
def test_show_png(capsys, tmp_path):
    target = tmp_path / "car_sm.png"
    assert main(["show", CAR_POLICY, "--png", str(target)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {target}"
    assert _is_png(target)


def test_rollout_prints_the_outcome_and_writes_both_plots(capsys, tmp_path):
    scene_png, actions_png = tmp_path / "scene.png", tmp_path / "actions.png"
    status = main(["rollout", CAR_POLICY, "--env", "car", "--param", "d=11.2", "--seed", "0",
                   "--plot", str(scene_png), "--actions-plot", str(actions_png)])
    assert status == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "car (d = 11.200): success"
    assert lines[1].startswith("  summed safety error 0.0000, final goal error ")
    assert "ended: goal reached" in lines[2]
    assert lines[3].startswith("  modes: m0 ") and lines[3].endswith("m1 2.06s")
    assert "more …" in lines[3]  # the ~20 runs of the back-and-forth loop are abbreviated
    assert lines[4:] == [f"wrote {scene_png}", f"wrote {actions_png}"]
    assert _is_png(scene_png) and _is_png(actions_png)


def test_rollout_step_limit(capsys):
    assert main(["rollout", CAR_POLICY, "--param", "d=11.2", "--max-steps", "20"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("car (d = 11.200): safe for the 0.4 s shown")  # cut off, not failed
    assert "time 0.40 s (20 steps)" in out and "ended: step limit reached" in out


def test_rollout_plot_falls_back_to_states_and_actions(capsys, tmp_path, monkeypatch):
    calls = []
    original = scene.plot_timeseries

    def spy(*args, **kwargs):
        calls.append(args[1:3])
        return original(*args, **kwargs)

    monkeypatch.delitem(scene.SCENES, "car")  # as if the car had no scene of its own
    monkeypatch.setattr(scene, "plot_timeseries", spy)
    target = tmp_path / "generic.png"
    assert main(["rollout", CAR_POLICY, "--param", "d=11.5", "--plot", str(target)]) == 0
    assert calls == [(("x", "y", "theta"), ("v", "w"))]
    assert _is_png(target)


def test_array_valued_params_are_summarised():
    assert params_text({"d": np.float32(11.2), "floor": np.zeros(160)}) == "d = 11.200, floor = [160 values]"


def test_a_reader_that_stops_early_ends_the_command_quietly(monkeypatch, capsys):
    """``nsrl show … | head -1``: the closed pipe gives exit status 141 and no traceback."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before anything is written
    pipe = os.fdopen(write_end, "w")
    monkeypatch.setattr(sys, "stdout", pipe)
    assert main(["show", CAR_POLICY]) == 141
    pipe.close()  # flushes into /dev/null now, without a second error
    assert capsys.readouterr().err == ""
