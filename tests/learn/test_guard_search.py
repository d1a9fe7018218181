"""Guard-shape search (:mod:`nsrl.learn.guard_search`): the rewrites, the search, acceptance."""

from __future__ import annotations

import jax
import pytest

from nsrl.envs import make
from nsrl.evaluation import sample_episodes
from nsrl.learn import guard_search
from nsrl.learn.guard_search import guard_rewrites, search_and_accept, search_guard_shapes
from nsrl.learn.refine import RefineConfig, mean_refinement_loss
from nsrl.programs.statemachine import And, Linear, Or, StateMachine, Threshold, guard_atoms

A = Threshold(0, "<=", 1.0)
B = Threshold(1, ">=", 2.0)
NEW = [Threshold(1, "<=", 0.5), Threshold(0, ">=", 3.0)]


def test_the_rewrites_of_an_and_cover_drops_swaps_and_the_flip():
    guard = And((A, B))
    rewrites = guard_rewrites(guard, NEW, max_atoms=2)
    assert guard not in rewrites and len(rewrites) == len(set(rewrites))
    assert {A, B, *NEW} <= set(rewrites)  # one atom alone
    assert Or((A, B)) in rewrites and Or((B, A)) in rewrites  # the flip
    assert And((A, NEW[0])) in rewrites and Or((B, NEW[1])) in rewrites  # one atom swapped
    # an atom is never paired with itself (A and NEW[1] read feature 0 in opposite directions: allowed)
    assert And((A, Threshold(0, "<=", 5.0))) not in guard_rewrites(guard, [Threshold(0, "<=", 5.0)], 2)
    assert all(len(guard_atoms(g)) <= 2 for g in rewrites)


def test_rewrites_stay_in_the_grammar_and_leave_linear_atoms_alone():
    # depth 1: new single atoms only, the atom is not dropped
    assert guard_rewrites(A, NEW, max_atoms=1) == NEW
    assert guard_rewrites(Linear((1.0, 1.0), 0.0), NEW, max_atoms=2) == []
    assert guard_rewrites(And((A, Linear((1.0, 1.0), 0.0))), NEW, max_atoms=2) == []


def _velocity_switch(broken: bool) -> StateMachine:
    """The learned mountain-car velocity switch; broken: its m0 → m1 guard also needs the car
    far right of the goal, so it never turns back and fails every weak-engine episode."""
    machine = StateMachine.load("examples/policies/mountain_car_seed0.json")
    if not broken:
        return machine
    guard = machine.guard("m0", "m1")
    return machine.replace_guard("m0", "m1", And((guard, Threshold(0, ">=", 50.0))))


@pytest.fixture(scope="module")
def car():
    """Weak-engine (test-split) episodes, where the car must turn back to climb out: the
    mechanism under test, not a learning run."""
    env = make("mountain_car")
    search = sample_episodes(env, jax.random.PRNGKey(0), "test", 48)
    accept = sample_episodes(env, jax.random.PRNGKey(1), "test", 48)
    return env, search, accept


def test_the_search_repairs_a_broken_guard_and_lowers_the_loss(car):
    env, search, accept = car
    broken = _velocity_switch(broken=True)
    before = mean_refinement_loss(env, broken, *search, env.caps, 0.001, 1.0, 10.0)
    found = search_guard_shapes(env, broken, 2, search, env.caps, 0.001, 1.0, 10.0, max_atoms=2)
    after = mean_refinement_loss(env, found.machine, *search, env.caps, 0.001, 1.0, 10.0)
    assert found.rewrites and found.loss_before == pytest.approx(before[0], rel=1e-5)
    assert found.loss_after == pytest.approx(after[0], rel=1e-5) and after[0] < before[0]
    assert after[1] > before[1] and found.candidates_scored > 0
    # each applied rewrite lowered the loss; the first one freed the m0 → m1 edge
    losses = [r.loss for r in found.rewrites]
    assert losses == sorted(losses, reverse=True) and losses[0] < before[0]
    assert found.rewrites[0].source == "m0" and "10x ≥ 50" in found.rewrites[0].before
    for t in found.machine.transitions:
        assert len(guard_atoms(t.guard)) <= 2


def test_new_atoms_read_only_the_allowed_features(car):
    env, search, _ = car
    found = search_guard_shapes(env, _velocity_switch(broken=True), 1, search, env.caps, 0.001, 1.0, 10.0,
                                max_atoms=2, guard_features=(1,))
    rewritten = found.machine.guard(found.rewrites[0].source, found.rewrites[0].target)
    old = set(guard_atoms(_velocity_switch(broken=True).guard(found.rewrites[0].source, found.rewrites[0].target)))
    assert all(a.feature == 1 for a in guard_atoms(rewritten) if a not in old)


def test_rewrites_are_kept_only_if_the_acceptance_episodes_agree(car, monkeypatch):
    env, search, accept = car
    broken = _velocity_switch(broken=True)
    kept = search_and_accept(env, broken, 1, search, accept, env.caps, 0.001, 1.0, 10.0)
    assert kept.accepted and kept.machine != broken
    assert kept.accept_loss_after < kept.accept_loss_before
    # the same search, with acceptance episodes on which the rewritten machine does worse
    real = guard_search.mean_refinement_loss

    def worse_after(env_, machine, *rest):
        loss, success = real(env_, machine, *rest)
        return (loss + 100.0, success) if machine != broken else (loss, success)

    monkeypatch.setattr(guard_search, "mean_refinement_loss", worse_after)
    refused = search_and_accept(env, broken, 1, search, accept, env.caps, 0.001, 1.0, 10.0)
    assert refused.rewrites and not refused.accepted and refused.machine == broken


def test_nothing_to_rewrite_leaves_the_machine(car):
    env, search, accept = car
    machine = _velocity_switch(broken=False)
    result = search_and_accept(env, machine, 0, search, accept, env.caps, 0.001, 1.0, 10.0)
    assert result.rewrites == () and not result.accepted and result.machine == machine
    with pytest.raises(ValueError, match="guard search rounds"):
        RefineConfig(guard_search_rounds=-1)
