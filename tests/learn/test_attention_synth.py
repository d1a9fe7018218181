"""Synthesis of attention programs: degrees, the Metropolis–Hastings rule, the objective's
fast path against the plain neurosymbolic transformer, hardening for the tree baseline,
and a tiny synthesise-retrain-evaluate run."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from nsrl.cli import main
from nsrl.envs.multiagent.random_cross import RandomCross
from nsrl.learn import attention_synth as synth
from nsrl.learn.attention_dt import harden
from nsrl.learn.attention_pipeline import run_pipeline
from nsrl.learn.comm_checkpoint import load_model, save_checkpoint
from nsrl.learn.comm_teacher import CommTeacher
from nsrl.models.masks import AttentionMask
from nsrl.models.neurosymbolic import NeurosymbolicTransformer, ProgramMask
from nsrl.models.transformer import CommTransformer
from nsrl.programs.attention import AttentionProgram, feature_map_for
from nsrl.programs.attention_executor import features, round_seed, select_senders


class ShortCross(RandomCross):
    """random-cross with a 10-step horizon, to keep the tests fast."""

    horizon = 10
    test_settings = ("0", "0,2")
    test_episodes = 2


ENV = ShortCross(name="short-cross")


def test_max_degrees_on_hand_made_graphs():
    # selection[i, j]: receiver i listens to sender j
    star = np.zeros((5, 5), bool)
    star[1:, 0] = True  # everyone listens to agent 0
    assert [int(d) for d in synth.max_degrees(jnp.asarray(star))] == [1, 4]
    ring = np.roll(np.eye(5, dtype=bool), 1, axis=1)  # i listens to i + 1
    assert [int(d) for d in synth.max_degrees(jnp.asarray(ring))] == [1, 1]
    two = np.zeros((4, 4), bool)
    two[0, [1, 2, 3]] = True
    two[1, 2] = True
    assert [int(d) for d in synth.max_degrees(jnp.asarray(two))] == [3, 2]


def test_acceptance_rule():
    p = synth.accept_probability(jnp.array([10.0, 10.0, -10.0, 10.0]), jnp.array([9.0, 11.0, -9.0, 10.0]), 10.0)
    np.testing.assert_allclose(p, [1.0, np.exp(-1.0), np.exp(-1.0), 1.0], rtol=1e-6)


def test_metropolis_hastings_finds_the_optimum_of_a_toy_objective():
    def evaluate(theta):  # (C, 2) → (C,), minimum 1 at (3, −2)
        return 1.0 + jnp.sum((theta - jnp.array([3.0, -2.0])) ** 2, axis=-1)

    def propose(key, theta):
        return theta + 0.3 * jax.random.normal(key, theta.shape)

    theta = jnp.zeros((4, 2))
    state = synth.run_chains(jax.random.PRNGKey(0), synth.init_chains(theta, evaluate(theta)),
                             synth.mh_block(propose, evaluate, beta=10.0), steps=300, block=50)
    best = state.best_theta[int(jnp.argmin(state.best_value))]
    np.testing.assert_allclose(best, [3.0, -2.0], atol=0.15)
    assert float(jnp.min(state.best_value)) < 1.02
    assert 0 < int(jnp.sum(state.accepted)) < 4 * 300


def test_hardening_bounds_both_degrees():
    attention = jnp.array([[0.0, 0.9, 0.1], [0.8, 0.0, 0.2], [0.7, 0.3, 0.0]])
    links = ~jnp.eye(3, dtype=bool)
    kept = np.asarray(harden(attention, links, 1))
    # 0.9 (0←1) first, then 0.8 (1←0); 2 would take 0 (0.7) or 1 (0.3), both already send
    assert kept.tolist() == [[False, True, False], [True, False, False], [False, False, False]]
    kept2 = np.asarray(harden(attention, links, 2))
    assert kept2.sum(axis=1).max() <= 2 and kept2.sum(axis=0).max() <= 2 and kept2.sum() == 6  # every link fits


@pytest.fixture(scope="module")
def teacher():
    """An untrained transformer stands in for the teacher: the machinery is the same."""
    return CommTransformer(CommTeacher().transformer_config(ENV), key=jax.random.PRNGKey(1))


@pytest.fixture(scope="module")
def dataset(teacher):
    # the same sizes as the end-to-end run below, so the rollouts compile once
    return synth.collect_dataset(ENV, teacher, rollouts=2, states_per_rollout=3, key=jax.random.PRNGKey(0))


def test_dataset_and_objective_agree_with_the_neurosymbolic_transformer(teacher, dataset):
    assert dataset.size == 6 and dataset.attention.shape == (6, 1, 40, 40)
    fmap = feature_map_for(ENV)
    relaxed = synth.random_relaxed(jax.random.PRNGKey(3), 3, fmap.dim)
    rules = synth.concrete_rules(jax.random.PRNGKey(4), relaxed, True)
    parts = synth.make_objective(ENV, teacher, dataset, 0, 0.5, fmap, chunk=4, rules=3)(rules)
    # the same numbers state by state with the full model and no precomputation
    @jax.jit
    def plain(node, edge, links, mask, action, seed):
        phi = features(fmap, node, edge)
        _, sel = select_senders(rules, phi, links, round_seed(seed, 0))
        out, _ = teacher(node, edge, AttentionMask(sel[None]))
        y = synth.teacher_output(ENV, out)
        return jnp.sum(jnp.where(mask[:, None], jnp.abs(y - action), 0)), sum(synth.max_degrees(sel))

    d = dataset
    errors, degrees = map(np.asarray, jax.vmap(plain)(d.node, d.edge, d.links, d.agent_mask, d.action, d.seed))
    assert float(parts.imitation) == pytest.approx(np.mean(errors), rel=1e-4, abs=1e-4)
    assert float(parts.degree) == pytest.approx(np.mean(degrees))
    assert float(parts.total) == pytest.approx(np.mean(errors) + 0.5 * np.mean(degrees), rel=1e-4)
    # the neurosymbolic transformer is the teacher with the program's mask
    program = AttentionProgram(fmap, (synth.arrays_to_rules(rules),))
    ns = NeurosymbolicTransformer(teacher, ProgramMask.from_program(program))
    a, att = ns(dataset.node[0], dataset.edge[0], dataset.links[0], round_seed(dataset.seed[0], 0) * 0 + 5)
    assert a.shape == (40, 2) and int(jnp.max(jnp.sum(att[0] > 0, axis=1))) <= 3


def test_concrete_programs_without_random_rules():
    fmap = feature_map_for(ENV)
    relaxed = synth.random_relaxed(jax.random.PRNGKey(0), 6, fmap.dim)
    assert not np.asarray(synth.concrete_rules(jax.random.PRNGKey(1), relaxed, False).random).any()
    kinds = np.asarray(synth.concrete_rules(jax.random.PRNGKey(1), relaxed._replace(p_argmax=jnp.zeros(6)), True).random)
    assert kinds.all()  # p(argmax) = 0: every rule random
    moved = synth.perturb(jax.random.PRNGKey(2), relaxed, 0.2)
    assert float(jnp.max(jnp.abs(moved.conditions))) <= 1.0 and float(jnp.min(moved.p_op)) >= 0.0


def test_tiny_synthesize_retrain_evaluate(teacher, tmp_path):
    save_checkpoint(tmp_path / "teacher", teacher, None, {
        "task": "random-cross", "baseline": "tf-full", "seed": 1, "degree_bound": 5,
        "model": teacher.config.to_dict(), "teacher": {}, "episodes_done": 8, "updates_done": 2})
    config = synth.SynthConfig(steps=40, rollouts=2, states_per_rollout=3, rules=2, restarts=2, chunk=6)
    lines = []
    result = run_pipeline(tmp_path / "teacher", tmp_path / "out", "prog", config, retrain_episodes=4,
                          eval_episodes=1, progress=False, log=lines.append, env=ENV)
    synthesis = json.loads((tmp_path / "out" / "program.json").read_text())["provenance"]["rounds"][0]
    assert synthesis["proposals"] == 40
    assert any(line.startswith("round 1: J̃ =") for line in lines)
    assert [e.baseline for e in result.evaluations] == ["prog", "prog-retrained"]
    for e in result.evaluations:
        assert e.summary["max_in_degree"].mean <= 2.0 + 1e-6
    program = AttentionProgram.load(tmp_path / "out" / "program.json")
    assert program.rules_per_round == [2]
    assert "R2(i)" in (tmp_path / "out" / "program.txt").read_text()
    saved = json.loads((tmp_path / "out" / "eval.json").read_text())
    assert saved["dataset_states"] == 6 and len(saved["evaluations"]) == 2
    retrained, state = load_model(tmp_path / "out" / "retrained")
    assert state["baseline"] == "prog-retrained"
    assert not np.allclose(np.asarray(retrained.output.weight), np.asarray(teacher.output.weight))


def test_cli_rejects_bad_input(tmp_path, capsys):
    assert main(["synth-comm", str(tmp_path / "missing"), "--out", str(tmp_path / "o")]) == 2
    assert "no state.json" in capsys.readouterr().err
    assert main(["synth-comm", str(tmp_path), "--out", str(tmp_path / "o"), "--steps", "0"]) == 2
    assert "steps must be at least 1" in capsys.readouterr().err


def test_an_interrupted_synth_comm_retraining_resumes(teacher, tmp_path, monkeypatch):
    from nsrl.learn import attention_pipeline
    from nsrl.learn.comm_checkpoint import read_state

    save_checkpoint(tmp_path / "teacher", teacher, None, {
        "task": "random-cross", "baseline": "tf-full", "seed": 1, "degree_bound": 5,
        "model": teacher.config.to_dict(), "teacher": {}, "episodes_done": 8, "updates_done": 2})
    config = synth.SynthConfig(steps=40, rollouts=2, states_per_rollout=3, rules=2, restarts=2, chunk=6)
    seen = []
    real_bar = attention_pipeline._bar

    def bar(total, desc, enabled):
        def update(p):
            seen.append(p.episodes_done)
            if len(seen) == 1 and "retrain" in desc:
                raise KeyboardInterrupt  # after the first update of 4 episodes, checkpointed

        return update if "retrain" in desc else real_bar(total, desc, enabled)

    monkeypatch.setattr(attention_pipeline, "_bar", bar)
    run = dict(config=config, retrain_episodes=8, eval_episodes=1, progress=False, log=lambda s: None, env=ENV)
    with pytest.raises(KeyboardInterrupt):
        run_pipeline(tmp_path / "teacher", tmp_path / "out", "prog", **run)
    assert read_state(tmp_path / "out" / "retrained")["episodes_done"] == 4
    run_pipeline(tmp_path / "teacher", tmp_path / "out", "prog", **run)
    assert seen == [4, 8]  # the second run synthesised the same program and did only the second update
    assert read_state(tmp_path / "out" / "retrained")["complete"]
