"""Guard-shape search: each switching condition's atoms chosen on the closed-loop loss.

Algorithm 1 (thesis §5.5, eq. 5.13) builds a guard greedily from the teachers' segments: the
atom that best imitates where the teachers switched, then the best And / Or with a second
atom given the first. An atom that never decides a teacher's switch is never added, even
where the student's own rollouts need it: on the quad, the guard out of the descent reads
the floor ahead (``dx_floor ≤ 4.95``), and a floor-clearance atom ``5dy_floor ≤ c`` rescues
the training episodes where the copter sinks too close to the floor before it sees one
ahead (BENCHMARKS.md, issue 4, session 19). Refinement (:mod:`nsrl.learn.refine`) moves
thresholds but keeps every guard's shape, so it cannot add that atom.

This step searches the shapes, within the student's own grammar (at most ``max_atoms``
axis-aligned atoms on the allowed guard features, depth ≤ 2), on the same score refinement
minimizes: the mean task loss (eq. 5.9) plus a failure cost per failed episode, measured on
training episodes. Best first, like edge pruning: each round scores every rewrite of a single
guard and applies the best one if it lowers the mean loss without losing a success. The
rewrites of a guard with atoms ``A`` are

* one atom alone: an atom of ``A`` (dropping the others) or a new atom;
* ``kept ∧ other`` and ``kept ∨ other`` for ``kept`` in ``A`` and ``other`` a new atom or
  another atom of ``A`` (this covers flipping an And to an Or and swapping one atom).

A new atom is ``f ≤ c`` or ``f ≥ c`` with ``c`` a quantile of ``f`` over the states the current
machine visits in the guard's source mode in its successful rollouts (the initial states, for
start guards), the extremes included, so each candidate threshold fires somewhere in those
rollouts or just beyond them; refinement then tunes it. Linear atoms are left as they are.

A rewrite changes the machine more than a threshold does and may help on about one episode in
a hundred, so the search episodes are a larger draw than refinement's
(``RefineConfig.guard_search_episodes``, 1000). Screening every rewrite on 200 of them and
scoring only the best 16 on all 1000 missed the quad's rewrite. Reads only training episodes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs.base import Env, EvalCaps, Params
from nsrl.learn.refine import machine_loss, mean_refinement_loss
from nsrl.programs.executor import MachineArrays, compile_machine, guard_nodes
from nsrl.programs.statemachine import (START, And, Guard, Linear, Or, StateMachine, Threshold, Transition,
                                        guard_atoms, guard_to_text)
from nsrl.rollout import record_rollout

#: quantiles of a feature, over the source mode's states in successful rollouts, that become
#: new thresholds; the extremes make atoms that fire only beyond what succeeded (a safety net)
QUANTILES = (0.0, 0.1, 0.5, 0.9, 1.0)
#: rollouts recorded to read those quantiles from, and their step cap
PROBE_ROLLOUTS = 50
PROBE_STEPS = 4000
#: candidates scored per compiled call (padded with repeats so every call has one shape)
BATCH = 16
#: nodes of the largest rewrite, ``op(atom, atom)``
REWRITE_NODES = 3


@dataclass(frozen=True)
class GuardRewrite:
    """One applied rewrite: the edge, its guard before and after (as text), and the mean
    search loss after it."""

    source: str
    target: str
    before: str
    after: str
    loss: float

    def describe(self) -> str:
        return f"{self.source} → {self.target}: {self.before}  ⇒  {self.after} (loss {self.loss:.4f})"


@dataclass(frozen=True)
class GuardSearchResult:
    machine: StateMachine  #: after the applied rewrites if accepted, else the input machine
    rewrites: tuple[GuardRewrite, ...]  #: the rewrites found on the search episodes
    loss_before: float  #: mean refinement loss on the search episodes
    loss_after: float
    candidates_scored: int
    #: whether the rewrites also lowered the loss, without losing a success, on the separate
    #: acceptance episodes (and so were kept), and the mean loss there before and after
    accepted: bool = False
    accept_loss_before: float = math.nan
    accept_loss_after: float = math.nan

    def to_dict(self) -> dict:
        """JSON-ready summary (without the machine)."""
        return {"rewrites": [r.describe() for r in self.rewrites], "accepted": self.accepted,
                "loss_before": self.loss_before, "loss_after": self.loss_after,
                "accept_loss_before": _number(self.accept_loss_before),
                "accept_loss_after": _number(self.accept_loss_after),
                "candidates_scored": self.candidates_scored}


def _number(x: float) -> float | None:
    """``None`` for a loss that was not measured (NaN), for JSON."""
    return None if math.isnan(x) else x


def _mode_feature_values(env: Env, machine: StateMachine, params: Params, inits: jax.Array,
                         caps: EvalCaps) -> tuple[list[np.ndarray], np.ndarray]:
    """Feature values of the states each mode is in along the machine's successful rollouts
    (all rollouts if none succeeds; one (n, F) array per mode), and of the initial states."""
    n = min(PROBE_ROLLOUTS, inits.shape[0])
    sub = jax.tree_util.tree_map(lambda a: a[:n], params)
    arrays = compile_machine(machine)
    steps = min(caps.max_steps, PROBE_STEPS)
    trajectories = jax.vmap(lambda p, x: record_rollout(env, arrays, p, x, caps, steps))(sub, inits[:n])
    features = jax.vmap(lambda p, states: jax.vmap(lambda s: env.features(s, p))(states))(sub, trajectories.states)
    features = np.asarray(features)  # (n, T+1, F)
    modes = np.asarray(trajectories.modes)  # (n, T): the mode acting during step t, from state t+1 on
    valid = np.arange(modes.shape[1])[None, :] < np.asarray(trajectories.length)[:, None]
    succeeded = np.asarray(trajectories.outcome.success, dtype=bool)
    if succeeded.any():
        valid &= succeeded[:, None]
    after = features[:, 1:, :]
    per_mode = [after[valid & (modes == m)] for m in range(machine.num_modes)]
    return per_mode, features[:, 0, :]


def _new_atoms(values: np.ndarray, allowed: tuple[int, ...]) -> list[Threshold]:
    """``f ≤ c`` and ``f ≥ c`` for each allowed feature and each distinct quantile ``c``."""
    atoms: list[Threshold] = []
    if values.shape[0] == 0:
        return atoms
    for f in allowed:
        column = values[:, f]
        column = column[np.isfinite(column)]
        if column.size == 0:
            continue
        for c in sorted({round(float(q), 6) for q in np.quantile(column, QUANTILES)}):
            atoms.extend((Threshold(f, "<=", c), Threshold(f, ">=", c)))
    return atoms


def guard_rewrites(guard: Guard, new_atoms: list[Threshold], max_atoms: int) -> list[Guard]:
    """Every rewrite of ``guard`` listed in the module docstring, without duplicates and
    without ``guard`` itself; guards with linear atoms have none."""
    atoms = guard_atoms(guard)
    if any(isinstance(a, Linear) for a in atoms):
        return []
    out: list[Guard] = []
    seen = {guard}

    def add(g: Guard) -> None:
        if g not in seen:
            seen.add(g)
            out.append(g)

    for a in (atoms if len(atoms) > 1 else []) + new_atoms:
        add(a)
    if max_atoms >= 2:
        for kept in atoms:
            for other in [a for a in atoms if a != kept] + new_atoms:
                if other.feature == kept.feature and other.op == kept.op:
                    continue  # the same atom twice is one atom
                add(And((kept, other)))
                add(Or((kept, other)))
    return out


def _candidates(machine: StateMachine, per_mode: list[np.ndarray], initial: np.ndarray,
                allowed: tuple[int, ...], max_atoms: int) -> list[tuple[Transition, Guard]]:
    out = []
    for t in machine.transitions:
        values = initial if t.source == START else per_mode[machine.mode_index(t.source)]
        out.extend((t, g) for g in guard_rewrites(t.guard, _new_atoms(values, allowed), max_atoms))
    return out


def _scorer(env: Env, episodes: tuple[Params, jax.Array], caps: EvalCaps, time_weight: float,
            objective_weight: float, failure_cost: float, nodes: int):
    """A function from machines to their mean refinement losses and success rates on
    ``episodes``, compiled once for batches of :data:`BATCH` machines of ``nodes`` guard nodes."""
    params, inits = episodes

    @jax.jit
    def batch_losses(stacked: MachineArrays) -> tuple[jax.Array, jax.Array]:
        return jax.lax.map(lambda m: machine_loss(env, m, params, inits, caps, time_weight, objective_weight,
                                                  failure_cost), stacked)

    def score(machines: list[StateMachine]) -> tuple[np.ndarray, np.ndarray]:
        losses, successes = [], []
        for start in range(0, len(machines), BATCH):
            chunk = machines[start:start + BATCH]
            padded = chunk + [chunk[-1]] * (BATCH - len(chunk))
            arrays = [compile_machine(m, max_nodes=nodes) for m in padded]
            stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *arrays)
            loss, success = batch_losses(stacked)
            losses.append(np.asarray(loss, dtype=float)[:len(chunk)])
            successes.append(np.asarray(success, dtype=float)[:len(chunk)])
        return np.concatenate(losses), np.concatenate(successes)

    return score


def search_guard_shapes(env: Env, machine: StateMachine, rounds: int, episodes: tuple[Params, jax.Array],
                        caps: EvalCaps, time_weight: float, objective_weight: float, failure_cost: float,
                        max_atoms: int = 2, guard_features: tuple[int, ...] | None = None) -> GuardSearchResult:
    """Up to ``rounds`` best-first guard rewrites of ``machine`` on ``episodes`` (module
    docstring). ``guard_features`` are the feature indices new atoms may read (``None``: all)."""
    params, inits = episodes
    allowed = tuple(range(len(machine.feature_names))) if guard_features is None else tuple(guard_features)
    nodes = max(REWRITE_NODES, max(guard_nodes(t.guard) for t in machine.transitions))
    score = _scorer(env, episodes, caps, time_weight, objective_weight, failure_cost, nodes)

    loss0, success0 = score([machine])
    current, loss, success = machine, float(loss0[0]), float(success0[0])
    rewrites: list[GuardRewrite] = []
    scored = 0
    for _ in range(rounds):
        per_mode, initial = _mode_feature_values(env, current, params, inits, caps)
        edits = _candidates(current, per_mode, initial, allowed, max_atoms)
        if not edits:
            break
        machines = [current.replace_guard(t.source, t.target, g) for t, g in edits]
        scored += len(machines)
        losses, successes = score(machines)
        ok = np.flatnonzero(successes >= success - 1e-9)
        if ok.size == 0:
            break
        best = int(ok[np.argmin(losses[ok])])  # the first of equals
        if losses[best] >= loss - 1e-9:
            break
        t, g = edits[best]
        names = machine.feature_names
        rewrites.append(GuardRewrite(t.source, t.target, guard_to_text(t.guard, names), guard_to_text(g, names),
                                     float(losses[best])))
        current, loss, success = machines[best], float(losses[best]), float(successes[best])
    return GuardSearchResult(current, tuple(rewrites), float(loss0[0]), loss, scored)


def search_and_accept(env: Env, machine: StateMachine, rounds: int, search: tuple[Params, jax.Array],
                      accept: tuple[Params, jax.Array], caps: EvalCaps, time_weight: float, objective_weight: float,
                      failure_cost: float, max_atoms: int = 2,
                      guard_features: tuple[int, ...] | None = None) -> GuardSearchResult:
    """:func:`search_guard_shapes` on ``search``; its rewrites are kept only if they also lower
    the mean loss on the separate ``accept`` episodes without losing a success there (the
    acceptance rule of refinement)."""
    found = search_guard_shapes(env, machine, rounds, search, caps, time_weight, objective_weight, failure_cost,
                                max_atoms, guard_features)
    if not found.rewrites:
        return replace(found, machine=machine)
    before = mean_refinement_loss(env, machine, *accept, caps, time_weight, objective_weight, failure_cost)
    after = mean_refinement_loss(env, found.machine, *accept, caps, time_weight, objective_weight, failure_cost)
    accepted = after[0] < before[0] - 1e-9 and after[1] >= before[1]
    return replace(found, machine=found.machine if accepted else machine, accepted=accepted,
                   accept_loss_before=before[0], accept_loss_after=after[0])
