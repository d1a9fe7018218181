"""The verification report: verdicts per box, volume fractions, counterexamples, timings."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any

from nsrl.verify.numbers import Box
from nsrl.verify.replay import Counterexample

#: per-box verdicts
SAFE = "safe"  # every admissible trajectory is safe and reaches the goal within the bounds
SAFE_TO_BOUND = "safe-to-bound"  # safe until the switch/step bound (goal not always reached)
UNSAFE = "unsafe"  # every initial state of the box has an admissible violating trajectory
UNKNOWN = "unknown"
VERDICTS = (SAFE, SAFE_TO_BOUND, UNSAFE, UNKNOWN)


@dataclass
class BoxVerdict:
    box: Box
    verdict: str
    depth: int
    reason: str = ""  # why a box is unknown, or how it was refuted
    #: for refuted boxes, the fixed adversary (noise offset and disturbance per source
    #: mode, start last) under which every initial state of the box violates
    strategy: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        out = {"box": self.box.to_json(), "verdict": self.verdict, "depth": self.depth, "reason": self.reason}
        if self.strategy is not None:
            out["adversary"] = self.strategy
        return out


@dataclass
class VerificationReport:
    """Everything :func:`nsrl.verify.verify` found out."""

    env: str
    policy: str
    root: Box
    settings: dict[str, Any]
    boxes: list[BoxVerdict]
    counterexamples: list[Counterexample]
    timings: dict[str, float]
    stats: dict[str, Any] = field(default_factory=dict)

    # -- aggregates ------------------------------------------------------------------------
    def fraction(self, verdict: str) -> float:
        """Fraction of the initial box's volume with this verdict."""
        return sum(b.box.volume(self.root) for b in self.boxes if b.verdict == verdict)

    @property
    def proven(self) -> float:
        return self.fraction(SAFE) + self.fraction(SAFE_TO_BOUND)

    @property
    def refuted(self) -> float:
        return self.fraction(UNSAFE)

    @property
    def undecided(self) -> float:
        return max(0.0, 1.0 - self.proven - self.refuted)

    @property
    def answer(self) -> str:
        """``safe`` / ``safe-to-bound`` if all of the box is proved, ``unsafe`` if a replayed
        counterexample exists, else ``unknown``."""
        if any(c.replays for c in self.counterexamples) or self.refuted > 0:
            return UNSAFE
        if self.undecided <= 1e-12:
            return SAFE if self.fraction(SAFE_TO_BOUND) <= 1e-12 else SAFE_TO_BOUND
        return UNKNOWN

    def profile(self, dim: str) -> list[dict[str, float]]:
        """Along dimension ``dim``: per elementary interval, the proven/refuted share of the slice."""
        axis = self.root.names.index(dim)
        cuts = sorted({b.box.low[axis] for b in self.boxes} | {b.box.high[axis] for b in self.boxes})
        rows = []
        for lo, hi in zip(cuts, cuts[1:]):
            if hi <= lo:
                continue
            share = {v: 0.0 for v in VERDICTS}
            for b in self.boxes:
                if b.box.low[axis] <= lo and b.box.high[axis] >= hi:
                    rest = 1.0
                    for i, w in enumerate(b.box.widths):
                        if i != axis:
                            ref = self.root.widths[i]
                            rest *= (w / ref) if ref > 0 else 1.0
                    share[b.verdict] += rest
            rows.append({"low": lo, "high": hi, "proven": share[SAFE] + share[SAFE_TO_BOUND],
                         "refuted": share[UNSAFE], "unknown": share[UNKNOWN]})
        return rows

    def measure_fully(self, dim: str, which: str) -> float:
        """Fraction of ``dim``'s range whose whole slice is proven (``which="proven"``) or refuted."""
        axis = self.root.names.index(dim)
        total = self.root.widths[axis]
        if total <= 0:
            return 0.0
        covered = sum(r["high"] - r["low"] for r in self.profile(dim) if r[which] >= 1.0 - 1e-9)
        return covered / total

    # -- output ----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": "nsrl.verification/1",
            "env": self.env,
            "policy": self.policy,
            "answer": self.answer,
            "initial_box": self.root.to_json(),
            "settings": self.settings,
            "fractions": {
                "proven": self.proven,
                "proven_safe_with_goal": self.fraction(SAFE),
                "proven_safe_to_bound": self.fraction(SAFE_TO_BOUND),
                "refuted": self.refuted,
                "undecided": self.undecided,
            },
            "per_parameter": {name: {"fully_proven": self.measure_fully(name, "proven"),
                                     "fully_refuted": self.measure_fully(name, "refuted")}
                              for name in self.root.names if self.root.widths[self.root.names.index(name)] > 0},
            "timings": self.timings,
            "stats": self.stats,
            "counterexamples": [c.to_dict() for c in self.counterexamples],
            "boxes": [b.to_dict() for b in self.boxes],
        }

    def to_json(self, indent: int | None = 1) -> str:
        return json.dumps(self.to_dict(), indent=indent) + "\n"

    def to_text(self) -> str:
        s = self.settings
        lines = [
            f"verify {self.policy} on {self.env}: answer {self.answer.upper()}",
            "  initial box: " + ", ".join(f"{n} ∈ [{lo:.6g}, {hi:.6g}]" for n, lo, hi in
                                          zip(self.root.names, self.root.low, self.root.high)),
            f"  perturbation: observation noise δ = {s['perturbation']['delta']:g} per feature"
            + (", start decision exact" if not s['perturbation']['perturb_start'] else "")
            + (f", disturbance rate W = {s['perturbation']['disturbance']:g}" if s['perturbation']['disturbance'] else ""),
            f"  bounds: ≤ {s['bounds']['max_switches']} mode entries, ≤ {s['bounds']['max_steps']} steps "
            f"of {s['bounds']['dt']:g} s; property: zero penetration"
            + (" and no stop short of the goal" if s['check_goal'] else ""),
            f"  proven {100 * self.proven:.1f}% (safe with goal {100 * self.fraction(SAFE):.1f}%, "
            f"safe to the bound {100 * self.fraction(SAFE_TO_BOUND):.1f}%), refuted {100 * self.refuted:.1f}%, "
            f"undecided {100 * self.undecided:.1f}% of the initial box by volume",
        ]
        for name in self.root.names:
            if self.root.widths[self.root.names.index(name)] > 0 and name in self.settings.get("profile_dims", ()):
                lines.append(f"  {name}: whole slice proven for {100 * self.measure_fully(name, 'proven'):.1f}% "
                             f"of its range, refuted for {100 * self.measure_fully(name, 'refuted'):.1f}%")
        st = self.stats
        lines.append(f"  boxes: {st.get('boxes_final', len(self.boxes))} final, {st.get('boxes_processed', 0)} "
                     f"processed, max depth {st.get('max_depth', 0)}; {st.get('jobs', 1)} job(s); "
                     f"{self.settings.get('enclosure', 'box')} enclosure")
        t = self.timings
        lines.append("  time: " + ", ".join(f"{k} {v:.1f} s" for k, v in t.items()))
        if self.counterexamples:
            lines.append(f"  counterexamples ({len(self.counterexamples)} shown, all replayed):" if
                         all(c.replays for c in self.counterexamples) else
                         f"  counterexamples ({len(self.counterexamples)} shown):")
            for c in self.counterexamples:
                where = ", ".join(f"{k}={v:.5g}" for k, v in c.point.items())
                reps = "; ".join(f"{k}: {'violation' if r.violated else 'no violation'} at step {r.step}"
                                 for k, r in c.replay.items())
                lines.append(f"    {c.kind} by {c.amount:.4g} at step {c.step} from {where} [{reps}]")
        return "\n".join(lines)
