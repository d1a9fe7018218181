"""Falsification: adversarial perturbed simulation to find counterexamples quickly.

Observation noise matters only through the switching decisions, so the adversaries act on
the guards. For every source mode the falsifier builds a few noise offsets from the guard
atoms' directions (reference §1: atoms are ``±f_k − θ ≥ 0``):

* ``delay`` pushes every feature read by the mode's outgoing guards so that every guard
  value drops by δ (switch as late as the noise allows);
* ``hasten j`` raises edge ``j``'s atoms and lowers the others' (take edge ``j`` as early
  as possible);
* ``nominal`` (no noise).

A *fixed* adversary picks one offset per mode — equivalent to a machine whose thresholds are
shifted by ±δ — and is what :mod:`nsrl.verify.reach` can check over a whole box
(must-analysis). A *mixed* adversary draws, at every step, between two offsets with a fixed
probability, so switches land anywhere inside the window the noise allows. Disturbances
(``W > 0``) are constant per mode, one corner of ``[−W·dt, W·dt]^n`` each.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from nsrl.programs.statemachine import And, Guard, Linear, Or, Threshold
from nsrl.verify.config import Bounds, Perturbation
from nsrl.verify.guards import Tables
from nsrl.verify.models.base import VerificationModel
from nsrl.verify.numbers import NUMPY
from nsrl.verify.reach import Strategy
from nsrl.verify.simulate import NONE, BatchPlan, BatchResult, run_batch


def _directions(guard: Guard, feature_dim: int) -> np.ndarray:
    """For each feature, the sign of the noise that *raises* the guard's atoms (0: unused)."""
    out = np.zeros(feature_dim)
    atoms: list = []

    def collect(g: Guard) -> None:
        if isinstance(g, (And, Or)):
            for c in g.children:
                collect(c)
        else:
            atoms.append(g)

    collect(guard)
    for atom in atoms:
        if isinstance(atom, Threshold):
            sign = 1.0 if atom.op == ">=" else -1.0
            if out[atom.feature] == 0.0:
                out[atom.feature] = sign
        elif isinstance(atom, Linear):
            for k, w in enumerate(atom.weights):
                if w != 0.0 and out[k] == 0.0:
                    out[k] = np.sign(w)
    return out


def mode_offsets(tables: Tables, feature_dim: int, delta: float, source: int) -> list[np.ndarray]:
    """Candidate noise offsets for one source mode: nominal, delay, and hasten-each-edge."""
    edges = tables.outgoing[source]
    options = [np.zeros(feature_dim)]
    if delta <= 0 or not edges:
        return options
    raise_dirs = [_directions(g, feature_dim) for _, g in edges]
    delay = np.zeros(feature_dim)
    for d in raise_dirs:
        delay = np.where(delay == 0.0, -d, delay)
    options.append(delta * delay)
    for j, d in enumerate(raise_dirs):
        push = np.zeros(feature_dim)
        push = np.where(d != 0.0, d, push)
        for i, other in enumerate(raise_dirs):
            if i != j:
                push = np.where(push == 0.0, -other, push)
        options.append(delta * push)
    unique: list[np.ndarray] = []
    for o in options:
        if not any(np.array_equal(o, u) for u in unique):
            unique.append(o)
    return unique


@dataclass(frozen=True)
class Candidate:
    """A violating run: where it starts and which adversary produced it."""

    point: tuple[float, ...]  # initial-box coordinates
    strategy: Strategy | None  # fixed adversary (None for a mixed one)
    noise: np.ndarray  # (T, F) noise actually read at each step
    disturbance: np.ndarray  # (T, n)
    score: float
    kind: int
    step: int


class Falsifier:
    """Batched search over fixed and mixed adversaries for one machine, model and bound."""

    def __init__(self, model: VerificationModel, tables: Tables, perturbation: Perturbation,
                 bounds: Bounds, box_names: tuple[str, ...], check_goal: bool = True, seed: int = 0) -> None:
        self.model = model
        self.tables = tables
        self.perturbation = perturbation
        self.bounds = bounds
        self.check_goal = check_goal
        self.box_names = box_names
        self.rng = np.random.default_rng(seed)
        k, f = tables.num_modes, model.feature_dim
        self.options = []
        for source in range(k + 1):
            delta = perturbation.noise_at(source == tables.start)
            self.options.append(mode_offsets(tables, f, delta, source))
        w = perturbation.step_disturbance(bounds.dt)
        self._corners = ([np.zeros(model.state_dim)] if w <= 0 else
                         [w * np.array(c) for c in itertools.product((-1.0, 1.0), repeat=model.state_dim)])

    # -- adversaries ------------------------------------------------------------------------
    def fixed_strategies(self, limit: int | None = None) -> list[Strategy]:
        """All combinations of per-mode offsets (random subset beyond ``limit``), nominal first."""
        combos = list(itertools.product(*[range(len(o)) for o in self.options]))
        if limit is not None and len(combos) > limit:
            keep = [combos[0], tuple(min(1, len(o) - 1) for o in self.options)]
            rest = self.rng.choice(len(combos), size=limit - len(keep), replace=False)
            combos = keep + [combos[i] for i in rest if combos[i] not in keep]
        strategies = []
        for combo in combos:
            noise = tuple(tuple(float(v) for v in self.options[m][c]) for m, c in enumerate(combo))
            dist_choice = [self._corners[self.rng.integers(len(self._corners))] for _ in combo]
            dist = tuple(tuple(float(v) for v in d) for d in dist_choice)
            strategies.append(Strategy(noise, dist))
        return strategies

    def _plan_fixed(self, strategies: list[Strategy], repeat: int) -> BatchPlan:
        noise = np.array([s.noise for s in strategies], dtype=float)[:, None]  # (S, 1, K+1, F)
        dist = np.array([s.disturbance for s in strategies], dtype=float)[:, None]
        noise = np.tile(noise, (repeat, 1, 1, 1))
        dist = np.tile(dist, (repeat, 1, 1, 1))
        return BatchPlan(noise, dist, np.ones((noise.shape[0], 1)))

    def _plan_mixed(self, n: int) -> BatchPlan:
        k1, f, s = self.tables.num_modes + 1, self.model.feature_dim, self.model.state_dim
        noise = np.zeros((n, 2, k1, f))
        dist = np.zeros((n, 2, k1, s))
        for i in range(n):
            for m in range(k1):
                opts = self.options[m]
                for r in range(2):
                    noise[i, r, m] = opts[self.rng.integers(len(opts))]
                    dist[i, r, m] = self._corners[self.rng.integers(len(self._corners))]
        p = self.rng.uniform(0.05, 0.95, size=n)
        return BatchPlan(noise, dist, np.stack([1 - p, p], axis=1))

    # -- running --------------------------------------------------------------------------
    def _run(self, points: np.ndarray, plan: BatchPlan) -> BatchResult:
        model = self.model
        n_params = len(model.param_names)
        params = {name: points[:, i] for i, name in enumerate(model.param_names)}
        init = {name: points[:, n_params + i] for i, name in enumerate(model.init_names)}
        state0 = model.initial_state(NUMPY, init, params)
        states = np.stack([np.broadcast_to(np.asarray(v, dtype=float), (points.shape[0],)) for v in state0], axis=1)
        return run_batch(model, self.tables, states, params, plan, self.bounds, self.check_goal, self.rng)

    def run_strategy(self, points: np.ndarray, strategy: Strategy) -> BatchResult:
        """Every point against one fixed adversary."""
        return self._run(points, self._plan_fixed([strategy], points.shape[0]))

    def search(self, points: np.ndarray, strategies: list[Strategy], mixed: int = 0) -> tuple[list[Candidate], np.ndarray]:
        """Run every fixed strategy from every point (plus ``mixed`` random mixed runs per point).

        Returns the violating candidates (best first) and, per fixed strategy, how many
        points it broke (to rank strategies).
        """
        n_points = points.shape[0]
        s = len(strategies)
        plan = self._plan_fixed(strategies, n_points) if s else None
        all_points = np.repeat(points, s, axis=0) if s else np.zeros((0, points.shape[1]))
        if mixed > 0:
            mixed_plan = self._plan_mixed(n_points * mixed)
            mixed_points = np.repeat(points, mixed, axis=0)
            if plan is None:
                plan, all_points = mixed_plan, mixed_points
            else:
                plan = _concat_plans(plan, mixed_plan)
                all_points = np.concatenate([all_points, mixed_points])
        if plan is None:
            return [], np.zeros(0)
        result = self._run(all_points, plan)
        score = result.score(self.check_goal)
        hits = np.zeros(s)
        candidates = []
        for i in np.flatnonzero(result.violation != NONE):
            fixed = i < n_points * s
            strategy = strategies[i % s] if fixed else None
            if fixed:
                hits[i % s] += 1
            noise, dist = _realised(plan, result, i)
            candidates.append(Candidate(tuple(float(v) for v in all_points[i]), strategy, noise, dist,
                                        float(score[i]), int(result.violation[i]), int(result.violation_step[i])))
        candidates.sort(key=lambda c: -c.score)
        return candidates, hits


def _concat_plans(a: BatchPlan, b: BatchPlan) -> BatchPlan:
    r = max(a.prob.shape[1], b.prob.shape[1])

    def pad(plan: BatchPlan) -> BatchPlan:
        extra = r - plan.prob.shape[1]
        if extra == 0:
            return plan
        return BatchPlan(np.concatenate([plan.noise, np.repeat(plan.noise[:, -1:], extra, axis=1)], axis=1),
                         np.concatenate([plan.disturbance, np.repeat(plan.disturbance[:, -1:], extra, axis=1)], axis=1),
                         np.concatenate([plan.prob, np.zeros((plan.prob.shape[0], extra))], axis=1))

    a, b = pad(a), pad(b)
    return BatchPlan(np.concatenate([a.noise, b.noise]), np.concatenate([a.disturbance, b.disturbance]),
                     np.concatenate([a.prob, b.prob]))


def _realised(plan: BatchPlan, result: BatchResult, run: int) -> tuple[np.ndarray, np.ndarray]:
    """The per-step noise and disturbance that run ``run`` actually used, up to its violation."""
    last = int(result.violation_step[run]) + 1
    options = result.options[:last, run].astype(int)
    modes = result.modes_before[:last, run].astype(int)
    noise = plan.noise[run, options, modes]
    dist = plan.disturbance[run, options, modes]
    return noise, dist


def sample_points(box_low: np.ndarray, box_high: np.ndarray, n_random: int, rng: np.random.Generator,
                  corners: bool = True) -> np.ndarray:
    """The centre, optionally the corners, and ``n_random`` uniform points of a box."""
    points = [0.5 * (box_low + box_high)]
    if corners:
        for c in itertools.product(*[(lo, hi) if hi > lo else (lo,) for lo, hi in zip(box_low, box_high)]):
            points.append(np.array(c, dtype=float))
    if n_random > 0:
        points.extend(box_low + rng.random((n_random, len(box_low))) * (box_high - box_low))
    return np.array(points, dtype=float)
