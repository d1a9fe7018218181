"""``nsrl verify``: report, JSON, plot; bad input gives one line on stderr and exit status 2."""

from __future__ import annotations

import json

import pytest

from nsrl.cli import main
from nsrl.programs.statemachine import StateMachine
from nsrl.verify import Box, Perturbation, VerifyConfig, VerifyInputError, verify

CAR = "examples/policies/car_authors.json"
PENDULUM = "examples/policies/pendulum_authors.json"
SMALL = ["--box", "x0=0.999:1.001", "--box", "theta0=1.5703:1.5713", "--param", "d=11.6:11.602"]


def test_cli_refutes_and_writes_json_and_plot(tmp_path, capsys):
    out_json, out_png = tmp_path / "r.json", tmp_path / "cex.png"
    rc = main(["verify", CAR, "--env", "car", "--split", "test", "--delta", "0.24", "--max-switches", "7",
               "--time-limit", "60", "--collision-only", "--json", str(out_json), "--plot", str(out_png),
               "--quiet", "--counterexamples", "1"] + SMALL)
    assert rc == 0
    text = capsys.readouterr().out
    assert "answer UNSAFE" in text and "refuted 100.0%" in text
    report = json.loads(out_json.read_text())
    assert report["format"] == "nsrl.verification/1" and report["answer"] == "unsafe"
    assert report["fractions"]["refuted"] == pytest.approx(1.0)
    cex = report["counterexamples"][0]
    assert cex["replays"] and cex["replay"]["jax"]["violated"] and cex["replay"]["python"]["violated"]
    assert all(b["verdict"] == "unsafe" and "adversary" in b for b in report["boxes"])
    assert out_png.stat().st_size > 10_000


def test_cli_proves_a_small_box_and_plots_verdicts(tmp_path, capsys):
    out_png = tmp_path / "boxes.png"
    rc = main(["verify", CAR, "--delta", "0", "--max-switches", "4", "--time-limit", "60", "--quiet",
               "--plot", str(out_png)] + SMALL)
    assert rc == 0
    text = capsys.readouterr().out
    assert "answer SAFE-TO-BOUND" in text and "proven 100.0%" in text
    assert out_png.stat().st_size > 5_000


@pytest.mark.parametrize("args, message", [
    (["verify", CAR, "--env", "pendulum"], "is for env 'car'"),
    (["verify", CAR, "--delta", "-0.1"], "delta must be ≥ 0"),
    (["verify", CAR, "--box", "x0=1.0:0.9"], "empty range"),
    (["verify", CAR, "--box", "y0=1:2"], "unknown dimension 'y0'"),
    (["verify", CAR, "--param", "d=12:11"], "impossible range"),
    (["verify", CAR, "--max-switches", "0"], "max_switches must be a positive integer"),
    (["verify", CAR, "--time-limit", "0"], "time limit must be a positive number"),
    (["verify", CAR, "--jobs", "0"], "jobs must be a positive integer"),
    (["verify", CAR, "--disturbance", "nan"], "disturbance must be a finite number"),
    (["verify", PENDULUM, "--env", "car"], "is for env 'pendulum'"),
    (["verify", CAR, "--json", "/nonexistent-dir/r.json"], "does not exist"),
    (["verify", PENDULUM, "--set-threshold", "m0:m1=0.1"], "not a single threshold atom"),
])
def test_bad_input_is_one_line_and_exit_status_2(args, message, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err and err.startswith("nsrl verify: error:")


def test_api_rejects_bad_input_with_user_input_errors():
    from nsrl.envs import make

    machine = StateMachine.load(CAR)
    env = make("car")
    with pytest.raises(VerifyInputError, match="empty"):
        verify(machine, env, init_box=Box(("d", "x0", "theta0"), (12.0, 1.0, 1.5), (11.0, 1.0, 1.6)))
    with pytest.raises(VerifyInputError, match="dimensions"):
        verify(machine, env, init_box=Box(("d",), (11.0,), (12.0,)))
    with pytest.raises(VerifyInputError, match="is for env"):
        verify(machine, make("pendulum"))
    with pytest.raises(VerifyInputError):
        VerifyConfig(perturbation=Perturbation(delta=-1.0))


def test_set_threshold_edits_single_atom_guards():
    from nsrl.cli.verify_cmd import edit_thresholds

    machine = StateMachine.load(CAR)
    edited = edit_thresholds(machine, ["m0:m2=0.5", "m2:m0=0.5"])
    assert edited.guard("m0", "m2").threshold == 0.5 and edited.guard("m2", "m0").threshold == 0.5
    assert edited.guard("m0", "m2").op == machine.guard("m0", "m2").op
    # Tie order (targets by index, end last) is unchanged by the edit.
    assert [t.target for t in edited.outgoing("m0")] == [t.target for t in machine.outgoing("m0")]
    others = [(t.source, t.target, t.guard) for t in machine.transitions if (t.source, t.target) not in
              (("m0", "m2"), ("m2", "m0"))]
    assert all(edited.guard(s, t) == g for s, t, g in others)


def test_cli_records_the_edited_machine(tmp_path, capsys):
    out_json = tmp_path / "r.json"
    rc = main(["verify", CAR, "--delta", "0", "--max-switches", "2", "--time-limit", "30", "--quiet",
               "--counterexamples", "0", "--set-threshold", "m0:m2=0.5", "--json", str(out_json)] + SMALL)
    assert rc == 0 and "edited: m0:m2=0.5" in capsys.readouterr().out
    report = json.loads(out_json.read_text())
    edge = [t for t in report["settings"]["machine"]["transitions"] if (t["from"], t["to"]) == ("m0", "m2")]
    assert edge[0]["guard"]["threshold"] == 0.5


@pytest.mark.parametrize("edit, message", [
    ("m0:m1", "expected FROM:TO=VALUE"),
    ("m0=0.5", "expected FROM:TO=VALUE"),
    ("m0:m2=abc", "expected FROM:TO=VALUE"),
    ("m0:m9=0.5", "no edge m0 → m9"),
])
def test_bad_threshold_edits_are_one_line_errors(edit, message, capsys):
    assert main(["verify", CAR, "--set-threshold", edit]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err


def test_affine_enclosure_rejects_affine_mode_actions(tmp_path, capsys):
    from dataclasses import replace

    machine = StateMachine.load(PENDULUM)
    modes = (replace(machine.modes[0], weights=((0.5, 0.0),)),) + tuple(machine.modes[1:])
    path = tmp_path / "affine_modes.json"
    path.write_text(replace(machine, modes=modes).to_json())
    assert main(["verify", str(path), "--enclosure", "affine", "--time-limit", "5"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "constant mode actions" in err
