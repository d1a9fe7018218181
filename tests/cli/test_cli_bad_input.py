"""Bad input on the command line: exit status 2 and one line on stderr naming the problem.

Commands run in-process through :func:`nsrl.cli.main` (fast); ``capfd`` captures at the file
descriptor level, so stray C-level logging would be caught too. One subprocess test checks
the real process end to end.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from nsrl.cli import main
from nsrl.programs import dot

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "policies"
CAR_POLICY = str(EXAMPLES / "car_authors.json")


def _car_policy() -> dict:
    return json.loads(Path(CAR_POLICY).read_text())


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory) -> dict[str, str]:
    folder = tmp_path_factory.mktemp("policies")
    malformed = folder / "malformed.json"
    malformed.write_text(Path(CAR_POLICY).read_text().replace('"modes":', '"modes"', 1))
    wrong_version = folder / "v2.json"
    wrong_version.write_text(json.dumps({**_car_policy(), "format": "nsrl.statemachine/2"}))
    six = _car_policy()
    six["features"] = six["features"] + ["lidar"]
    six["transitions"][0]["guard"] = {"feature": "lidar", "op": ">=", "threshold": 0.5}
    six_features = folder / "six_features.json"
    six_features.write_text(json.dumps(six))
    return {"malformed": str(malformed), "wrong_version": str(wrong_version),
            "six_features": str(six_features), "missing": str(folder / "absent.json")}


def _fails_cleanly(capfd, argv: list[str], expected: str) -> str:
    status = main(argv)
    captured = capfd.readouterr()
    lines = captured.err.strip().splitlines()
    assert status == 2, captured
    assert "Traceback" not in captured.err
    assert len(lines) == 1, captured.err
    assert expected in lines[0]
    assert lines[0].startswith(f"nsrl {argv[0]}: error: ")
    return lines[0]


FILE_CASES = [
    ("malformed", "not valid JSON"),
    ("wrong_version", "format: unsupported version 'nsrl.statemachine/2'"),
    ("missing", "cannot read policy file"),
]


@pytest.mark.parametrize("command", ["eval", "rollout", "show"])
@pytest.mark.parametrize(("which", "expected"), FILE_CASES)
def test_bad_policy_files(capfd, bad_files, command, which, expected):
    _fails_cleanly(capfd, [command, bad_files[which]], expected)


ENV_CASES = [
    (["--env", "nope"], "unknown environment 'nope'"),
    (["--split", "bogus"], "unknown split 'bogus' for env 'car'"),
    (["--param", "d=abc"], "--param 'd=abc': 'abc' is not a number"),
    (["--param", "gap=1"], "unknown parameter 'gap' for env 'car'"),
    (["--param", "d=12:11"], "impossible range"),
]


@pytest.mark.parametrize("command", ["eval", "rollout"])
@pytest.mark.parametrize(("extra", "expected"), ENV_CASES)
def test_bad_env_arguments(capfd, command, extra, expected):
    _fails_cleanly(capfd, [command, CAR_POLICY, *extra], expected)


@pytest.mark.parametrize("command", ["eval", "rollout"])
def test_policy_reading_features_the_env_lacks(capfd, bad_files, command):
    _fails_cleanly(capfd, [command, bad_files["six_features"]],
                   "the policy reads 6 features but env 'car' has 5")


def test_rollout_step_limit_must_be_positive(capfd):
    _fails_cleanly(capfd, ["rollout", CAR_POLICY, "--max-steps", "0"], "--max-steps must be positive")


def test_rollout_plot_to_a_missing_directory(capfd, tmp_path):
    target = tmp_path / "no" / "such" / "plot.png"
    _fails_cleanly(capfd, ["rollout", CAR_POLICY, "--max-steps", "20", "--plot", str(target)],
                   "cannot write plot")


def test_show_png_without_graphviz(capfd, tmp_path, monkeypatch):
    monkeypatch.setattr(dot, "dot_executable", lambda: None)
    _fails_cleanly(capfd, ["show", CAR_POLICY, "--png", str(tmp_path / "sm.png")],
                   "the Graphviz 'dot' program is not installed")
    assert not (tmp_path / "sm.png").exists()


def test_real_process_prints_one_line_and_exits_2(bad_files):
    result = subprocess.run(
        [sys.executable, "-c", "import sys; from nsrl.cli import main; sys.exit(main())",
         "eval", bad_files["six_features"]],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 2
    assert result.stdout == ""
    assert result.stderr.splitlines() == [
        "nsrl eval: error: the policy reads 6 features but env 'car' has 5 (x, y, 5theta, d1, d2)"
    ]


@pytest.mark.parametrize(("env", "flag", "value", "expected"), [
    ("mountain_car", "--fallback-guard-depth", "0", "--fallback-guard-depth: must be positive, got 0"),
    ("mountain_car", "--fallback-guard-depth", "deep",
     "--fallback-guard-depth: expected a positive integer or 'off', got 'deep'"),
    ("car", "--clearance-margin", "-0.1", "--clearance-margin: must be non-negative, got -0.1"),
    ("car", "--clearance-margin", "wide", "--clearance-margin: expected a number or 'off', got 'wide'"),
    ("cartpole", "--validation-switches", "0", "--validation-switches: must be positive, got 0"),
    ("cartpole", "--guard-features", ",", "--guard-features: expected comma-separated feature names or 'all'"),
])
def test_train_flags_taking_a_value_or_off_reject_anything_else(capfd, tmp_path, env, flag, value, expected):
    with pytest.raises(SystemExit) as exit_info:
        main(["train", env, "--out", str(tmp_path), flag, value])
    captured = capfd.readouterr()
    assert exit_info.value.code == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], captured.err


@pytest.mark.parametrize("flag,value,expected", [
    ("--modes", "0", "--modes must be positive, got 0"),
    ("--guard-depth", "-1", "--guard-depth must be positive, got -1"),
    ("--segments", "0", "--segments must be positive, got 0"),
    ("--steps-per-segment", "0", "--steps-per-segment must be positive, got 0"),
    ("--time-weight", "-0.1", "--time-weight must be a non-negative number, got -0.1"),
    ("--time-weight", "nan", "--time-weight must be a non-negative number, got nan"),
    ("--objective-weight", "-1", "--objective-weight must be a non-negative number, got -1.0"),
    ("--objective-weight", "inf", "--objective-weight must be a non-negative number, got inf"),
    ("--refine-generations", "-1", "--refine-generations must be 0 or more, got -1"),
    ("--guard-features", "theta,omega", "unknown guard feature 'omega' for pendulum (features: theta, theta_dot)"),
    ("--learn-param", "mass", "--learn-param 'mass': expected NAME=VALUE or NAME=LOW:HIGH"),
    ("--learn-param", "weight=2", "unknown parameter 'weight' for env 'pendulum'"),
    ("--refine-param", "mass", "--refine-param 'mass': expected NAME=VALUE or NAME=LOW:HIGH"),
    ("--refine-param", "weight=2", "unknown parameter 'weight' for env 'pendulum'"),
])
def test_train_policy_class_flags_are_validated(capfd, tmp_path, flag, value, expected):
    assert main(["train", "pendulum", "--out", str(tmp_path), flag, value]) == 2
    err = capfd.readouterr().err
    assert expected in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
