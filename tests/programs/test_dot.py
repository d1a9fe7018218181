"""Graphviz DOT export of state machines, and PNG rendering when ``dot`` is installed."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from nsrl.programs import dot
from nsrl.programs.statemachine import And, Linear, Mode, StateMachine, Threshold, Transition

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "policies"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
needs_dot = pytest.mark.skipif(shutil.which("dot") is None,
                               reason="Graphviz 'dot' is not installed (apt-get install graphviz)")


@pytest.fixture(scope="module")
def car_policy() -> StateMachine:
    return StateMachine.load(EXAMPLES / "car_authors.json")


def _edges(text: str) -> list[tuple[str, str, str]]:
    return re.findall(r'^\s*"([^"]+)" -> "([^"]+)" \[label="([^"]*)"\];$', text, flags=re.M)


def test_car_policy_dot_has_every_mode_and_transition(car_policy):
    text = dot.to_dot(car_policy)
    assert text.startswith('digraph "policy" {') and text.rstrip().endswith("}")
    assert '"mode:m0" [label="m0\\nv = 2.40\\nw = 4.48", shape=box' in text
    assert '"start" [label="", xlabel="start", shape=point' in text
    assert '"end" [label="end", shape=doublecircle' in text
    edges = _edges(text)
    assert len(edges) == len(car_policy.transitions) == 12
    # Three edges leave m0; they carry their tie-break rank (targets by index, end last).
    assert [e for e in edges if e[0] == "mode:m0"] == [
        ("mode:m0", "mode:m1", "1: x ≤ -1.13"),
        ("mode:m0", "mode:m2", "2: d1 ≤ 0.31"),
        ("mode:m0", "end", "3: y ≤ 3.47"),
    ]


def test_single_edges_are_unranked_and_quotes_are_escaped():
    machine = StateMachine(
        (Mode('say "hi"', (1.0,)), Mode("b", (0.0,), ((2.0, 0.0),))),
        (Transition("start", 'say "hi"', Threshold(0, ">=", 0.0)),
         Transition('say "hi"', "b", And((Threshold(1, "<=", 1.0), Linear((1.0, -1.0), 0.5))))),
        ("p", "q"), ("u",),
    )
    text = dot.to_dot(machine)
    assert '"mode:say \\"hi\\"" [label="say \\"hi\\"\\nu = 1.00"' in text
    assert '"mode:b" [label="b\\nu = 2.00·p + 0.00"' in text  # affine mode, one line per action
    assert '[label="p ≥ 0.00"]' in text
    assert '[label="(q ≤ 1.00 ∧ 1.00·p + -1.00·q + 0.50 ≥ 0)"]' in text
    assert '"end"' not in text  # no end edges, no end node


@needs_dot
def test_dot_text_is_accepted_by_graphviz(car_policy):
    result = subprocess.run(["dot", "-Tcanon"], input=dot.to_dot(car_policy).encode(),
                            capture_output=True, check=False)
    assert result.returncode == 0, result.stderr.decode()


@needs_dot
def test_render_png(car_policy, tmp_path):
    path = dot.render_png(car_policy, tmp_path / "car.png")
    assert path.read_bytes()[:8] == PNG_MAGIC


@needs_dot
def test_render_to_a_missing_directory_is_a_one_line_error(car_policy, tmp_path):
    with pytest.raises(dot.RenderError, match="dot could not write") as info:
        dot.render_png(car_policy, tmp_path / "no" / "such" / "dir" / "car.png")
    assert "\n" not in str(info.value)


def test_render_without_graphviz_explains(car_policy, tmp_path, monkeypatch):
    monkeypatch.setattr(dot, "dot_executable", lambda: None)
    with pytest.raises(dot.GraphvizMissingError, match="Graphviz 'dot' program is not installed"):
        dot.render_png(car_policy, tmp_path / "car.png")
    assert not (tmp_path / "car.png").exists()
