"""Interval reachability of a state machine in closed loop with a verification model.

The reachable set of the perturbed closed loop from an initial box is enclosed, one control
step at a time, by a small set of *symbolic states* ``(mode, mode entries, steps in mode,
box)`` — boxes of the continuous state and of the episode parameters, evaluated with Arb
balls (:mod:`nsrl.verify.numbers`). The discrete structure of the machine is what keeps
this tractable (thesis §6.4.3: verification prunes the program paths that cannot be taken):
while the guards are decided the same way over a whole box, a symbolic state follows one
path; where a guard may or may not fire over the box (or under the observation noise),
the state branches into every possible outcome, and each branch's box is *contracted* to
the part that can take that outcome (3B-style shaving, :func:`shave`). Branches that reach
the same mode with the same number of entries are merged into their interval hull, so the
number of symbolic states stays small even though switch times spread over several steps.

Two analyses share the propagation:

* **may** (proof): the noise is the whole box ``[−δ, δ]`` per feature and the disturbance
  the whole ``[−W·dt, W·dt]`` per component. If no branch can ever violate the property
  before the bounds, every admissible trajectory from the box is safe — a proof, because
  every enclosure, hull and contraction only ever over-approximates.
* **must** (refutation): the adversary is one *fixed* strategy — a constant noise offset
  (and disturbance) per mode, i.e. a machine with shifted thresholds. If every branch
  *certainly* violates before it can end any other way, then every initial state in the
  box has an admissible violating trajectory — a proof of unsafety for the whole box.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

from flint import arb

from nsrl.envs.base import GOAL_REACHED_TOL, SUCCESS_GOAL_MAX
from nsrl.verify.config import Bounds, Perturbation
from nsrl.verify.guards import STAY, Tables, guard_value, possible_outcomes
from nsrl.verify.models.base import VerificationModel
from nsrl.verify.numbers import ARB, Box, arb_bounds, arb_from_bounds

Bounds2 = list[tuple[float, float]]

#: outcome of :func:`propagate`
PROVED, FAILED, REFUTED = "proved", "failed", "refuted"


@dataclass(frozen=True)
class Strategy:
    """A fixed adversary: per source mode (``K`` = start) a noise offset and a disturbance."""

    noise: tuple[tuple[float, ...], ...]  # (K+1, F)
    disturbance: tuple[tuple[float, ...], ...]  # (K+1, n)

    def to_json(self) -> dict:
        return {"noise": [list(r) for r in self.noise], "disturbance": [list(r) for r in self.disturbance]}


@dataclass
class Limits:
    """Resources of one propagation; exceeding them fails the box (it is then split)."""

    max_symbolic_states: int = 48
    #: a refutation needs the box to behave coherently; give up sooner
    max_symbolic_states_must: int = 6
    #: total (symbolic states × steps) a must-analysis may spend before giving up
    max_branch_steps_must: int = 800
    #: branches merge when their hull is at most this much wider than either (state units)
    merge_tolerance: float = 0.003
    shave_iterations: int = 5
    #: pieces a may-analysis may bisect a box into to prove one step safe (1: no subdivision)
    safety_pieces: int = 32
    #: a box wider than this in any state component (model units) is hopeless: give up early
    max_width: float = 50.0


@dataclass
class ReachResult:
    status: str  # PROVED / FAILED / REFUTED
    #: proved and every trajectory ended at the goal (not at a switch or step bound)
    complete: bool = False
    reason: str = ""
    step: int = -1
    max_branches: int = 0
    steps: int = 0
    #: width of each state/param dimension of the branch that failed (for split heuristics)
    failed_widths: tuple[float, ...] = field(default_factory=tuple)


@dataclass
class _Sym:
    mode: int
    switches: int
    steps_lo: int
    steps_hi: int
    box: Bounds2  # state dims then parameter dims

    def merge(self, other: "_Sym") -> None:
        self.steps_lo = min(self.steps_lo, other.steps_lo)
        self.steps_hi = max(self.steps_hi, other.steps_hi)
        self.box = [(min(a[0], b[0]), max(a[1], b[1])) for a, b in zip(self.box, other.box)]


def shave(box: Bounds2, feasible: Callable[[Bounds2], bool], iterations: int) -> Bounds2 | None:
    """Shrink ``box`` to the part where ``feasible`` may hold; ``None`` if nowhere.

    ``feasible(sub_box)`` must return ``True`` whenever *some* point of ``sub_box`` satisfies
    the condition (an over-approximating test). Each face of each dimension is pushed
    inward by bisection while the slice it cuts off is certainly infeasible, so the result
    still contains every feasible point.
    """
    if not feasible(box):
        return None
    box = list(box)
    for i, (lo, hi) in enumerate(box):
        if not hi > lo:
            continue
        # Raise the lower face: [lo, good] is certainly infeasible, [good, bad] may not be.
        good, bad = lo, hi
        for _ in range(iterations):
            mid = 0.5 * (good + bad)
            trial = box[:i] + [(good, mid)] + box[i + 1:]
            if feasible(trial):
                bad = mid
            else:
                good = mid
        lo = good
        good, bad = hi, lo
        for _ in range(iterations):
            mid = 0.5 * (good + bad)
            trial = box[:i] + [(mid, good)] + box[i + 1:]
            if feasible(trial):
                bad = mid
            else:
                good = mid
        box[i] = (lo, good)
    return box


class Propagator:
    """Interval closed loop of one machine, model, perturbation and bounds."""

    def __init__(self, model: VerificationModel, tables: Tables, perturbation: Perturbation, bounds: Bounds,
                 check_goal: bool = True, limits: Limits | None = None) -> None:
        self.model = model
        self.tables = tables
        self.perturbation = perturbation
        self.bounds = bounds
        self.check_goal = check_goal
        self.limits = limits or Limits()
        self.n_state = model.state_dim
        self.param_names = model.param_names
        self._noise_ball = arb(0, perturbation.delta) if perturbation.delta > 0 else None
        w = perturbation.step_disturbance(bounds.dt)
        self._dist_ball = arb(0, w) if w > 0 else None
        self._actions = [[ARB.const(b) for b in bias] for bias in tables.bias]
        self._scales = tuple(model.state_scale) if model.state_scale else (1.0,) * model.state_dim
        #: optional ``trace(t, symbolic_states)`` hook called after every step (diagnostics)
        self.trace: Callable[[int, list], None] | None = None

    # -- evaluation on one box ------------------------------------------------------------
    def _split(self, box: Bounds2) -> tuple[list[arb], dict[str, arb]]:
        balls = [arb_from_bounds(lo, hi) for lo, hi in box]
        return balls[: self.n_state], dict(zip(self.param_names, balls[self.n_state:]))

    def _observed(self, state: list[arb], params: dict[str, arb], mode: int,
                  strategy: Strategy | None) -> list[arb]:
        features = self.model.features(ARB, state, params)
        if strategy is not None:
            return [f + o if o else f for f, o in zip(features, strategy.noise[mode])]
        if self._noise_ball is None or (mode == self.tables.start and not self.perturbation.perturb_start):
            return features
        return [f + self._noise_ball for f in features]

    def _outcomes(self, box: Bounds2, sym: _Sym, strategy: Strategy | None) -> list[int]:
        state, params = self._split(box)
        observed = self._observed(state, params, sym.mode, strategy)
        values = [guard_value(ARB, g, observed) for _, g in self.tables.outgoing[sym.mode]]
        at_start = sym.mode == self.tables.start
        cap = self.bounds.steps_per_mode
        forced = "no" if at_start or sym.steps_hi < cap else ("yes" if sym.steps_lo >= cap else "maybe")
        return possible_outcomes(values, at_start, forced)

    # -- the propagation ------------------------------------------------------------------
    def run(self, init_box: Box, strategy: Strategy | None = None, deadline: float | None = None) -> ReachResult:
        """May-analysis (``strategy is None``) or must-analysis under ``strategy`` from ``init_box``.

        ``deadline`` (a ``time.time()`` value) stops the propagation early with a failure.
        """
        must = strategy is not None
        model, tables, limits = self.model, self.tables, self.limits
        init = dict(zip(init_box.names, init_box.to_arb()))
        params = {name: init[name] for name in self.param_names}
        state0 = model.initial_state(ARB, {n: init[n] for n in model.init_names}, params)
        box0 = [arb_bounds(v) for v in state0] + [arb_bounds(params[n]) for n in self.param_names]
        current = [_Sym(tables.start, 0, 0, 0, box0)]
        cap_states = limits.max_symbolic_states_must if must else limits.max_symbolic_states
        branch_steps = 0
        max_branches = 1
        all_goal = True

        def fail(reason: str, t: int, box: Bounds2) -> ReachResult:
            return ReachResult(FAILED, reason=reason, step=t, max_branches=max_branches, steps=t,
                               failed_widths=tuple(h - l for l, h in box))

        for t in range(self.bounds.max_steps):
            if not current:
                break
            if deadline is not None and t % 32 == 0 and time.time() > deadline:
                return fail("out of time", t, current[0].box)
            children: list[_Sym] = []
            for sym in current:
                outcomes = self._outcomes(sym.box, sym, strategy)
                if not outcomes:  # start with no way out: the machine stops at the initial state
                    reason = self._stop_short(sym.box, must, t)
                    if reason:
                        return fail(reason, t, sym.box)
                    continue
                branches: list[tuple[int, Bounds2]]
                if len(outcomes) == 1:
                    branches = [(outcomes[0], sym.box)]
                else:
                    branches = []
                    for o in outcomes:
                        part = shave(sym.box, lambda b, o=o: o in self._outcomes(b, sym, strategy),
                                     limits.shave_iterations)
                        if part is not None:
                            branches.append((o, part))
                for o, box in branches:
                    if o == STAY:
                        mode, entries, lo, hi = sym.mode, sym.switches, sym.steps_lo + 1, sym.steps_hi + 1
                    else:
                        mode = tables.outgoing[sym.mode][o][0]
                        entries, lo, hi = sym.switches + 1, 1, 1
                        if mode == tables.end:
                            reason = self._stop_short(box, must, t)
                            if reason:
                                return fail(reason, t, box)
                            all_goal = all_goal and not must
                            continue
                        if entries > self.bounds.max_switches:
                            if must:
                                return fail(f"a branch reaches the bound of {self.bounds.max_switches} "
                                            f"mode entries at step {t} without a violation", t, box)
                            all_goal = False
                            continue
                    state, params = self._split(box)
                    observed = self._observed(state, params, sym.mode, strategy) if tables.weights[mode] else None
                    action = self._actions[mode] if observed is None else tables.action(ARB, mode, observed)
                    nxt = model.step(ARB, state, action, params, self.bounds.dt)
                    disturbance = strategy.disturbance[sym.mode] if must else None
                    if must:
                        nxt = [v + w if w else v for v, w in zip(nxt, disturbance)]
                    elif self._dist_ball is not None:
                        nxt = [v + self._dist_ball for v in nxt]
                    worst = model.worst_margin(ARB, nxt, params)
                    next_box = [arb_bounds(v) for v in nxt] + box[self.n_state:]
                    if worst is not None:
                        if must:
                            if bool(worst > 0):
                                continue  # every point of this branch collides now: refuted branch
                            if not bool(worst <= 0):
                                # Part of the branch certainly collides now; follow the rest.
                                rest = shave(next_box, lambda b: not bool(
                                    model.worst_margin(ARB, *self._split(b)) > 0), limits.shave_iterations)
                                if rest is None:
                                    continue
                                next_box = rest
                        elif not bool(worst <= 0) and not self._safe_by_subdivision(box, sym.mode, mode):
                            return fail(f"possible safety violation at step {t + 1} in mode "
                                        f"{tables.mode_name(mode)}", t, box)
                    if any(not (h - l <= limits.max_width) for l, h in next_box[: self.n_state]):
                        return fail(f"enclosure too wide at step {t + 1}", t, next_box)
                    goal = model.goal_error(ARB, nxt, params)
                    if bool(goal < GOAL_REACHED_TOL):
                        if must:
                            return fail(f"a branch reaches the goal at step {t + 1} without a violation", t, next_box)
                        continue  # every trajectory of this branch ends here, at the goal
                    if not bool(goal >= GOAL_REACHED_TOL):
                        if must:
                            return fail(f"a branch may reach the goal at step {t + 1} without a violation", t, next_box)
                        # Part of the branch reaches the goal; keep the part that may not.
                        rest = shave(next_box, lambda b: not bool(
                            model.goal_error(ARB, *self._split(b)) < GOAL_REACHED_TOL), limits.shave_iterations)
                        if rest is None:
                            continue
                        next_box = rest
                    if t + 1 >= self.bounds.max_steps:
                        if must:
                            return fail("a branch reaches the step bound without a violation", t, next_box)
                        all_goal = False
                        continue
                    children.append(_Sym(mode, entries, lo, hi, next_box))
            current = self._merge(children, None if must else cap_states)
            if self.trace is not None:
                self.trace(t + 1, current)
            max_branches = max(max_branches, len(current))
            branch_steps += len(current)
            if must and branch_steps > limits.max_branch_steps_must:
                return fail(f"must-analysis budget of {limits.max_branch_steps_must} branch-steps spent", t, current[0].box)
            if len(current) > cap_states:
                return fail(f"more than {cap_states} symbolic states at step {t + 1}", t, current[0].box)
        else:
            if current:
                if must:
                    return fail("a branch reaches the step bound without a violation", self.bounds.max_steps, current[0].box)
                all_goal = False
        if must:
            return ReachResult(REFUTED, reason="every branch violates", max_branches=max_branches)
        return ReachResult(PROVED, complete=all_goal, max_branches=max_branches)

    def _safe_by_subdivision(self, box: Bounds2, source: int, mode: int) -> bool:
        """Whether one step of ``mode`` from every point of ``box`` is certainly safe, proved
        by bisecting ``box`` (widest scaled dimension first) up to ``limits.safety_pieces``
        pieces.

        Interval evaluation loses the correlation between coordinates (a heading interval
        moves every corner of the car at once), so a box whose image straddles the safety
        boundary is often safe piece by piece. The pieces cover the box, so this is a proof;
        the symbolic state itself is not split (the next step starts from the whole box).
        """
        scales = list(self._scales) + [1.0] * (len(box) - self.n_state)
        stack, pieces = [box], 0
        while stack:
            piece = stack.pop()
            pieces += 1
            if pieces > self.limits.safety_pieces:
                return False
            state, params = self._split(piece)
            weights = self.tables.weights[mode]
            action = (self._actions[mode] if not weights
                      else self.tables.action(ARB, mode, self._observed(state, params, source, None)))
            nxt = self.model.step(ARB, state, action, params, self.bounds.dt)
            if self._dist_ball is not None:
                nxt = [v + self._dist_ball for v in nxt]
            worst = self.model.worst_margin(ARB, nxt, params)
            if bool(worst <= 0):
                continue
            if bool(worst > 0):
                return False  # every point of this piece collides: no proof
            widths = [(h - l) / sc for (l, h), sc in zip(piece, scales)]
            axis = max(range(len(piece)), key=lambda i: widths[i])
            if not widths[axis] > 0:
                return False
            lo, hi = piece[axis]
            mid = 0.5 * (lo + hi)
            stack.append(piece[:axis] + [(lo, mid)] + piece[axis + 1:])
            stack.append(piece[:axis] + [(mid, hi)] + piece[axis + 1:])
        return True

    def _merge(self, children: list[_Sym], cap: int | None) -> list[_Sym]:
        """Merge branches in the same mode with the same number of entries when that is cheap.

        Branches that switched at different steps (or along different switch histories) sit
        at different places — one step of travel apart, with different headings — so their
        hull would contain states no trajectory reaches. Two branches are merged only when
        their hull exceeds the wider of the two by at most ``merge_tolerance`` (in units of
        ``state_scale``) in every state dimension; when more than ``max_symbolic_states``
        remain, the closest pairs are merged anyway (sound, at the price of precision);
        ``cap=None`` (must-analysis) never forces a merge, so the analysis fails instead.
        """
        limits = self.limits
        groups: dict[tuple[int, int], list[_Sym]] = {}
        for child in children:
            members = groups.setdefault((child.mode, child.switches), [])
            for member in members:
                if self._excess(member.box, child.box) <= limits.merge_tolerance:
                    member.merge(child)
                    break
            else:
                members.append(child)
        total = sum(len(m) for m in groups.values())
        while cap is not None and total > cap:
            best: tuple[float, list[_Sym], int, int] | None = None
            for members in groups.values():
                for i in range(len(members)):
                    for j in range(i + 1, len(members)):
                        excess = self._excess(members[i].box, members[j].box)
                        if best is None or excess < best[0]:
                            best = (excess, members, i, j)
            if best is None:
                break
            _, members, i, j = best
            members[i].merge(members.pop(j))
            total -= 1
        return [m for members in groups.values() for m in members]

    def _excess(self, a: Bounds2, b: Bounds2) -> float:
        """How much wider (scaled) the hull of ``a`` and ``b`` is than the wider of the two."""
        worst = 0.0
        for i, scale in enumerate(self._scales):
            (al, ah), (bl, bh) = a[i], b[i]
            excess = (max(ah, bh) - min(al, bl) - max(ah - al, bh - bl)) / scale
            if excess > worst:
                worst = excess
        return worst

    def _stop_short(self, box: Bounds2, must: bool, t: int) -> str:
        """Check a branch that stops (end mode / no start edge); a non-empty string is a failure."""
        if must:
            if self.check_goal:
                state, params = self._split(box)
                if bool(self.model.goal_error(ARB, state, params) >= SUCCESS_GOAL_MAX):
                    return ""  # every point stops short of the goal: a violation, as refuted
            return f"a branch stops at step {t} without a violation"
        if not self.check_goal:
            return ""
        state, params = self._split(box)
        if bool(self.model.goal_error(ARB, state, params) < SUCCESS_GOAL_MAX):
            return ""
        return f"the machine may stop short of the goal at step {t}"


def propagate(model: VerificationModel, tables: Tables, init_box: Box, perturbation: Perturbation,
              bounds: Bounds, check_goal: bool = True, strategy: Strategy | None = None,
              limits: Limits | None = None, deadline: float | None = None) -> ReachResult:
    """One may- (``strategy=None``) or must-analysis of ``init_box``; see :class:`Propagator`."""
    return Propagator(model, tables, perturbation, bounds, check_goal, limits).run(init_box, strategy, deadline)


def init_box_dims(model: VerificationModel) -> tuple[str, ...]:
    """Dimension names of an initial box: the episode parameters, then the init noise."""
    return tuple(model.param_names) + tuple(model.init_names)
