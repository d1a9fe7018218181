"""Algorithm 1 recovers planted switching conditions (thesis §5.5.6)."""

import numpy as np

from nsrl.learn.guards import fit_start_transition, fit_transition
from nsrl.programs.statemachine import And, Threshold


def _segments(rng, n, planted, length=60, extension=20, n_feat=3):
    """Random-walk features; each positive segment ends the first time ``planted`` holds."""
    windows, steps = [], []
    for _ in range(n):
        while True:
            x = np.cumsum(rng.normal(0, 0.1, (length + extension, n_feat)), axis=0) + rng.normal(0, 0.5, n_feat)
            hits = np.nonzero(planted(x))[0]
            if len(hits) and 3 <= hits[0] < length:
                break
        windows.append(x)
        steps.append(hits[0] + 1)
    window = np.stack(windows)
    valid = np.ones(window.shape[:2], bool)
    for i, t in enumerate(steps):
        valid[i, t + extension:] = False
    return window, valid, np.array(steps)


def test_recovers_a_planted_feature_and_threshold():
    rng = np.random.default_rng(1)
    window, valid, steps = _segments(rng, 40, lambda x: x[:, 1] >= 0.8)
    fit = fit_transition(window, valid, steps, np.ones(40), np.zeros(40), max_atoms=1, extension=20)
    guard = fit.guard.to_guard()
    assert isinstance(guard, Threshold)
    assert guard.feature == 1 and guard.op == ">="
    assert abs(guard.threshold - 0.8) < 0.1
    assert fit.positive_mass == 40


def test_negative_examples_push_the_guard_away():
    rng = np.random.default_rng(2)
    window, valid, steps = _segments(rng, 30, lambda x: x[:, 0] <= -0.6)
    # Negatives: segments that must not switch; they stay above -0.3 on feature 0.
    neg = np.abs(np.cumsum(rng.normal(0, 0.05, (20, window.shape[1], 3)), axis=1)) - 0.2
    all_w = np.concatenate([window, neg])
    all_valid = np.concatenate([valid, np.ones(neg.shape[:2], bool)])
    all_steps = np.concatenate([steps, np.full(20, window.shape[1] - 20)])
    pos_w = np.concatenate([np.ones(30), np.zeros(20)])
    neg_w = 1.0 - pos_w
    guard = fit_transition(all_w, all_valid, all_steps, pos_w, neg_w, 1, 20).guard.to_guard()
    assert guard.feature == 0 and guard.op == "<=" and guard.threshold < -0.25


def test_depth_two_recovers_a_conjunction():
    rng = np.random.default_rng(3)
    planted = lambda x: (x[:, 0] >= 0.5) & (x[:, 2] <= -0.3)
    window, valid, steps = _segments(rng, 60, planted, length=120)
    guard = fit_transition(window, valid, steps, np.ones(60), np.zeros(60), 2, 20).guard.to_guard()
    assert isinstance(guard, And)
    atoms = {(a.feature, a.op) for a in guard.children}
    assert atoms == {(0, ">="), (2, "<=")}


def test_start_transition_separates_initial_states():
    x = np.array([[0.0, 1.0], [0.1, 1.2], [0.0, -1.0], [0.2, -1.1]])
    fit = fit_start_transition(x, np.array([1.0, 1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0, 1.0]))
    g = fit.guard.to_guard()
    assert g.feature == 1 and g.op == ">="
    assert all(g.value(list(r)) > 0 for r in x[:2]) and all(g.value(list(r)) < 0 for r in x[2:])


def test_guards_read_only_the_allowed_features():
    rng = np.random.default_rng(1)
    window, valid, steps = _segments(rng, 40, lambda x: x[:, 1] >= 0.8)
    # Feature 1 decides the switch; barred from it, the fit uses another feature.
    fit = fit_transition(window, valid, steps, np.ones(40), np.zeros(40), max_atoms=2, extension=20,
                         features=(0, 2))
    atoms = [a for path in fit.guard.paths for a in path]
    assert atoms and {a.feature for a in atoms} <= {0, 2}
    free = fit_transition(window, valid, steps, np.ones(40), np.zeros(40), max_atoms=2, extension=20)
    assert fit.cost > free.cost  # the planted condition is out of reach
    first = np.stack([rng.normal(0, 1, 30), rng.normal(0, 1, 30)], axis=1)
    pos = (first[:, 0] > 0).astype(float)
    start = fit_start_transition(first, pos, 1 - pos, features=(1,))
    assert start.guard.paths[0][0].feature == 1
    assert fit_start_transition(first, pos, 1 - pos).guard.paths[0][0].feature == 0
