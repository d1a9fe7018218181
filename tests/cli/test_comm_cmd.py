"""``nsrl train-comm`` / ``nsrl eval-comm``: bad input is a one-line error with exit status 2."""

import pytest

from nsrl.cli import main


@pytest.mark.parametrize("argv,message", [
    (["train-comm", "random-crossing", "--out", "{tmp}/a"], "unknown multi-agent environment"),
    (["train-comm", "random-grid", "--out", "{tmp}/a", "--baseline", "hard-attn"], "eval-comm"),
    (["train-comm", "random-grid", "--out", "{tmp}/a", "--batch", "0"], "batch_size"),
    (["train-comm", "random-grid", "--out", "{tmp}/a", "--resume"], "nothing to resume"),
    (["eval-comm", "{tmp}/missing"], "state.json"),
    (["train-comm", "random-grid", "--out", "{tmp}/a", "--baseline", "dist", "--degree-bound", "0"],
     "degree bound"),
])
def test_bad_input_is_a_one_line_error(tmp_path, capsys, argv, message):
    status = main([a.format(tmp=tmp_path) for a in argv])
    err = capsys.readouterr().err
    assert status == 2 and message in err and err.count("\n") == 1


def test_eval_comm_rejects_a_foreign_state_file(tmp_path, capsys):
    (tmp_path / "state.json").write_text('{"format": "something/else"}')
    assert main(["eval-comm", str(tmp_path)]) == 2
    assert "format" in capsys.readouterr().err
