"""Batched JAX executor of state-machine policies.

A :class:`StateMachine` is compiled to fixed-shape arrays (:class:`MachineArrays`), so one
jitted function serves every machine with the same number of modes, features, actions and
guard nodes: learners can change thresholds and mode actions between iterations without
recompiling. The mode is an integer in the carry; sources are ``0..K-1`` plus ``K`` for
start, targets are ``0..K-1`` plus ``K`` for end.

Guards become small expression trees stored in pre-order: node 0 is the root, every child
comes after its parent, so evaluating nodes from last to first sees children first.
``and``/``or`` nodes with more than two children are binarised.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.programs.statemachine import END, START, And, Guard, Linear, Or, StateMachine, Threshold

OP_ATOM, OP_AND, OP_OR = 0, 1, 2
NEG_INF = -jnp.inf


class MachineArrays(NamedTuple):
    """Array form of a state machine with K modes, F features, A actions, N guard nodes."""

    mode_bias: jax.Array  # (K, A)
    mode_weights: jax.Array  # (K, A, F)
    edge_exists: jax.Array  # (K+1, K+1) bool: [source, target]
    node_op: jax.Array  # (K+1, K+1, N) int
    node_left: jax.Array  # (K+1, K+1, N) int
    node_right: jax.Array  # (K+1, K+1, N) int
    atom_weights: jax.Array  # (K+1, K+1, N, F), already divided by their L2 norm
    atom_bias: jax.Array  # (K+1, K+1, N), already divided by the weights' L2 norm

    @property
    def num_modes(self) -> int:
        return self.mode_bias.shape[0]


def _flatten_guard(guard: Guard, num_features: int) -> list[tuple[int, int, int, np.ndarray, float]]:
    """Pre-order nodes (op, left, right, weights, bias) of a guard, binarising n-ary nodes."""
    nodes: list[tuple[int, int, int, np.ndarray, float]] = []

    def visit(g: Guard) -> int:
        index = len(nodes)
        nodes.append((OP_ATOM, 0, 0, np.zeros(num_features), 0.0))
        if isinstance(g, Threshold):
            w = np.zeros(num_features)
            w[g.feature] = 1.0 if g.op == ">=" else -1.0
            b = -g.threshold if g.op == ">=" else g.threshold
            nodes[index] = (OP_ATOM, 0, 0, w, b)
        elif isinstance(g, Linear):
            w = np.asarray(g.weights, dtype=float)
            norm = float(np.linalg.norm(w))
            nodes[index] = (OP_ATOM, 0, 0, w / norm, g.bias / norm)
        else:
            op = OP_AND if isinstance(g, And) else OP_OR
            children = list(g.children)
            left = visit(children[0])
            rest = children[1:]
            right = visit(rest[0] if len(rest) == 1 else type(g)(tuple(rest)))
            nodes[index] = (op, left, right, np.zeros(num_features), 0.0)
        return index

    visit(guard)
    return nodes


def atom_nodes(guard: Guard, num_features: int) -> list[int]:
    """Executor node indices of a guard's atoms, in the left-to-right order of its atoms."""
    return [i for i, node in enumerate(_flatten_guard(guard, num_features)) if node[0] == OP_ATOM]


def guard_nodes(guard: Guard) -> int:
    """Number of executor nodes a guard needs."""
    if isinstance(guard, (And, Or)):
        children = list(guard.children)
        rest = children[1:]
        right = rest[0] if len(rest) == 1 else type(guard)(tuple(rest))
        return 1 + guard_nodes(children[0]) + guard_nodes(right)
    return 1


def compile_machine(sm: StateMachine, max_nodes: int | None = None, dtype=jnp.float32) -> MachineArrays:
    """Compile a machine to arrays; ``max_nodes`` pads guards to a shared shape."""
    k, f, a = sm.num_modes, len(sm.feature_names), len(sm.action_names)
    needed = max((guard_nodes(t.guard) for t in sm.transitions), default=1)
    n = needed if max_nodes is None else max_nodes
    if n < needed:
        raise ValueError(f"max_nodes={max_nodes} but a guard needs {needed} nodes")
    mode_bias = np.array([m.bias for m in sm.modes], dtype=float)
    mode_weights = np.zeros((k, a, f))
    for i, m in enumerate(sm.modes):
        if m.weights is not None:
            mode_weights[i] = np.asarray(m.weights)
    exists = np.zeros((k + 1, k + 1), dtype=bool)
    op = np.zeros((k + 1, k + 1, n), dtype=np.int32)
    left = np.zeros_like(op)
    right = np.zeros_like(op)
    weights = np.zeros((k + 1, k + 1, n, f))
    bias = np.zeros((k + 1, k + 1, n))
    for t in sm.transitions:
        s = k if t.source == START else sm.mode_index(t.source)
        d = k if t.target == END else sm.mode_index(t.target)
        exists[s, d] = True
        for i, (o, l, r, w, b) in enumerate(_flatten_guard(t.guard, f)):
            op[s, d, i], left[s, d, i], right[s, d, i] = o, l, r
            weights[s, d, i], bias[s, d, i] = w, b
    return MachineArrays(
        jnp.asarray(mode_bias, dtype), jnp.asarray(mode_weights, dtype), jnp.asarray(exists),
        jnp.asarray(op), jnp.asarray(left), jnp.asarray(right),
        jnp.asarray(weights, dtype), jnp.asarray(bias, dtype),
    )


def _tree_value(op, left, right, weights, bias, features) -> jax.Array:
    """Value of one guard tree (nodes evaluated last to first so children come first)."""
    atoms = weights @ features + bias
    n = op.shape[0]
    values = atoms
    for i in range(n - 1, -1, -1):
        lv, rv = values[left[i]], values[right[i]]
        combined = jnp.where(op[i] == OP_AND, jnp.minimum(lv, rv), jnp.maximum(lv, rv))
        values = values.at[i].set(jnp.where(op[i] == OP_ATOM, atoms[i], combined))
    return values[0]


def guard_values(machine: MachineArrays, source: jax.Array, features: jax.Array) -> jax.Array:
    """Values of all guards leaving ``source`` (shape K+1; −inf where there is no edge)."""
    values = jax.vmap(_tree_value, in_axes=(0, 0, 0, 0, 0, None))(
        machine.node_op[source], machine.node_left[source], machine.node_right[source],
        machine.atom_weights[source], machine.atom_bias[source], features,
    )
    return jnp.where(machine.edge_exists[source], values, NEG_INF)


def mode_action(machine: MachineArrays, mode: jax.Array, features: jax.Array) -> jax.Array:
    """Action of ``mode`` at ``features`` (thesis §3.1.1: constant or affine)."""
    safe_mode = jnp.clip(mode, 0, machine.num_modes - 1)
    return machine.mode_bias[safe_mode] + machine.mode_weights[safe_mode] @ features


class PolicyCarry(NamedTuple):
    """Executor state of one policy: current mode, steps spent in it, mode entries, stopped."""

    mode: jax.Array
    steps_in_mode: jax.Array
    switches: jax.Array
    stopped: jax.Array


def initial_carry(machine: MachineArrays) -> PolicyCarry:
    k = machine.num_modes
    return PolicyCarry(jnp.asarray(k, jnp.int32), jnp.asarray(0, jnp.int32),
                       jnp.asarray(0, jnp.int32), jnp.asarray(False))


def policy_step(machine: MachineArrays, carry: PolicyCarry, features: jax.Array,
                steps_per_mode: int | jax.Array, max_switches: int | jax.Array) -> tuple[PolicyCarry, jax.Array]:
    """One control step with the semantics of :class:`nsrl.programs.interpreter.Interpreter`.

    Returns the new carry and the action; once ``stopped`` is true the action is meaningless
    and the carry no longer changes.
    """
    k = machine.num_modes
    values = guard_values(machine, carry.mode, features)
    target = jnp.argmax(values).astype(jnp.int32)  # first maximum: the fixed tie order
    best = values[target]
    at_start = carry.mode == k
    forced = (~at_start) & (carry.steps_in_mode >= steps_per_mode)
    has_edge = best > NEG_INF
    switch = has_edge & (at_start | forced | (best >= 0.0))
    mode = jnp.where(switch, target, carry.mode)
    switches = carry.switches + switch.astype(jnp.int32)
    # Entering end, exceeding the switch cap, or a start with no way out stops the policy.
    stop_now = (switch & (target == k)) | (switches > max_switches) | (at_start & ~has_edge)
    stopped = carry.stopped | stop_now
    steps = jnp.where(switch, 1, carry.steps_in_mode + 1)
    new = PolicyCarry(
        jnp.where(carry.stopped, carry.mode, mode),
        jnp.where(carry.stopped, carry.steps_in_mode, steps),
        jnp.where(carry.stopped, carry.switches, switches),
        stopped,
    )
    return new, mode_action(machine, new.mode, features)
