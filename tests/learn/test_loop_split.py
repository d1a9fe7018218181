"""Loop splitting (:mod:`nsrl.learn.loop_split`): the transform, the first pass, the search."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from nsrl.envs import make
from nsrl.evaluation import sample_episodes
from nsrl.learn.loop_split import _blocks, _first_pass, _split_features, find_loop, split_and_tune, split_loop
from nsrl.learn.refine import RefineConfig, parameter_layout
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import END, And, StateMachine, Threshold, Transition
from nsrl.rollout import evaluate_batch

POLICY = "examples/policies/quad_po_seed0.json"  # climb until y ≥ 7.70, descend until y ≤ 3.16


@pytest.fixture(scope="module")
def quad_po():
    return make("quad_po")


@pytest.fixture(scope="module")
def loop_machine():
    return StateMachine.load(POLICY)


def test_find_loop_wants_exactly_one_two_mode_loop(loop_machine):
    assert find_loop(loop_machine) == ("m0", "m1")
    one_way = StateMachine(loop_machine.modes, tuple(t for t in loop_machine.transitions
                                                     if (t.source, t.target) != ("m1", "m0")),
                           loop_machine.feature_names, loop_machine.action_names, loop_machine.env)
    assert find_loop(one_way) is None


def test_the_split_unrolls_the_first_pass_and_keeps_every_loop_edge(loop_machine):
    with_end = StateMachine(loop_machine.modes, loop_machine.transitions
                            + (Transition("m1", END, Threshold(0, ">=", 13.0)),),
                            loop_machine.feature_names, loop_machine.action_names, loop_machine.env)
    split = split_loop(with_end, "m0", "m1", 0, 3.26)
    assert split.mode_names == ("m0_first", "m1_first", "m0_lo", "m1_lo", "m0_hi", "m1_hi")
    for copy in ("first", "lo", "hi"):  # every copy acts as the loop mode it copies
        assert split.modes[split.mode_index(f"m0_{copy}")].bias == loop_machine.modes[0].bias
        assert split.guard(f"m1_{copy}", END) == Threshold(0, ">=", 13.0)
        assert split.guard(f"m0_{copy}", f"m1_{copy}") == loop_machine.guard("m0", "m1")
    closing = loop_machine.guard("m1", "m0")
    assert split.guard("m1_first", "m0_lo") == And((closing, Threshold(0, "<=", 3.26)))
    assert split.guard("m1_first", "m0_hi") == And((closing, Threshold(0, ">=", 3.26)))
    assert split.guard("m1_lo", "m0_lo") == closing and split.guard("m1_hi", "m0_hi") == closing
    assert split.guard("m1_first", "m0_first") is None and split.guard("m1_lo", "m0_hi") is None
    # the start edges now enter the first pass
    assert {t.target for t in split.outgoing("start")} == {"m0_first", "m1_first"}
    StateMachine.from_json(split.to_json())  # a valid policy file


def test_a_split_into_equal_copies_behaves_as_the_loop(quad_po, loop_machine):
    params, inits = sample_episodes(quad_po, jax.random.PRNGKey(3), "test", 16)
    before = evaluate_batch(quad_po, compile_machine(loop_machine), params, inits, quad_po.caps)
    split = split_loop(loop_machine, "m0", "m1", 0, 3.26)
    after = evaluate_batch(quad_po, compile_machine(split), params, inits, quad_po.caps)
    np.testing.assert_array_equal(after.success, before.success)
    np.testing.assert_array_equal(after.steps, before.steps)
    np.testing.assert_array_equal(after.switches, before.switches)
    np.testing.assert_allclose(after.final_state, before.final_state, rtol=1e-6)


def test_the_first_pass_ends_where_the_forward_speed_says(quad_po, loop_machine):
    params, inits = sample_episodes(quad_po, jax.random.PRNGKey(4), "train", 40)
    entry, returns = _first_pass(quad_po, loop_machine, ("m0", "m1"), params, inits, quad_po.caps)
    assert entry == "m0" and returns.shape == (40, 2)
    np.testing.assert_array_less(returns[:, 1], 3.16 + 1e-6)  # the descent ended: y ≤ 3.16
    vx = np.asarray(inits[:, 2])
    # faster copters are further along when the first descent ends
    assert np.corrcoef(vx, returns[:, 0])[0, 1] > 0.9


def test_a_split_never_reads_a_feature_the_closing_guard_pins(loop_machine):
    assert _split_features(loop_machine.guard("m1", "m0"), 2) == (0,)  # y ≤ 3.16 pins y
    assert _split_features(Threshold(1, ">=", 2.0), 3) == (0, 2)
    assert _split_features(Threshold(0, ">=", 2.0), 1) == (0,)  # nothing else to read
    # an And fires when its last atom does, an Or when any does: no feature is pinned
    assert _split_features(And((Threshold(0, "<=", 1.0), Threshold(1, ">=", 2.0))), 2) == (0, 1)


def test_blocks_cover_each_copy_and_tie_the_split_thresholds(loop_machine):
    split = split_loop(loop_machine, "m0", "m1", 0, 3.26)
    masks, ties = _blocks(split, "m0", "m1")
    layout = parameter_layout(split)
    lo, hi, first, threshold = masks
    assert not np.any(lo & hi) and not np.any((lo | hi) & (first | threshold))
    actions = layout.num_actions // split.num_modes
    for mask, copy in ((lo, "lo"), (hi, "hi"), (first, "first")):
        for mode in ("m0", "m1"):
            i = split.mode_index(f"{mode}_{copy}")
            assert mask[i * actions:(i + 1) * actions].all()
    assert threshold.sum() == 2 and np.allclose(layout.initial[threshold], 3.26)
    # the closing guard's y ≤ 3.16 and the split's 0.2x ⋚ 3.26 each sit in both split edges
    assert len(ties) == 2 and all(len(group) == 2 for group in ties)
    assert any(set(np.flatnonzero(threshold)) == set(group) for group in ties)
    # the start edges' atoms are in no block: they stay as they are
    start_atoms = layout.num_actions + np.flatnonzero(layout.source == split.num_modes)
    assert start_atoms.size == 2 and not any(m[start_atoms].any() for m in masks)


def test_split_and_tune_keeps_a_split_only_if_it_scores_better(quad_po, loop_machine):
    key = jax.random.PRNGKey(5)
    search = sample_episodes(quad_po, jax.random.fold_in(key, 0), {"clearance": 0.75}, 40)
    accept = sample_episodes(quad_po, jax.random.fold_in(key, 1), {"clearance": 0.75}, 60)
    cfg = RefineConfig(population=8, elites=2, loop_split_rounds=1, loop_split_generations=2)
    result = split_and_tune(quad_po, loop_machine, cfg, key, 0.001, 1.0, search, accept, quad_po.caps, (0,))
    assert result.feature == "0.2x" and result.threshold is not None
    if result.accepted:
        assert result.loss_after < result.loss_before and result.success_after >= result.success_before
        assert result.machine.num_modes == 6
    else:
        assert result.machine is loop_machine
    no_loop = StateMachine(loop_machine.modes, tuple(t for t in loop_machine.transitions
                                                     if (t.source, t.target) != ("m1", "m0")),
                           loop_machine.feature_names, loop_machine.action_names, loop_machine.env)
    unchanged = split_and_tune(quad_po, no_loop, cfg, key, 0.001, 1.0, search, accept, quad_po.caps)
    assert not unchanged.accepted and unchanged.feature is None and "loop" in unchanged.reason
    assert unchanged.machine is no_loop


def test_the_loop_split_configuration_is_validated():
    with pytest.raises(ValueError, match="loop split"):
        RefineConfig(loop_split_rounds=-1)
    with pytest.raises(ValueError, match="loop split"):
        RefineConfig(loop_split_generations=0)
