"""Batched JAX execution of attention programs (thesis §3.2.2).

A round's rules become a :class:`RuleArrays` pytree of fixed shape — ``K`` rules, each
with a kind flag, a filter operator, two condition vectors and a score vector (unused
parts are zero) — so that programs can be ``vmap``-ed over (the synthesis evaluates many
candidate programs at once) and passed to jitted functions as data without recompiling.

:func:`select_senders` runs one round for every receiver at once and returns the chosen
sender of every rule (``-1``: the rule's filter passed nobody) and the ``(N, N)`` Boolean
selection ``j ∈ P(x_i, r_i)``. :func:`features` is the feature map ``φ`` of
:class:`~nsrl.programs.attention.FeatureMap` on whole observation arrays. Random rules use
the counter-based draws of :func:`nsrl.programs.attention.draw`, reimplemented here on
``uint32`` arrays, so this executor and the plain-Python interpreter pick the same senders.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.programs.attention import (
    FILTER_OPS,
    AttentionProgram,
    FeatureMap,
    Filter,
    LinearForm,
    Rule,
)

Array = jax.Array


class RuleArrays(NamedTuple):
    """The ``K`` rules of one round as arrays (last entry of every vector: the bias)."""

    random: Array  # (K,) bool: random(filter(B, ℓ)) rather than argmax(map(F, filter(B, ℓ)))
    op: Array  # (K,) int32: 0 single, 1 and, 2 or
    conditions: Array  # (K, 2, d + 1)
    score: Array  # (K, d + 1)


def rules_to_arrays(rules: tuple[Rule, ...], dim: int) -> RuleArrays:
    """The array form of one round's rules."""
    k = len(rules)
    conditions = np.zeros((k, 2, dim + 1), np.float32)
    score = np.zeros((k, dim + 1), np.float32)
    for n, rule in enumerate(rules):
        for c, form in enumerate(rule.filter.conditions):
            conditions[n, c, :dim] = form.weights
            conditions[n, c, dim] = form.bias
        if rule.score is not None:
            score[n, :dim] = rule.score.weights
            score[n, dim] = rule.score.bias
    return RuleArrays(jnp.array([r.kind == "random" for r in rules]),
                      jnp.array([FILTER_OPS.index(r.filter.op) for r in rules], jnp.int32),
                      jnp.asarray(conditions), jnp.asarray(score))


def arrays_to_rules(arrays: RuleArrays) -> tuple[Rule, ...]:
    """The rules of an array form (conditions an operator does not use are dropped)."""
    random = np.asarray(arrays.random)
    op = np.asarray(arrays.op)
    conditions = np.asarray(arrays.conditions, np.float64)
    score = np.asarray(arrays.score, np.float64)

    def form(v: np.ndarray) -> LinearForm:
        return LinearForm(tuple(float(w) for w in v[:-1]), float(v[-1]))

    rules = []
    for n in range(random.shape[0]):
        name = FILTER_OPS[int(op[n])]
        conds = tuple(form(conditions[n, c]) for c in range(1 if name == "single" else 2))
        if random[n]:
            rules.append(Rule("random", Filter(name, conds)))
        else:
            rules.append(Rule("argmax", Filter(name, conds), form(score[n])))
    return tuple(rules)


def program_arrays(program: AttentionProgram) -> tuple[RuleArrays | None, ...]:
    """One :class:`RuleArrays` per round (``None`` where the round keeps soft attention)."""
    return tuple(None if r is None else rules_to_arrays(r, program.features.dim) for r in program.rounds)


# ------------------------------------------------------------------------------- features
def features(feature_map: FeatureMap, node: Array, edge: Array) -> Array:
    """``φ`` for every (receiver i, sender j): ``node (N, 2m)``, ``edge (N, N, 2)`` → ``(N, N, d)``."""
    n = edge.shape[0]
    own = node.reshape(n, -1, 2)  # (N, m, 2)
    vectors = jnp.concatenate([jnp.broadcast_to(own[:, None], (n, n, *own.shape[1:])), edge[:, :, None, :]],
                              axis=2)  # (N, N, m + 1, 2)
    x, y = vectors[..., 0], vectors[..., 1]
    norm = jnp.sqrt(x * x + y * y)
    polar = jnp.stack([x / feature_map.scale, y / feature_map.scale, norm / feature_map.norm_scale,
                       jnp.arctan2(y, x) / math.pi], axis=-1)  # (N, N, m + 1, 4)
    phi = polar.reshape(n, n, -1)
    if feature_map.kind == "quadratic":
        s, o = vectors[:, :, 0], vectors[:, :, -1]
        s2 = feature_map.scale * feature_map.scale
        quad = jnp.stack([s[..., 0] * o[..., 0], s[..., 0] * o[..., 1],
                          s[..., 1] * o[..., 0], s[..., 1] * o[..., 1]], axis=-1) / s2
        phi = jnp.concatenate([phi, quad], axis=-1)
    return phi


# ----------------------------------------------------------------------------- randomness
def _mix32(h: Array) -> Array:
    h = h ^ (h >> 16)
    h = h * jnp.uint32(0x85EBCA6B)
    h = h ^ (h >> 13)
    h = h * jnp.uint32(0xC2B2AE35)
    return h ^ (h >> 16)


def draws(seed: Array, receivers: int, rules: int, senders: int) -> Array:
    """``(K, N, N)`` array of :func:`nsrl.programs.attention.draw` for one seed."""
    h = _mix32(jnp.asarray(seed, jnp.uint32) ^ jnp.uint32(0x9E3779B9))
    i = jnp.arange(receivers, dtype=jnp.uint32)[None, :, None]
    k = jnp.arange(rules, dtype=jnp.uint32)[:, None, None]
    j = jnp.arange(senders, dtype=jnp.uint32)[None, None, :]
    h = _mix32(_mix32(_mix32(h ^ i) ^ k) ^ j)
    return (h >> 8).astype(jnp.float32) * jnp.float32(2.0 ** -24)


def round_seed(seed: Array, round_index: int) -> Array:
    """:func:`nsrl.programs.attention.round_seed` on a ``uint32`` array."""
    salt = jnp.uint32(((round_index * 0x9E3779B9) & 0xFFFFFFFF) ^ 0x7F4A7C15)
    return _mix32(jnp.asarray(seed, jnp.uint32) ^ salt)


# ------------------------------------------------------------------------------ execution
def rule_filters(arrays: RuleArrays, phi: Array, candidates: Array) -> Array:
    """``(K, N, N)``: whether sender j passes rule k's filter for receiver i (and is a candidate)."""
    values = jnp.einsum("ijd,kcd->kcij", phi, arrays.conditions[..., :-1]) + arrays.conditions[..., -1][..., None, None]
    first, second = values[:, 0] >= 0, values[:, 1] >= 0
    op = arrays.op[:, None, None]
    passed = jnp.where(op == 0, first, jnp.where(op == 1, first & second, first | second))
    return passed & candidates[None]


def rule_scores(arrays: RuleArrays, phi: Array) -> Array:
    """``(K, N, N)`` map scores ``F(φ_ij)`` of every rule."""
    return jnp.einsum("ijd,kd->kij", phi, arrays.score[:, :-1]) + arrays.score[:, -1][:, None, None]


def select_senders(arrays: RuleArrays, phi: Array, candidates: Array, seed: Array) -> tuple[Array, Array]:
    """Run one round for every receiver.

    ``phi`` is ``(N, N, d)``, ``candidates`` the ``(N, N)`` list ``ℓ`` of each receiver
    (real agents, no self, working links), ``seed`` the round's ``uint32`` seed. Returns the
    chosen senders ``(N, K)`` (``-1`` for none) and the selection ``(N, N)``.
    """
    k = arrays.random.shape[0]
    n = phi.shape[0]
    return select_from_draws(arrays, phi, candidates, draws(seed, n, k, n))


def select_from_draws(arrays: RuleArrays, phi: Array, candidates: Array, uniform: Array) -> tuple[Array, Array]:
    """:func:`select_senders` given the ``(K, N, N)`` draws of the round's seed."""
    n = phi.shape[0]
    passed = rule_filters(arrays, phi, candidates)
    metric = jnp.where(arrays.random[:, None, None], uniform, rule_scores(arrays, phi))
    ranked = jnp.where(passed, metric, -jnp.inf)
    chosen = jnp.where(jnp.any(passed, axis=-1), jnp.argmax(ranked, axis=-1), -1).T  # (N, K)
    selection = jnp.any(chosen[:, :, None] == jnp.arange(n)[None, None, :], axis=1)
    return chosen.astype(jnp.int32), selection


def program_selection(rounds: tuple[RuleArrays | None, ...], feature_map: FeatureMap, node: Array,
                      edge: Array, candidates: Array, seed: Array) -> Array:
    """``(R, N, N)`` allowed senders per round: a program's selection, or ``candidates``."""
    phi = features(feature_map, node, edge)
    out = []
    for r, arrays in enumerate(rounds):
        if arrays is None:
            out.append(candidates)
        else:
            out.append(select_senders(arrays, phi, candidates, round_seed(seed, r))[1])
    return jnp.stack(out)
