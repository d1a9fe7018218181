"""Refinement of a learned machine's continuous parameters on its own closed-loop rollouts.

Adaptive teaching fits each mode's action and each guard's thresholds to the teachers'
segments (EM, Algorithm 1); the student's own closed-loop behaviour enters only through
validation. This step keeps the machine's structure — its modes, its edges and the shape of
every guard — and searches its continuous parameters, every mode's action and every atom's
threshold, by the cross-entropy method on the closed-loop task loss of the student on
training episodes: the teacher's objective (thesis eq. 5.9: safety + goal + time weight ·
time + the environment's per-step objective), now measured on the policy instead of a
loop-free plan (:func:`nsrl.rollout.task_losses`). Because the time weight rewards reaching
the goal sooner, refinement tends to turn hesitant modes into full pushes and to switch at
the turns of a swing, which matters when a harder test leaves fewer switches per unit of
progress (BENCHMARKS.md, issue 4, session 12).

Each episode that fails the success criterion adds ``failure_cost`` to its loss, so the
search does not buy a lower shaping objective with failures. The search's best sample and
its final mean are scored on a *separate*, larger set of fresh training episodes; the better
one replaces the learned machine only if it lowers the mean loss there *and* succeeds on at
least as many of those episodes, otherwise the learned machine is kept unchanged. Proportional
modes keep their feature weights; only their bias moves.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import jax
import jax.numpy as jnp
import numpy as np

from nsrl.envs.base import Env, EvalCaps, Params
from nsrl.learn.loopfree import ACTION_LIMIT
from nsrl.programs.executor import MachineArrays, atom_nodes, compile_machine
from nsrl.programs.statemachine import END, START, And, Guard, Linear, Or, StateMachine, Threshold, guard_atoms
from nsrl.rollout import task_losses

#: a rollout whose simulator produced NaN/inf costs this much
NON_FINITE_LOSS = 1e3


@dataclass(frozen=True)
class RefineConfig:
    """Cross-entropy search over a machine's mode actions and guard thresholds."""

    generations: int = 0  #: 0 switches refinement off
    population: int = 32
    elites: int = 6
    episodes: int = 200  #: training episodes every candidate is scored on (common draws)
    #: fresh training episodes that decide whether the result is kept; many, because a
    #: refinement must not raise a failure rate of a few in a thousand
    accept_episodes: int = 1000
    action_std: float = 0.3  #: initial spread of each raw mode action (actions lie in [−5, 5])
    threshold_std: float = 0.05  #: initial spread of each threshold, relative to its size...
    min_threshold_std: float = 0.05  #: ...but at least this much
    #: added to the loss of each episode that fails the success criterion. It must outweigh
    #: an episode's shaping objective, or the search buys centring with failures: the QuadPO
    #: centring term sums to about 3 per training episode, and with a cost of 1 the search
    #: traded 1.5 % of the training successes for it (BENCHMARKS.md, issue 4, session 12)
    failure_cost: float = 10.0
    #: rounds of guard-shape search before the parameter search (:mod:`nsrl.learn.guard_search`;
    #: 0: off): each round may rewrite one guard's atoms within the student's grammar
    guard_search_rounds: int = 0
    #: training episodes every guard rewrite is scored on
    guard_search_episodes: int = 1000
    #: names of the features the guard search's new atoms may read (``None``: those the
    #: student's guards may read, ``AdaptiveConfig.guard_features``)
    guard_search_features: tuple[str, ...] | None = None
    #: most mode switches an episode of the guard search, of refinement and of best-of
    #: selection may take (``None``: the validation caps'). Unlike
    #: ``AdaptiveConfig.validation_switches`` it leaves the teaching loop alone, so only
    #: the post-processing steps are kept from buying training loss with chattering.
    max_switches: int | None = None
    #: episode parameters fixed for the episodes of these post-processing steps (guard
    #: search, refinement, their acceptance and best-of selection), over
    #: ``AdaptiveConfig.learn_params``; e.g. ``(("infinite", 1.0),)`` scores the quad's
    #: training tunnels under the test's protocol (stay safe for (N + 3)/2 s) while the
    #: teaching loop keeps the finite one
    learn_params: tuple[tuple[str, float | tuple[float, float]], ...] = ()
    #: rounds of block-wise tuning of a loop split after refinement (:mod:`nsrl.learn.loop_split`;
    #: 0: off), generations per block and round, and the features a split may read (``None``:
    #: every feature)
    loop_split_rounds: int = 0
    loop_split_generations: int = 20
    loop_split_features: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.loop_split_rounds < 0 or self.loop_split_generations < 1:
            raise ValueError(f"loop split needs rounds >= 0 and generations >= 1, got {self.loop_split_rounds} and "
                             f"{self.loop_split_generations}")
        if self.max_switches is not None and self.max_switches < 1:
            raise ValueError(f"refinement switches must be positive, got {self.max_switches}")
        if self.guard_search_rounds < 0:
            raise ValueError(f"guard search rounds must be >= 0, got {self.guard_search_rounds}")
        if self.generations < 0:
            raise ValueError(f"refinement generations must be >= 0, got {self.generations}")
        if self.population < 2 or not 1 <= self.elites < self.population:
            raise ValueError(f"refinement needs population >= 2 and 1 <= elites < population, got "
                             f"{self.population} and {self.elites}")
        if self.episodes < 1 or self.accept_episodes < 1 or self.guard_search_episodes < 1:
            raise ValueError(f"refinement episodes must be >= 1, got {self.episodes}, {self.accept_episodes} and "
                             f"{self.guard_search_episodes}")


@dataclass(frozen=True)
class RefineResult:
    machine: StateMachine  #: the refined machine if accepted, else the input machine
    accepted: bool
    #: mean refinement loss (task loss + failure cost) and success rate on the acceptance
    #: episodes, before and after
    loss_before: float
    loss_after: float
    success_before: float
    success_after: float
    generations: int


@dataclass(frozen=True)
class ParameterLayout:
    """Where each searched parameter sits in the machine's arrays.

    Parameters are the K·A mode actions followed by one value per guard atom (a threshold's
    α, or a linear atom's bias). An atom's array bias moves by ``sign`` times its change:
    ``x ≥ α`` stores −α, ``x ≤ α`` stores α, a linear atom its bias over the weights' norm.
    """

    num_actions: int  # K·A
    source: np.ndarray
    target: np.ndarray
    node: np.ndarray
    sign: np.ndarray
    initial: np.ndarray  # the machine's parameter vector
    is_action: np.ndarray  # bool mask over the vector


def parameter_layout(machine: StateMachine) -> ParameterLayout:
    """The searched parameters of ``machine`` and their places in its compiled arrays."""
    k, f = machine.num_modes, len(machine.feature_names)
    actions = np.array([m.bias for m in machine.modes], dtype=float).reshape(-1)
    places: list[tuple[int, int, int]] = []  # (source, target, node) of each atom
    sign, value = [], []
    for t in machine.transitions:
        s = k if t.source == START else machine.mode_index(t.source)
        d = k if t.target == END else machine.mode_index(t.target)
        for i, atom in zip(atom_nodes(t.guard, f), guard_atoms(t.guard), strict=True):
            places.append((s, d, i))
            if isinstance(atom, Threshold):
                sign.append(-1.0 if atom.op == ">=" else 1.0)
                value.append(atom.threshold)
            else:
                sign.append(1.0 / float(np.linalg.norm(atom.weights)))
                value.append(atom.bias)
    vector = np.concatenate([actions, np.asarray(value, dtype=float)])
    index = np.asarray(places, dtype=np.int32).reshape(-1, 3)
    return ParameterLayout(actions.size, index[:, 0], index[:, 1], index[:, 2], np.asarray(sign, float), vector,
                   np.arange(vector.size) < actions.size)


def _with_vector(base: MachineArrays, layout: ParameterLayout, vector: jax.Array) -> MachineArrays:
    """``base`` with its mode actions and atom biases set from a parameter vector."""
    delta = vector - jnp.asarray(layout.initial, vector.dtype)
    mode_bias = base.mode_bias + delta[:layout.num_actions].reshape(base.mode_bias.shape)
    atom_delta = delta[layout.num_actions:] * jnp.asarray(layout.sign, vector.dtype)
    atom_bias = base.atom_bias.at[layout.source, layout.target, layout.node].add(atom_delta)
    return base._replace(mode_bias=mode_bias, atom_bias=atom_bias)


def _rebuild_guard(guard: Guard, values: list[float]) -> Guard:
    """``guard`` with its atoms' parameters taken, left to right, from ``values`` (consumed)."""
    if isinstance(guard, Threshold):
        return replace(guard, threshold=float(values.pop(0)))
    if isinstance(guard, Linear):
        return replace(guard, bias=float(values.pop(0)))
    children = tuple(_rebuild_guard(c, values) for c in guard.children)
    return And(children) if isinstance(guard, And) else Or(children)


def with_parameters(machine: StateMachine, vector: np.ndarray) -> StateMachine:
    """``machine`` with the mode actions and atom parameters of ``vector`` (see :class:`ParameterLayout`)."""
    layout = parameter_layout(machine)
    a = len(machine.action_names)
    actions = np.asarray(vector[:layout.num_actions], float).reshape(machine.num_modes, a)
    modes = tuple(replace(m, bias=tuple(float(v) for v in actions[i])) for i, m in enumerate(machine.modes))
    values = [float(v) for v in vector[layout.num_actions:]]
    transitions = tuple(replace(t, guard=_rebuild_guard(t.guard, values)) for t in machine.transitions)
    return replace(machine, modes=modes, transitions=transitions)


def _mean_losses(env: Env, base: MachineArrays, layout: ParameterLayout, vectors: jax.Array, params: Params,
                 inits: jax.Array, caps: EvalCaps, time_weight: float, objective_weight: float,
                 failure_cost: float) -> tuple[jax.Array, jax.Array]:
    """Mean refinement loss (task loss + failure cost) and success rate of each parameter
    vector (rows) on the given episodes."""
    return jax.lax.map(lambda v: machine_loss(env, _with_vector(base, layout, v), params, inits, caps, time_weight,
                                              objective_weight, failure_cost), vectors)


def machine_loss(env: Env, arrays: MachineArrays, params: Params, inits: jax.Array, caps: EvalCaps,
                 time_weight: float, objective_weight: float, failure_cost: float) -> tuple[jax.Array, jax.Array]:
    """Mean refinement loss (task loss + ``failure_cost`` per failed episode) and success rate
    of one compiled machine on the given episodes."""
    outcome, loss = task_losses(env, arrays, params, inits, caps, time_weight, objective_weight)
    succeeded = outcome.success.astype(loss.dtype)
    loss = jnp.where(jnp.isfinite(loss), loss + failure_cost * (1.0 - succeeded), NON_FINITE_LOSS)
    return jnp.mean(loss), jnp.mean(succeeded)


def mean_refinement_loss(env: Env, machine: StateMachine, params: Params, inits: jax.Array, caps: EvalCaps,
                         time_weight: float, objective_weight: float, failure_cost: float) -> tuple[float, float]:
    """Mean refinement loss (task loss + ``failure_cost`` per failed episode) and success rate
    of ``machine`` on the given episodes: the score refinement minimizes, for comparing
    machines of different structure."""
    loss, success = machine_loss(env, compile_machine(machine), params, inits, caps, time_weight, objective_weight,
                                 failure_cost)
    return float(loss), float(success)


def refine_machine(env: Env, machine: StateMachine, cfg: RefineConfig, key: jax.Array, time_weight: float,
                   search: tuple[Params, jax.Array], accept: tuple[Params, jax.Array],
                   caps: EvalCaps | None = None, objective_weight: float = 1.0) -> RefineResult:
    """Cross-entropy search of ``machine``'s continuous parameters (module docstring).

    ``search`` holds the training episodes every candidate is scored on, ``accept`` the
    separate training episodes that decide whether a candidate replaces ``machine``;
    ``time_weight`` and ``objective_weight`` weigh the task loss as the teacher's do.
    """
    caps = caps or env.caps
    layout = parameter_layout(machine)
    losses = RefinementLosses(env, machine, layout, caps, time_weight, objective_weight, cfg.failure_cost)
    best_vector, mean = cross_entropy(losses, layout, layout.initial, initial_spread(layout, cfg), cfg, key, search)
    # The best sample is partly chosen by the search episodes' luck; the final mean of the
    # elites is the smoother estimate. The acceptance episodes decide between them.
    candidates = np.stack([layout.initial, best_vector, mean])
    loss, success = (np.asarray(v, dtype=float) for v in losses(jnp.asarray(candidates, losses.dtype), *accept))
    pick = 1 + int(np.argmin(loss[1:]))
    accepted = bool(loss[pick] < loss[0] - 1e-9 and success[pick] >= success[0])
    refined = with_parameters(machine, candidates[pick]) if accepted else machine
    return RefineResult(refined, accepted, float(loss[0]), float(loss[pick]), float(success[0]),
                        float(success[pick]), cfg.generations)


def initial_spread(layout: ParameterLayout, cfg: RefineConfig) -> np.ndarray:
    """The search's initial spread of each parameter: ``cfg.action_std`` for mode actions,
    ``cfg.threshold_std`` relative to each threshold's size (at least ``cfg.min_threshold_std``)."""
    return np.where(layout.is_action, cfg.action_std,
                    np.maximum(cfg.threshold_std * np.abs(layout.initial), cfg.min_threshold_std))


class RefinementLosses:
    """The refinement score of parameter vectors (rows) of one machine, laid out by ``layout``:
    jitted mean refinement loss and success rate on given episodes."""

    def __init__(self, env: Env, machine: StateMachine, layout: ParameterLayout, caps: EvalCaps, time_weight: float,
                 objective_weight: float, failure_cost: float) -> None:
        base = compile_machine(machine)
        self.dtype = base.mode_bias.dtype
        self._run = jax.jit(lambda v, p, x: _mean_losses(env, base, layout, v, p, x, caps, time_weight,
                                                         objective_weight, failure_cost))

    def __call__(self, vectors: jax.Array, params: Params, inits: jax.Array) -> tuple[jax.Array, jax.Array]:
        return self._run(vectors, params, inits)


def cross_entropy(losses: RefinementLosses, layout: ParameterLayout, start: np.ndarray, std: np.ndarray,
                  cfg: RefineConfig, key: jax.Array, search: tuple[Params, jax.Array],
                  ties: tuple[tuple[int, ...], ...] = ()) -> tuple[np.ndarray, np.ndarray]:
    """Cross-entropy search from ``start`` with initial spread ``std`` (0 keeps a parameter
    fixed) on the ``search`` episodes: ``cfg.generations`` generations of ``cfg.population``
    samples, refitted to the ``cfg.elites`` best. Each group of ``ties`` moves together (every
    member takes its first member's sample). Returns the best sample seen (``start`` if none
    beat it) and the final mean."""
    mask = np.asarray(std) > 0
    mean, std = np.asarray(start, float).copy(), np.asarray(std, float)
    best_vector = mean.copy()
    best_loss = float(losses(jnp.asarray(mean[None], losses.dtype), *search)[0][0])
    for generation in range(cfg.generations):
        noise = np.asarray(jax.random.normal(jax.random.fold_in(key, generation), (cfg.population, mean.size)))
        population = mean + std * noise
        population[:, layout.is_action] = np.clip(population[:, layout.is_action], -ACTION_LIMIT, ACTION_LIMIT)
        for group in ties:
            population[:, list(group[1:])] = population[:, [group[0]]]
        scores = np.asarray(losses(jnp.asarray(population, losses.dtype), *search)[0], dtype=float)
        elites = population[np.argsort(scores, kind="stable")[:cfg.elites]]
        mean, std = elites.mean(axis=0), (elites.std(axis=0) + 1e-3) * mask
        if scores.min() < best_loss:
            best_loss, best_vector = float(scores.min()), population[int(np.argmin(scores))]
    return best_vector, mean
