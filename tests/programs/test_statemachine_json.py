"""The policy file format: exact JSON round trips, and load errors that name the field."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

from nsrl.programs.statemachine import (
    FORMAT, And, Linear, Mode, Or, PolicyFormatError, StateMachine, Threshold, Transition,
)

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "policies"
FEATURES = ("a", "b", "c")
ACTIONS = ("u", "v")


def _machine() -> StateMachine:
    """Every guard kind and both mode kinds, including n-ary and nested Boolean nodes."""
    modes = (
        Mode("push", (1.5, -0.25)),
        Mode("track", (0.1, 0.2), ((1.0, 0.0, -0.5), (0.0, 2.0, 0.125))),
        Mode("hold", (0.0, 0.0)),
    )
    transitions = (
        Transition("start", "push", Threshold(0, "<=", 0.3)),
        Transition("start", "track", Linear((0.5, -1.0, 0.0), 0.75)),
        Transition("push", "track", And((Threshold(1, ">=", -1.0), Threshold(2, "<=", 2.5),
                                         Linear((0.0, 0.0, 3.0), -1.0)))),
        Transition("track", "hold", Or((Threshold(0, ">=", 1e-4),
                                        And((Threshold(1, "<=", 0.0), Threshold(2, ">=", 0.1)))))),
        Transition("hold", "end", Linear((1.0, 1.0, 1.0), -3.0)),
        Transition("track", "end", Threshold(2, ">=", 7.0)),
    )
    return StateMachine(modes, transitions, FEATURES, ACTIONS, env="toy", provenance={"by": "test"})


def _policy_dict() -> dict:
    return _machine().to_dict()


def test_round_trip_is_exact():
    machine = _machine()
    again = StateMachine.from_json(machine.to_json())
    assert again == machine
    assert again.provenance == {"by": "test"}
    assert again.to_json() == machine.to_json()


def test_round_trip_through_a_file(tmp_path):
    machine = _machine()
    path = tmp_path / "policy.json"
    machine.save(path)
    assert StateMachine.load(path) == machine


def test_the_example_car_policy_round_trips():
    original = json.loads((EXAMPLES / "car_authors.json").read_text())
    machine = StateMachine.from_dict(original)
    assert machine.to_dict() == original
    assert StateMachine.from_json(machine.to_json()) == machine


def test_features_by_index_load_like_features_by_name():
    data = _policy_dict()
    data["transitions"][0]["guard"]["feature"] = 0
    assert StateMachine.from_dict(data) == _machine()


def _with(edit) -> dict:
    data = copy.deepcopy(_policy_dict())
    edit(data)
    return data


BAD_POLICIES = {
    "missing format": (lambda d: d.pop("format"), r"^format: missing"),
    "wrong version": (lambda d: d.update(format="nsrl.statemachine/2"), r"^format: unsupported version"),
    "not a state machine": (lambda d: d.update(format="nsrl.attention/1"), r"^format: not a state-machine"),
    "unknown feature name": (lambda d: d["transitions"][0]["guard"].update(feature="speed"),
                             r"^transitions\[0\]\.guard\.feature: unknown feature 'speed'"),
    "feature index out of range": (lambda d: d["transitions"][0]["guard"].update(feature=3),
                                   r"^transitions\[0\]\.guard\.feature: feature index 3 out of range"),
    "nested bad feature": (lambda d: d["transitions"][3]["guard"]["or"][1]["and"][0].update(feature="z"),
                           r"^transitions\[3\]\.guard\.or\[1\]\.and\[0\]\.feature: unknown feature"),
    "wrong action length": (lambda d: d["modes"][0].update(action=[1.0]),
                            r"^modes\[0\]\.action: expected 2 numbers, got 1"),
    "wrong affine weights": (lambda d: d["modes"][1]["action"]["weights"][1].pop(),
                             r"^modes\[1\]\.action\.weights\[1\]: expected 3 numbers"),
    "unknown target mode": (lambda d: d["transitions"][2].update(to="m9"),
                            r"^transitions\[2\]\.to: unknown mode 'm9'"),
    "unknown source mode": (lambda d: d["transitions"][4].update({"from": "idle"}),
                            r"^transitions\[4\]\.from: unknown mode 'idle'"),
    "nan threshold": (lambda d: d["transitions"][0]["guard"].update(threshold=float("nan")),
                      r"^transitions\[0\]\.guard\.threshold: expected a finite number"),
    "string threshold": (lambda d: d["transitions"][0]["guard"].update(threshold="0.3"),
                         r"^transitions\[0\]\.guard\.threshold: expected a number"),
    "bad op": (lambda d: d["transitions"][0]["guard"].update(op="<"), r"^transitions\[0\]\.guard\.op"),
    "zero linear weights": (lambda d: d["transitions"][1]["guard"]["linear"].update(weights=[0, 0, 0]),
                            r"^transitions\[1\]\.guard\.linear\.weights: all weights are zero"),
    "duplicate mode": (lambda d: d["modes"][2].update(name="push"), r"^modes: mode names must be unique"),
    "self loop": (lambda d: d["transitions"][2].update(to="push"), r"^transitions\[2\]: a mode cannot switch"),
    "no start edge": (lambda d: d.update(transitions=d["transitions"][2:]), r"^transitions: no transition leaves"),
}


@pytest.mark.parametrize("case", sorted(BAD_POLICIES))
def test_invalid_policies_name_the_field(case):
    edit, message = BAD_POLICIES[case]
    # Through the JSON text, as a user's file would arrive (json writes NaN as a bare NaN).
    with pytest.raises(PolicyFormatError, match=message) as info:
        StateMachine.from_json(json.dumps(_with(edit)))
    assert "\n" not in str(info.value)


def test_malformed_json_says_where():
    text = _machine().to_json().replace('"modes":', '"modes"', 1)
    with pytest.raises(PolicyFormatError, match=r"^not valid JSON: .* at line \d+ column \d+$"):
        StateMachine.from_json(text)


def test_missing_file_is_a_format_error(tmp_path):
    with pytest.raises(PolicyFormatError, match="cannot read policy file"):
        StateMachine.load(tmp_path / "absent.json")


def test_format_constant_is_version_one():
    assert FORMAT == "nsrl.statemachine/1"
    assert _policy_dict()["format"] == FORMAT
