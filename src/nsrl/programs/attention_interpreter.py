"""A plain-Python interpreter of attention programs: the reference semantics.

It follows the definitions of thesis §3.2.2 literally — build the list ``ℓ`` of the other
agents, ``filter`` it, then ``argmax`` of ``map`` or ``random`` — one receiver at a time,
and must pick the same senders as the batched JAX executor
(:mod:`nsrl.programs.attention_executor`); a property test checks that they agree.
Ties of ``argmax`` go to the lowest sender index, as ``jnp.argmax`` does.
"""

from __future__ import annotations

from collections.abc import Sequence

from nsrl.programs.attention import AttentionProgram, Rule, draw, round_seed


def apply_rule(rule: Rule, rule_index: int, receiver: int, phi_row: Sequence[Sequence[float]],
               candidates: Sequence[bool], seed: int) -> int | None:
    """The sender rule ``rule_index`` picks for ``receiver`` (``None``: filter passed nobody).

    ``phi_row[j]`` is ``φ(x_i, r_ij)`` and ``candidates[j]`` says whether ``j`` is in ``ℓ``.
    """
    filtered = [j for j, ok in enumerate(candidates) if ok and rule.filter.holds(phi_row[j])]
    if not filtered:
        return None
    if rule.kind == "random":
        metric = {j: draw(seed, receiver, rule_index, j) for j in filtered}
    else:
        assert rule.score is not None
        metric = {j: rule.score.value(phi_row[j]) for j in filtered}
    best = filtered[0]
    for j in filtered[1:]:
        if metric[j] > metric[best]:
            best = j
    return best


def apply_rules(rules: Sequence[Rule], phi: Sequence[Sequence[Sequence[float]]],
                candidates: Sequence[Sequence[bool]], seed: int) -> list[list[int | None]]:
    """``chosen[i][k]``: the sender rule ``k`` picks for receiver ``i``, for every receiver."""
    return [[apply_rule(rule, k, i, phi[i], candidates[i], seed) for k, rule in enumerate(rules)]
            for i in range(len(phi))]


def selection(program: AttentionProgram, node: Sequence[Sequence[float]],
              edge: Sequence[Sequence[Sequence[float]]], candidates: Sequence[Sequence[bool]],
              seed: int) -> list[list[list[bool]]]:
    """``allowed[r][i][j]`` for every round, as the executor's ``program_selection``."""
    n = len(node)
    phi = [[program.features.python(node[i], edge[i][j]) for j in range(n)] for i in range(n)]
    out = []
    for r, rules in enumerate(program.rounds):
        if rules is None:
            out.append([[bool(c) for c in row] for row in candidates])
            continue
        chosen = apply_rules(rules, phi, candidates, round_seed(seed, r))
        out.append([[j in chosen[i] for j in range(n)] for i in range(n)])
    return out
