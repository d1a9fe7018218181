"""The JAX executor and the pure-Python interpreter run every machine the same way.

Random machines (1–4 modes, random feature and action sizes, guard trees of depth ≤ 3 over
threshold and linear atoms, random start/end edges, constant or affine modes) are run on
random feature sequences by both :func:`nsrl.programs.executor.policy_step` and
:class:`nsrl.programs.interpreter.Interpreter`; mode sequences, stop steps and actions must
agree.

To keep compilation to one per number of modes, the compiled arrays are zero-padded to 4
features and 3 actions before running (padding adds exact zeros to every dot product, so it
changes no result) and every guard is padded to the same node count.

The JAX side runs in float64 (``jax.enable_x64``) so both compute the same numbers. The two
still round a *linear* atom differently (the interpreter divides by the norm last, the
executor pre-normalises the weights), so steps where such a guard is within 1e-9 of zero or
of a different guard are discarded with ``assume``; threshold atoms are computed exactly
alike on both sides, so their exact ties (which the tie-break order decides) are kept.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from nsrl.programs.executor import MachineArrays, compile_machine, guard_nodes, initial_carry, policy_step
from nsrl.programs.interpreter import Interpreter
from nsrl.programs.statemachine import (
    END, START, And, Linear, Mode, Or, StateMachine, Threshold, Transition, guard_atoms,
)

STEPS = 24
MAX_NODES = 9  # executor nodes per guard; compile time grows with it, so bigger trees are skipped
MAX_FEATURES = 4
MAX_ACTIONS = 3
NO_CAP = 10**6
NEAR = 1e-9

# Features and thresholds also come from a small grid, so that guard values of exactly zero
# (the "≥ 0" boundary) and exact ties between guards are common, not measure-zero events.
values = st.floats(-3.0, 3.0, allow_nan=False, width=64) | st.sampled_from((-1.0, -0.5, 0.0, 0.5, 1.0))


def thresholds(num_features: int) -> st.SearchStrategy:
    return st.builds(Threshold, st.integers(0, num_features - 1), st.sampled_from(("<=", ">=")), values)


def linears(num_features: int) -> st.SearchStrategy:
    weights = st.lists(st.floats(-2.0, 2.0, allow_nan=False), min_size=num_features, max_size=num_features)
    nonzero = weights.filter(lambda w: max(abs(x) for x in w) > 0.1).map(tuple)
    return st.builds(Linear, nonzero, values)


def _trees(num_features: int, depth: int) -> st.SearchStrategy:
    atom = thresholds(num_features) | linears(num_features)
    if depth == 1:
        return atom
    children = st.lists(_trees(num_features, depth - 1), min_size=2, max_size=3).map(tuple)
    return atom | st.builds(And, children) | st.builds(Or, children)


def guards(num_features: int) -> st.SearchStrategy:
    """Guard trees of depth ≤ 3 with 2–3 children per and/or node, up to MAX_NODES nodes."""
    return _trees(num_features, 3).filter(lambda g: guard_nodes(g) <= MAX_NODES)


@st.composite
def machines(draw) -> StateMachine:
    num_modes = draw(st.integers(1, 4))
    num_features = draw(st.integers(1, MAX_FEATURES))
    num_actions = draw(st.integers(1, MAX_ACTIONS))
    names = tuple(f"m{i}" for i in range(num_modes))
    action = st.lists(values, min_size=num_actions, max_size=num_actions).map(tuple)
    row = st.lists(values, min_size=num_features, max_size=num_features).map(tuple)
    modes = []
    for name in names:
        affine = draw(st.booleans())
        weights = tuple(draw(row) for _ in range(num_actions)) if affine else None
        modes.append(Mode(name, draw(action), weights))
    edges = []
    for source in (START,) + names:
        for target in names + (END,):
            if source == target or (source == START and target == END):
                continue
            if draw(st.booleans()):
                edges.append(Transition(source, target, draw(guards(num_features))))
    if not any(e.source == START for e in edges):
        edges.append(Transition(START, draw(st.sampled_from(names)), draw(guards(num_features))))
    order = draw(st.permutations(edges))  # the file order must not matter
    return StateMachine(tuple(modes), tuple(order), tuple(f"f{i}" for i in range(num_features)),
                        tuple(f"a{j}" for j in range(num_actions)))


def _has_linear(guard) -> bool:
    return any(isinstance(a, Linear) for a in guard_atoms(guard))


def _assume_no_rounding_sensitive_choice(machine: StateMachine, mode: str, features: list[float]) -> None:
    edges = machine.outgoing(mode)
    vals = [e.guard.value(features) for e in edges]
    for i, (edge, v) in enumerate(zip(edges, vals)):
        if _has_linear(edge.guard):
            assume(abs(v) > NEAR)
            for other, w in zip(edges[i + 1:], vals[i + 1:]):
                assume(other.guard == edge.guard or abs(v - w) > NEAR)


def _interpret(machine, features, steps_per_mode, max_switches):
    """Mode indices and actions until the interpreter stops, and the step it stopped at."""
    policy = Interpreter(machine, steps_per_mode=steps_per_mode, max_switches=max_switches)
    modes, actions, stop = [], [], None
    for t, row in enumerate(features):
        row = [float(x) for x in row]
        _assume_no_rounding_sensitive_choice(machine, policy.mode, row)
        action = policy.act(row)
        if action is None:
            stop = t
            break
        modes.append(machine.mode_index(policy.mode))
        actions.append(action)
    return modes, actions, stop


def _padded(compiled: MachineArrays) -> MachineArrays:
    """The same machine over MAX_FEATURES features and MAX_ACTIONS actions (zeros added)."""
    extra_f = MAX_FEATURES - compiled.atom_weights.shape[-1]
    extra_a = MAX_ACTIONS - compiled.mode_bias.shape[-1]
    # NumPy, not jnp: eager jnp.pad would compile once per pad width.
    return compiled._replace(
        mode_bias=np.pad(np.asarray(compiled.mode_bias), ((0, 0), (0, extra_a))),
        mode_weights=np.pad(np.asarray(compiled.mode_weights), ((0, 0), (0, extra_a), (0, extra_f))),
        atom_weights=np.pad(np.asarray(compiled.atom_weights), ((0, 0), (0, 0), (0, 0), (0, extra_f))),
    )


@pytest.fixture(scope="module")
def run_jax():
    """Jitted scan of ``policy_step`` over a feature sequence (float64)."""

    @jax.jit
    def run(arrays, features, steps_per_mode, max_switches):
        def body(carry, row):
            carry, action = policy_step(arrays, carry, row, steps_per_mode, max_switches)
            return carry, (carry.mode, carry.stopped, action)

        return jax.lax.scan(body, initial_carry(arrays), features)[1]

    def call(machine, features, steps_per_mode, max_switches):
        features = np.asarray(features, np.float64)
        padded_features = np.pad(features, ((0, 0), (0, MAX_FEATURES - features.shape[1])))
        with jax.enable_x64(True):
            arrays = _padded(compile_machine(machine, max_nodes=MAX_NODES, dtype=jnp.float64))
            modes, stopped, actions = run(arrays, padded_features, np.int64(steps_per_mode or NO_CAP),
                                          np.int64(NO_CAP if max_switches is None else max_switches))
        stopped = np.asarray(stopped)
        stop = int(np.argmax(stopped)) if stopped.any() else None
        end = STEPS if stop is None else stop
        actions = np.asarray(actions)[:end, : len(machine.action_names)]
        return list(np.asarray(modes)[:end]), actions, stop

    return call


def _agree(machine, features, steps_per_mode, max_switches, run_jax):
    ref_modes, ref_actions, ref_stop = _interpret(machine, features, steps_per_mode, max_switches)
    jax_modes, jax_actions, jax_stop = run_jax(machine, features, steps_per_mode, max_switches)
    assert jax_stop == ref_stop
    assert [int(m) for m in jax_modes] == ref_modes
    if ref_actions:
        np.testing.assert_allclose(jax_actions, np.array(ref_actions), rtol=1e-9, atol=1e-9)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(machine=machines(), data=st.data(),
       steps_per_mode=st.none() | st.integers(1, 6), max_switches=st.none() | st.integers(0, 8))
def test_executor_matches_interpreter(run_jax, machine, data, steps_per_mode, max_switches):
    features = data.draw(arrays(np.float64, (STEPS, len(machine.feature_names)), elements=values))
    _agree(machine, features.tolist(), steps_per_mode, max_switches, run_jax)


def _two_mode_loop() -> StateMachine:
    never = Threshold(0, ">=", 100.0)  # guards that never hold: only forcing switches
    return StateMachine(
        (Mode("a", (1.0,)), Mode("b", (-1.0,))),
        (Transition(START, "a", Threshold(0, ">=", -100.0)),
         Transition("a", "b", never), Transition("b", "a", never)),
        ("x",), ("u",),
    )


def test_steps_per_mode_forces_switches(run_jax):
    features = [[0.0]] * STEPS
    modes, actions, stop = _interpret(_two_mode_loop(), features, steps_per_mode=3, max_switches=None)
    assert stop is None
    assert modes == ([0] * 3 + [1] * 3) * 4
    assert [a[0] for a in actions] == ([1.0] * 3 + [-1.0] * 3) * 4
    _agree(_two_mode_loop(), features, 3, None, run_jax)


def test_without_a_cap_a_mode_never_times_out(run_jax):
    modes, _, stop = _interpret(_two_mode_loop(), [[0.0]] * STEPS, steps_per_mode=None, max_switches=None)
    assert stop is None and modes == [0] * STEPS
    _agree(_two_mode_loop(), [[0.0]] * STEPS, None, None, run_jax)


def test_max_switches_stops_the_policy(run_jax):
    # Entries: a at step 0, b at 3, a at 6; the 4th entry (step 9) exceeds the cap of 3.
    modes, _, stop = _interpret(_two_mode_loop(), [[0.0]] * STEPS, steps_per_mode=3, max_switches=3)
    assert stop == 9 and modes == [0] * 3 + [1] * 3 + [0] * 3
    _agree(_two_mode_loop(), [[0.0]] * STEPS, 3, 3, run_jax)


def test_tie_goes_to_the_lower_numbered_target(run_jax):
    same = Threshold(0, ">=", 0.0)
    machine = StateMachine(
        (Mode("a", (0.0,)), Mode("b", (1.0,)), Mode("c", (2.0,))),
        (Transition(START, "c", same), Transition(START, "b", same)),  # file order c, b
        ("x",), ("u",),
    )
    modes, _, _ = _interpret(machine, [[0.0]] * STEPS, None, None)
    assert modes[0] == 1  # b, although c is listed first and both values are exactly 0
    _agree(machine, [[0.0]] * STEPS, None, None, run_jax)


def test_a_guard_value_of_exactly_zero_switches(run_jax):
    machine = StateMachine(
        (Mode("a", (0.0,)), Mode("b", (1.0,))),
        (Transition(START, "a", Threshold(0, "<=", 100.0)), Transition("a", "b", Threshold(0, ">=", 0.5))),
        ("x",), ("u",),
    )
    features = [[0.0], [0.25], [0.5]] + [[0.0]] * (STEPS - 3)
    modes, _, _ = _interpret(machine, features, None, None)
    assert modes[:4] == [0, 0, 1, 1]
    _agree(machine, features, None, None, run_jax)


def test_entering_end_stops_before_acting(run_jax):
    machine = StateMachine(
        (Mode("a", (3.0,)),),
        (Transition(START, "a", Threshold(0, ">=", -100.0)), Transition("a", END, Threshold(0, ">=", 1.0))),
        ("x",), ("u",),
    )
    features = [[0.0]] * 5 + [[2.0]] * (STEPS - 5)
    modes, _, stop = _interpret(machine, features, None, None)
    assert stop == 5 and modes == [0] * 5
    _agree(machine, features, None, None, run_jax)
