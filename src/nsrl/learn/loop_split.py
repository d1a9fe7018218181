"""Loop splitting: a learned two-mode loop, unrolled once and split in two by a feature.

Some test distributions vary a constant of the episode that the policy cannot sense. On
QuadPO it is the forward speed ``vx`` (2 ± 0.04): the copter sees only its position, so the
period of a climb/descend loop is fixed in time while the tunnel's period is fixed in x, and
the two drift apart over the 120 test segments (BENCHMARKS.md, issue 4, session 21). No
setting of a single loop's parameters covers the whole speed range. But the first pass
through the loop *reveals* the constant: where the copter is when its first descent ends
depends on ``vx``. A machine that reads the position once, at that moment, and then runs one
of two loops, each tuned to its half of the range, does not drift.

This step builds that machine from a learned one whose modes hold one loop ``e ⇄ o`` (``e``
the loop mode that episodes enter first) and tunes it on training episodes:

* the loop is **unrolled once**: copies ``e_first`` and ``o_first`` take every edge into the
  loop from outside (the start edges included) and run the first pass;
* ``o_first``'s closing edge, guard ``g``, is **split**: to ``e_lo`` if ``g ∧ f ≤ c``, to
  ``e_hi`` if ``g ∧ f ≥ c``, into two copies of the loop, ``e_lo ⇄ o_lo`` and
  ``e_hi ⇄ o_hi``, each with the loop's own edges (those to ``end`` and to other modes too);
* ``c`` starts at the median of feature ``f`` where the first pass ends, over training
  episodes run with the learned machine, so that half the episodes take each loop;
* the cross-entropy search of :mod:`nsrl.learn.refine` then tunes the parameters **block by
  block**, for ``rounds`` rounds: the ``lo`` loop's mode actions and thresholds, the ``hi``
  loop's, the first pass', and the split's ``c``. The copies start equal, so a joint search
  finds no direction that separates them; one block at a time, each loop is tuned to the
  episodes the split sends it. Tied parameters (``c`` in both split atoms, ``g``'s
  thresholds in both split edges) move together.

Every feature is tried as ``f`` (or those of ``features``), except the one a single-atom
closing guard reads: it sits at the guard's threshold where the first pass ends. The best split machine replaces
the learned one only if it lowers the refinement score (task loss plus a failure cost per
failed episode, :func:`nsrl.learn.refine.machine_loss`) on the separate acceptance episodes
without losing a success there, the rule refinement applies. The structure stays readable:
"climb/descend once, then by where you are, run the slow or the fast loop". Reads only
training episodes.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs.base import Env, EvalCaps, Params
from nsrl.learn.refine import (RefineConfig, RefinementLosses, cross_entropy, initial_spread, parameter_layout,
                               with_parameters)
from nsrl.programs.executor import compile_machine
from nsrl.programs.statemachine import And, Guard, StateMachine, Threshold, Transition, guard_atoms
from nsrl.rollout import record_rollout

#: training episodes recorded to find the loop's entry mode and the split's median
PROBE_ROLLOUTS = 200
#: fewest recorded episodes whose first pass must end for a split to be tried
MIN_RETURNS = 20


@dataclass(frozen=True)
class LoopSplitResult:
    """What loop splitting did: the kept machine and the scores behind the decision."""

    machine: StateMachine  #: the split machine if accepted, else the input machine
    accepted: bool
    feature: str | None  #: the split's feature (of the best split tried), ``None`` if none was
    threshold: float | None  #: its threshold ``c`` after tuning
    loss_before: float  #: refinement score on the acceptance episodes, before and after
    loss_after: float
    success_before: float
    success_after: float
    reason: str  #: why no split was tried or kept, or ``"accepted"``

    def to_dict(self) -> dict:
        return {"accepted": self.accepted, "feature": self.feature, "threshold": self.threshold,
                "loss_before": self.loss_before, "loss_after": self.loss_after,
                "success_before": self.success_before, "success_after": self.success_after, "reason": self.reason}


def find_loop(machine: StateMachine) -> tuple[str, str] | None:
    """The two modes of the machine's only two-mode loop (edges both ways), or ``None`` when
    it has no such loop or more than one."""
    edges = {(t.source, t.target) for t in machine.transitions}
    loops = [(a, b) for i, a in enumerate(machine.mode_names) for b in machine.mode_names[i + 1:]
             if (a, b) in edges and (b, a) in edges]
    return loops[0] if len(loops) == 1 else None


def split_loop(machine: StateMachine, entry: str, other: str, feature: int, threshold: float) -> StateMachine:
    """``machine`` with its loop ``entry ⇄ other`` unrolled once and split on ``feature`` at
    ``threshold`` (module docstring). New modes follow the machine's other modes, in the order
    ``entry_first, other_first, entry_lo, other_lo, entry_hi, other_hi``."""
    loop = (entry, other)
    copies = ("first", "lo", "hi")
    name = {(m, c): f"{m}_{c}" for m in loop for c in copies}
    taken = set(machine.mode_names) - set(loop)
    if any(n in taken for n in name.values()):
        raise ValueError(f"loop split: the machine already has a mode named like {sorted(name.values())}")
    by_name = {m.name: m for m in machine.modes}
    modes = tuple(m for m in machine.modes if m.name not in loop) + tuple(
        replace(by_name[m], name=name[(m, c)]) for c in copies for m in loop)
    low = Threshold(feature, "<=", float(threshold))
    high = Threshold(feature, ">=", float(threshold))
    transitions: list[Transition] = []
    for t in machine.transitions:
        if t.source not in loop:  # into the loop from outside: the first pass
            target = name[(t.target, "first")] if t.target in loop else t.target
            transitions.append(replace(t, target=target))
        elif t.source == other and t.target == entry:  # the closing edge: split after the first pass
            transitions.append(Transition(name[(other, "first")], name[(entry, "lo")], And((t.guard, low))))
            transitions.append(Transition(name[(other, "first")], name[(entry, "hi")], And((t.guard, high))))
            transitions.extend(replace(t, source=name[(other, c)], target=name[(entry, c)]) for c in ("lo", "hi"))
        else:  # the loop's other edges, in every copy
            for c in copies:
                target = name[(t.target, c)] if t.target in loop else t.target
                transitions.append(replace(t, source=name[(t.source, c)], target=target))
    return replace(machine, modes=modes, transitions=tuple(transitions))


def _first_pass(env: Env, machine: StateMachine, loop: tuple[str, str], params: Params, inits: jax.Array,
                caps: EvalCaps) -> tuple[str | None, np.ndarray]:
    """The loop mode most episodes enter first, and the features where each recorded episode
    first returns to it (rows; episodes that never return are left out)."""
    count = min(PROBE_ROLLOUTS, int(inits.shape[0]))
    steps = min(int(caps.max_steps), 4000)
    record = jax.vmap(lambda p, x: record_rollout(env, compile_machine(machine), p, x, caps, steps))
    sub = jax.tree_util.tree_map(lambda a: a[:count], params)
    traj = record(sub, inits[:count])
    modes, lengths = np.asarray(traj.modes), np.asarray(traj.length)
    index = [machine.mode_index(m) for m in loop]
    firsts = []
    for row, n in zip(modes, lengths):
        inside = np.flatnonzero(np.isin(row[:n], index))
        if inside.size:
            firsts.append(int(row[inside[0]]))
    if not firsts:
        return None, np.zeros((0, len(machine.feature_names)))
    entry_index = Counter(firsts).most_common(1)[0][0]
    other_index = index[1] if entry_index == index[0] else index[0]
    episodes, steps_back = [], []
    for i, (row, n) in enumerate(zip(modes, lengths)):
        seq = row[:n]
        back = np.flatnonzero((seq[1:] == entry_index) & (seq[:-1] == other_index))
        if back.size:  # the step whose mode is the entry mode again; its state decided the switch
            episodes.append(i)
            steps_back.append(int(back[0]) + 1)
    if not episodes:
        return machine.mode_names[entry_index], np.zeros((0, len(machine.feature_names)))
    chosen = np.asarray(episodes)
    states = np.asarray(traj.states)[chosen, np.asarray(steps_back)]
    at_return = jax.vmap(env.features)(jnp.asarray(states), jax.tree_util.tree_map(lambda a: a[chosen], sub))
    return machine.mode_names[entry_index], np.asarray(at_return)


def _split_features(closing: Guard, num_features: int) -> tuple[int, ...]:
    """The features a split may read. Where the first pass ends, a closing guard of one atom
    ``f ⋚ t`` has just fired, so ``f`` sits at ``t`` in every episode (QuadPO's ``y ≤ 3.16``)
    and cannot tell episodes apart: it is left out. With an And or an Or no single feature is
    pinned, and all may be read."""
    if isinstance(closing, Threshold):
        return tuple(f for f in range(num_features) if f != closing.feature) or (closing.feature,)
    return tuple(range(num_features))


def _blocks(machine: StateMachine, entry: str, other: str) -> tuple[list[np.ndarray], tuple[tuple[int, ...], ...]]:
    """Parameter masks of the blocks (lo loop, hi loop, first pass, split threshold) and the
    groups of tied parameters, in the layout of :func:`nsrl.learn.refine.parameter_layout`."""
    layout = parameter_layout(machine)
    num_actions = len(machine.action_names)
    owner: list[str] = [m.name for m in machine.modes for _ in range(num_actions)]
    split_atom: list[int] = []  # position of each atom within its guard; -1 for non-split edges
    first_back = f"{other}_first"
    for t in machine.transitions:
        atoms = guard_atoms(t.guard)
        owner.extend([t.source] * len(atoms))
        split = t.source == first_back and t.target in (f"{entry}_lo", f"{entry}_hi")
        split_atom.extend(range(len(atoms)) if split else [-1] * len(atoms))
    split_atom = [-1] * layout.num_actions + split_atom
    owner_arr = np.asarray(owner)
    atoms_at = np.asarray(split_atom)
    last = atoms_at.max()
    masks = [np.isin(owner_arr, [f"{entry}_{c}", f"{other}_{c}"]) & (atoms_at < 0) for c in ("lo", "hi")]
    masks.append(np.isin(owner_arr, [f"{entry}_first", first_back]) & ((atoms_at < 0) | (atoms_at < last)))
    masks.append(atoms_at == last)
    # the split edges' atoms in matching positions share a value (g's thresholds and c)
    ties = tuple(tuple(int(i) for i in np.flatnonzero(atoms_at == k)) for k in range(last + 1))
    return masks, tuple(g for g in ties if len(g) > 1)


def split_and_tune(env: Env, machine: StateMachine, cfg: RefineConfig, key: jax.Array,
                   time_weight: float, objective_weight: float, search: tuple[Params, jax.Array],
                   accept: tuple[Params, jax.Array], caps: EvalCaps,
                   features: tuple[int, ...] | None = None) -> LoopSplitResult:
    """Try a loop split on every allowed feature (``features``: indices, ``None``: all but
    the one a single-atom closing guard reads), tune
    each for ``cfg.loop_split_rounds`` rounds of ``cfg.loop_split_generations`` generations per
    block on ``search``, and keep the best if the ``accept`` episodes prefer it to ``machine``
    (module docstring)."""
    rounds = cfg.loop_split_rounds
    base_layout = parameter_layout(machine)
    base_losses = RefinementLosses(env, machine, base_layout, caps, time_weight, objective_weight, cfg.failure_cost)
    loss0, success0 = (float(np.asarray(v)[0]) for v in
                       base_losses(jnp.asarray(base_layout.initial[None], base_losses.dtype), *accept))

    def unchanged(reason: str, feature: str | None = None, threshold: float | None = None) -> LoopSplitResult:
        return LoopSplitResult(machine, False, feature, threshold, loss0, loss0, success0, success0, reason)

    loop = find_loop(machine)
    if loop is None:
        return unchanged("the machine has no single two-mode loop")
    entry, returns = _first_pass(env, machine, loop, *search, caps)
    if entry is None or len(returns) < MIN_RETURNS:
        return unchanged(f"only {len(returns)} of the probed episodes end a first pass through the loop")
    other = loop[1] if entry == loop[0] else loop[0]
    if features is None:
        features = _split_features(machine.guard(other, entry), len(machine.feature_names))
    best: tuple[float, float, StateMachine, int, float] | None = None
    for f in features:
        split = split_loop(machine, entry, other, f, float(np.median(returns[:, f])))
        layout = parameter_layout(split)
        losses = RefinementLosses(env, split, layout, caps, time_weight, objective_weight, cfg.failure_cost)
        masks, ties = _blocks(split, entry, other)
        std = initial_spread(layout, cfg)
        vector = layout.initial.copy()
        block_cfg = replace(cfg, generations=cfg.loop_split_generations)
        for r in range(rounds):
            for b, mask in enumerate(masks):
                block_key = jax.random.fold_in(jax.random.fold_in(key, 100 * f + r), b)
                vector, _ = cross_entropy(losses, layout, vector, std * mask, block_cfg, block_key, search, ties)
        loss, success = (float(np.asarray(v)[0]) for v in losses(jnp.asarray(vector[None], losses.dtype), *accept))
        tuned = with_parameters(split, vector)
        c = float(guard_atoms(tuned.guard(f"{other}_first", f"{entry}_hi"))[-1].threshold)
        if best is None or loss < best[0]:
            best = (loss, success, tuned, f, c)
    assert best is not None
    loss, success, tuned, f, c = best
    name = machine.feature_names[f]
    if loss < loss0 - 1e-9 and success >= success0:
        return LoopSplitResult(tuned, True, name, c, loss0, loss, success0, success, "accepted")
    return LoopSplitResult(machine, False, name, c, loss0, loss, success0, success,
                           "the best split did not lower the score without losing a success")


