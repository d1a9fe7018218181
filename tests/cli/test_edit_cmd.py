"""``nsrl edit``: reproducible hand edits with provenance, and clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from nsrl.cli import main
from nsrl.programs.statemachine import StateMachine

AUTHORS = Path(__file__).resolve().parents[2] / "examples" / "policies" / "car_authors.json"


def test_edits_thresholds_and_actions_and_records_them(tmp_path, capsys):
    out = tmp_path / "edited.json"
    assert main([
        "edit", str(AUTHORS), "--set-threshold", "m0:m2=0.5", "--set-threshold", "m2:m0=0.5",
        "--set-action", "m0=2.5,5", "--out", str(out)]) == 0
    original, edited = StateMachine.load(AUTHORS), StateMachine.load(out)
    assert edited.guard("m0", "m2").threshold == 0.5 and edited.guard("m2", "m0").threshold == 0.5
    assert edited.modes[0].bias == (2.5, 5.0)
    # Everything else is untouched.
    assert edited.guard("m0", "m1") == original.guard("m0", "m1")
    assert edited.modes[1:] == original.modes[1:]
    prov = json.loads(out.read_text())["provenance"]["edited"]
    assert prov["edits"] == ["threshold m0:m2=0.5", "threshold m2:m0=0.5", "action m0=2.5,5"]
    assert "m0 → m2  if  d1 ≤ 0.50" in capsys.readouterr().out


@pytest.mark.parametrize("args, message", [
    (["--set-threshold", "m0:m7=1"], "no edge m0 → m7"),
    (["--set-threshold", "m0:m2=abc"], "FROM:TO=VALUE"),
    (["--set-action", "m0=1"], "2 action components"),
    (["--set-action", "m5=1,1"], "no mode 'm5'"),
    ([], "nothing to edit"),
])
def test_bad_edits_are_one_line_errors(tmp_path, capsys, args, message):
    assert main(["edit", str(AUTHORS), *args, "--out", str(tmp_path / "x.json")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "x.json").exists()
