"""``nsrl bench comm`` with the program methods: rows, costs, caching, plots, budgets.

The teacher is an untrained transformer saved as the table's finished tf-full model (the
machinery is the same as for a trained one and no teacher gradient has to compile); the
synthesis budget is the smoke one (4 MCMC proposals over 2 rollouts × 2 states, K = 2,
4 retraining episodes).
"""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from nsrl.bench import comm_methods
from nsrl.bench.comm import BudgetSpec, ordered, run_comm
from nsrl.bench.comm_methods import SMOKE_PROGRAM_BUDGET, ProgramBudget
from nsrl.cli import main
from nsrl.errors import UserInputError
from nsrl.learn import attention_synth
from nsrl.learn.attention_pipeline import build_communication, load_communication
from nsrl.learn.comm_checkpoint import save_checkpoint
from nsrl.learn.comm_teacher import CommTeacher, CommTeacherConfig
from nsrl.models.transformer import CommTransformer
from nsrl.programs.attention import AttentionProgram

from tiny_comm import TinyCross


ENV = TinyCross(name="tiny-cross")
METHODS = ["prog", "prog-retrained"]


def _save_teacher(out) -> CommTransformer:
    """An untrained model saved where the table expects its finished 4-episode tf-full teacher."""
    teacher = CommTeacher(CommTeacherConfig(baseline="tf-full", episodes=4))
    model = CommTransformer(teacher.transformer_config(ENV), key=jax.random.PRNGKey(1))
    save_checkpoint(out / ENV.name / "models" / "tf-full-4ep-seed0", model, None, {
        **teacher._record(ENV, 0), "episodes_total": 4, "episodes_done": 4, "updates_done": 1,
        "complete": True, "elapsed_seconds": 1.0})
    return model


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    out = tmp_path_factory.mktemp("comm")
    teacher = _save_teacher(out)
    rows = run_comm([ENV], METHODS, out, BudgetSpec(budget="smoke"), eval_episodes=1, log=lambda s: None)
    return out, rows, teacher


def test_program_rows_report_evaluation_costs_and_interpretability_outputs(table):
    out, rows, _ = table
    assert [r.method for r in rows] == METHODS
    data = json.loads((out / "results.json").read_text())
    assert [r["method"] for r in data["results"]] == METHODS
    assert data["meta"]["programs"]["steps"] == SMOKE_PROGRAM_BUDGET.steps
    prog, retrained = rows
    for row in rows:
        s = row.evaluation.summary
        assert np.isfinite(s["loss"].mean) and s["max_in_degree"].mean <= 2.0 + 1e-6  # K = 2 rules
        assert row.extra["mcmc_steps"] == SMOKE_PROGRAM_BUDGET.steps and row.extra["synthesis_seconds"] > 0
        assert row.extra["dataset_states"] == 2 * 2
        assert not row.cached
        row_dir = out / ENV.name / f"{row.method}-4ep"
        text = (row_dir / "program.txt").read_text()
        assert "R1(i) = " in text and "R2(i) = " in text
        assert [p.split("/")[-1] for p in row.extra["plots"]] == ["trajectory.png", "rules.png"]
        assert (row_dir / "rules.png").stat().st_size > 0
    # prog-retrained reuses prog's synthesis and retrains into its directory
    assert not prog.extra["synthesis_cached"] and retrained.extra["synthesis_cached"]
    assert not retrained.extra["retrain_cached"]
    assert prog.extra["program_dir"] == retrained.extra["program_dir"]
    assert retrained.extra["retrain_episodes"] == 4 and retrained.extra["retrain_seconds"] > 0
    assert retrained.model_dir.endswith("retrained-4ep") and prog.model_dir.endswith("tf-full-4ep-seed0")
    assert sorted(p.name for p in (out / ENV.name / "programs").iterdir()) == [
        prog.extra["program_dir"].split("/")[-1]]
    program = AttentionProgram.load(prog.extra["program_json"])
    assert program.rules_per_round == [2] and program.provenance["rounds"][0]["proposals"] == SMOKE_PROGRAM_BUDGET.steps
    md = (out / "results.md").read_text()
    assert md.count("| tiny-cross |") == 2 and f"({SMOKE_PROGRAM_BUDGET.steps} MCMC steps)" in md and "4 retraining episodes" in md
    assert SMOKE_PROGRAM_BUDGET.describe() in md
    assert (out / "comm_bars.png").stat().st_size > 0


def test_rerun_reuses_the_program_the_retrained_model_and_the_evaluations(table, monkeypatch):
    out, rows, _ = table
    record = next((out / ENV.name / "programs").iterdir()) / "synthesis.json"
    before = record.stat().st_mtime_ns

    def forbidden(*args, **kwargs):
        raise AssertionError("a rerun of the table must not synthesise, retrain or train")

    monkeypatch.setattr(comm_methods, "build_communication", forbidden)
    monkeypatch.setattr(comm_methods, "retrain_communication", forbidden)
    monkeypatch.setattr(CommTeacher, "fit", forbidden)
    again = run_comm([ENV], list(reversed(METHODS)), out, BudgetSpec(budget="smoke"), eval_episodes=1,
                     plots=False, log=lambda s: None)
    assert record.stat().st_mtime_ns == before
    assert [r.method for r in again] == list(reversed(METHODS))
    assert all(r.cached and r.eval_cached and r.extra["synthesis_cached"] for r in again)
    assert again[0].extra["retrain_cached"]
    for a, b in zip(rows, reversed(again), strict=True):
        assert a.evaluation.summary["loss"] == b.evaluation.summary["loss"]
        assert a.extra["synthesis_seconds"] == b.extra["synthesis_seconds"]  # the recorded cost
    # the table lists rows in Figure 7-2's order whatever the order of --methods
    table_lines = [line for line in (out / "results.md").read_text().splitlines() if line.startswith("| tiny")]
    assert [line.split(" | ")[1] for line in table_lines] == METHODS


def test_rows_follow_figure_7_2_order():
    class Row:  # the ordering only reads method, task and budget
        def __init__(self, method, task="t", episodes=1):
            self.method, self.task, self.train_episodes = method, task, episodes

    rows = [Row(m) for m in ("no-comm", "prog-retrained", "rl-comm", "tf-full", "dt", "prog", "hard-attn")]
    assert [r.method for r in ordered(rows)] == ["tf-full", "hard-attn", "dt", "prog", "prog-retrained",
                                                 "rl-comm", "no-comm"]


def test_tree_baseline_is_saved_and_loaded_exactly(table, tmp_path):
    _, _, teacher = table
    config = attention_synth.SynthConfig(steps=2, rollouts=2, states_per_rollout=2, rules=2, restarts=2)
    built = build_communication(ENV, teacher, "dt", config, tmp_path, progress=False, log=lambda s: None)
    loaded = load_communication(tmp_path, "dt")
    assert loaded.mask.depths == built.mask.depths and loaded.mask.feature_map == built.mask.feature_map
    for a, b in zip(jax.tree_util.tree_leaves(built.mask.trees), jax.tree_util.tree_leaves(loaded.mask.trees),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert built.details["dataset_states"] == 4 and len(built.details["trees"]) == 1


def test_synthesis_budget_parsing():
    b = ProgramBudget.parse(["steps=400,rollouts=60", "lam=0.5", "rules=3/5"])
    assert (b.steps, b.rollouts, b.lam, b.rules, b.retrain) == (400, 60, (0.5,), (3, 5), 1000)
    assert b.cross_validation and b.config("det-prog").rules is None and not b.config("det-prog").allow_random
    single = ProgramBudget.parse(["rules=5,lam=0.7"])
    assert not single.cross_validation and (single.config("prog").lam, single.config("prog").rules) == (0.7, 5)
    assert ProgramBudget().lam == (0.3, 0.5, 0.7, 1.0) and ProgramBudget().rules == (2, 3, 4, 5)
    assert (ProgramBudget().steps, ProgramBudget().rollouts, ProgramBudget().retrain) == (10_000, 300, 1000)


@pytest.mark.parametrize("entry, message", [
    ("steps=0", "steps must be at least 1"),
    ("retrain=-1", "retrain must be at least 1"),
    ("steps=2,restarts=4", "must be at least restarts"),
    ("lam=a", "lam must be numbers"),
    ("rules=0/2", "rules values must be at least 1"),
    ("nope=3", "expected KEY=VALUE"),
    ("steps", "expected KEY=VALUE"),
])
def test_bad_synthesis_budgets_are_user_errors(entry, message):
    with pytest.raises(UserInputError, match=message):
        ProgramBudget.parse([entry])


def test_cli_bad_synthesis_budget_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["bench", "comm", "--out", str(tmp_path), "--tasks", "random-cross", "--methods", "prog",
                 "--synth", "steps=0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "steps must be at least 1" in err and "\n" not in err
    assert not (tmp_path / "random-cross").exists()
